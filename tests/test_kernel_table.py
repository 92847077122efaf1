"""The kernels called through a table of array addresses (hydrohaptic.kernel_table) give
the bits of the same kernels called with the arrays themselves: the coordinated
controller, the quasi-static force estimate and the pose, on random and bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest

import hydrohaptic as hh
from hydrohaptic.kernel_table import AVAILABLE, ArrayTable

pytestmark = pytest.mark.skipif(not AVAILABLE, reason="the tables need numba")


@pytest.fixture(scope="module")
def exc() -> hh.Machine:
    return hh.load_machine("excavator-20t")


def test_table_refuses_arrays_it_cannot_view() -> None:
    a = np.zeros((3, 4))
    t = ArrayTable([a, np.arange(3)], [np.float64, np.int64], [2, 1])
    assert t.ptrs[0] == a.ctypes.data and t.dims.tolist() == [[3, 4, 1], [3, 1, 1]]
    for bad, dt, nd in ((a[:, ::2], np.float64, 2), (a, np.int64, 2), (a, np.float64, 1),
                        (np.zeros((1, 1, 1, 1)), np.float64, 4), ([0.0], np.float64, 1)):
        with pytest.raises(ValueError, match="kernel table"):
            ArrayTable([bad], [dt], [nd])  # type: ignore[list-item]
    with pytest.raises(ValueError, match="dimensions"):
        ArrayTable([a], [np.float64], [2, 1])


def _inputs(machine: hh.Machine, rng: np.random.Generator, n: int) -> list[np.ndarray]:
    lo, hi = machine.lower, machine.upper
    qs = [lo + rng.uniform(-0.1, 1.1, machine.n) * (hi - lo) for _ in range(n)]
    qs[3] = qs[3].copy()
    qs[3][1] = math.nan
    qs[5] = np.clip(qs[5], lo, hi)
    qs[5][0] = hi[0]  # a joint at its limit
    return qs


def test_coordinated_packed_equals_per_argument_call(exc: hh.Machine) -> None:
    from hydrohaptic.estimation.endpoint import Actuators
    from hydrohaptic.teleop import CoordinatedController, default_valves
    from hydrohaptic.teleop.coordinated import FastCoordinated

    act = Actuators.from_machine(exc)
    rng = np.random.default_rng(21)
    for rows in ((0, 1, 2), (0, 2)):
        ctl = CoordinatedController(exc, default_valves(exc), rows=rows)
        packed, plain = (FastCoordinated(ctl, act.names, act) for _ in range(2))
        assert packed._table is not None
        plain._table = None
        for q in _inputs(exc, rng, 300):
            v = rng.normal(size=len(rows)) * rng.choice([0.01, 0.3, 3.0])
            if rng.random() < 0.05:
                v[0] = rng.choice([math.nan, math.inf])
            u1, u2 = np.full(len(act.names), 9.0), np.full(len(act.names), 9.0)
            r1, r2 = packed.step_into(q, v.tolist(), u1), plain.step_into(q, v.tolist(), u2)
            assert r1 == r2 and u1.tobytes() == u2.tobytes()
            for name in ("qd", "v_cyl", "diag", "limited", "R_B", "tip", "J"):
                assert getattr(packed, name).tobytes() == getattr(plain, name).tobytes()
            assert (packed.n_limited, packed.fallbacks) == (plain.n_limited, plain.fallbacks)
        assert ctl.rejected > 0  # the non-finite commands went through both


def test_quasi_static_packed_equals_per_argument_call(exc: hh.Machine) -> None:
    from hydrohaptic.estimation.force import QuasiStaticForce
    from hydrohaptic.sim import Plant

    names = Plant(exc, env="none").valve_names
    packed, plain = (QuasiStaticForce(exc, names, 0.01) for _ in range(2))
    assert packed._table is not None
    plain._table = None
    rng = np.random.default_rng(22)
    for q in _inputs(exc, rng, 300):
        p_head = rng.uniform(1e5, 3e7, len(names))
        p_rod = rng.uniform(1e5, 3e7, len(names))
        a, b = packed(q, p_head, p_rod), plain(q, p_head, p_rod)
        assert np.array(a).tobytes() == np.array(b).tobytes()
        assert packed.tip_C.tobytes() == plain.tip_C.tobytes()
        assert packed.fallbacks == plain.fallbacks


def test_pose_packed_equals_per_argument_call(exc: hh.Machine) -> None:
    from hydrohaptic.kinematics_fast import FastPose

    packed, plain = FastPose(exc), FastPose(exc)
    assert packed._table is not None
    plain._table = None
    rng = np.random.default_rng(23)
    for q in _inputs(exc, rng, 300):
        v = rng.normal(size=3) * 1e4
        assert (np.array(packed.tip_cabin(q)).tobytes()
                == np.array(plain.tip_cabin(q)).tobytes())
        assert (np.array(packed.to_cabin(v, q, -1.0)).tobytes()
                == np.array(plain.to_cabin(v, q, -1.0)).tobytes())
        assert packed.J.tobytes() == plain.J.tobytes()


def test_a_copied_owner_uses_its_own_arrays(exc: hh.Machine) -> None:
    """copy.deepcopy and pickle of an owner give a table over the copy's own arrays (not
    the addresses of the original's), and the copy computes what the original does."""
    import copy
    import pickle

    from hydrohaptic.kinematics_fast import FastPose

    pose = FastPose(exc)
    q = _inputs(exc, np.random.default_rng(24), 6)[0]
    want = pose.tip_cabin(q)
    for twin in (copy.deepcopy(pose), pickle.loads(pickle.dumps(pose))):
        t = twin._table
        assert t is not None and t.arrays[4] is twin.R_B and t.ptrs[4] == twin.R_B.ctypes.data
        assert t.ptrs[4] != pose.R_B.ctypes.data
        pose.R_B[:] = 0.0
        assert twin.tip_cabin(q) == want and not np.any(pose.R_B)  # wrote its own arrays
