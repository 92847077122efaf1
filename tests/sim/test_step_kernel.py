"""The plant's packed kernel calls (hydrohaptic.sim.step_kernel) against the per-argument
calls of the same kernels: the same trajectory to the bit."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import mujoco
import numpy as np
import pytest

import hydrohaptic as hh
from hydrohaptic.sim import Plant, step_kernel
from hydrohaptic.sim.inputs import make_input

pytestmark = pytest.mark.skipif(not step_kernel.AVAILABLE, reason="needs numba")


def _pair(env: str) -> tuple[Plant, Plant]:
    m = hh.load_machine("excavator-20t")
    packed = Plant(m, env=env)
    reference = Plant(m, env=env, packed_kernels=False)
    assert packed._packed is not None and reference._packed is None
    return packed, reference


def _lockstep(a: Plant, b: Plant, seed: int, seconds: float,
              faults: dict[int, Any], before: dict[int, Callable[[], None]] | None = None
              ) -> None:
    """Reset both plants with ``seed`` and run the press input for ``seconds`` on each,
    with the command ``faults[k]`` at step k (both) and ``before[k]()`` called before step
    k; every measurement (and its time) equal to the bit."""
    for p in (a, b):
        p.reset(seed=seed)
    n = int(round(seconds * 1000))
    da, db = make_input("press", a, seconds, seed), make_input("press", b, seconds, seed)
    ma, mb = a.measurement, b.measurement
    for k in range(n):
        ua, ub = da(ma.t, ma), db(mb.t, mb)
        if k in faults:
            ua = ub = faults[k]
        if before is not None and k in before:
            before[k]()
        ma, mb = a.step(ua), b.step(ub)
        assert ma.t == mb.t, k
        for name in ("q", "p_head", "p_rod", "valve_cmd"):
            assert np.array_equal(getattr(ma, name), getattr(mb, name)), (k, name)
    assert np.array_equal(a.data.qpos, b.data.qpos) and np.array_equal(a.data.qvel, b.data.qvel)
    assert np.array_equal(a.hyd.S, b.hyd.S) and np.array_equal(a.data.ctrl, b.data.ctrl)
    assert [(e.t, e.kind, e.detail) for e in a.events] == [(e.t, e.kind, e.detail)
                                                           for e in b.events]


def test_packed_step_is_the_reference_to_the_bit() -> None:
    """1.2 s of the press input onto the block (contact, a noise-block refill at step 1024),
    a rejected and a malformed command on the way, from a reset with another seed."""
    a, b = _pair("block")
    _lockstep(a, b, 7, 1.2, {300: np.array([np.nan, 0.0, 0.0, 0.0]), 301: [0.1, 0.2]})
    assert a.rejected_commands == b.rejected_commands == 2
    assert a.truth().in_contact  # the run reached the block
    # a second reset: the calibration and noise arrays were refilled in place
    for p in (a, b):
        p.reset(seed=8)
        for _ in range(50):
            p.step(np.full(4, 0.3))
    assert np.array_equal(a.measurement.p_head, b.measurement.p_head)
    assert np.array_equal(a.data.qpos, b.data.qpos)


def test_sensor_arrays_keep_their_addresses() -> None:
    a, _ = _pair("none")
    sens = a.sensors
    before = [x.ctypes.data for x in (sens.bias, sens.gain, sens._noise_q, sens._noise_p)]
    a.reset(seed=3)
    for _ in range(1100):  # past one refill of the noise blocks
        a.step(np.zeros(4))
    after = [x.ctypes.data for x in (sens.bias, sens.gain, sens._noise_q, sens._noise_p)]
    assert before == after


def test_table_rejects_arrays_it_cannot_address() -> None:
    x = np.zeros((4, 3))
    with pytest.raises(ValueError, match="array 0 .* C-contiguous float64"):
        step_kernel.ArrayTable([x[:, ::2]], [np.float64])
    with pytest.raises(ValueError, match="array 1 .* int64"):
        step_kernel.ArrayTable([x, np.zeros(3, dtype=np.int32)], [np.float64, np.int64])
    t = step_kernel.ArrayTable([x, np.zeros((2, 2, 5))], [np.float64, np.float64])
    assert t.dims.tolist() == [[4, 3, 1], [2, 2, 5]]
    assert t.ptrs[0] == x.ctypes.data


def test_a_plant_is_not_copied() -> None:
    """A copy would keep the tables' addresses of the original's arrays."""
    import copy
    import pickle

    a, _ = _pair("none")
    for fn in (copy.copy, copy.deepcopy, pickle.dumps):
        with pytest.raises(TypeError, match="cannot be copied or pickled"):
            fn(a)


def test_fused_step_is_the_three_calls_to_the_bit() -> None:
    """The whole step in one compiled call (mj_step through its C address) against the
    packed kernels around the bindings' mj_step: 1.5 s of the press onto the block (contact,
    a noise refill at 1024), a rejected command, and the fall-back to the bindings when the
    arena's peak use says so (from then on the same path as the reference)."""
    m = hh.load_machine("excavator-20t")
    a, b = Plant(m, env="block"), Plant(m, env="block", fused_step=False)
    assert a._fused is not None and b._fused is None
    assert step_kernel.mj_step_address() == a._fused[0] != 0

    def arena_full() -> None:  # the next refill (2048) finds the arena "full"
        a.data.maxuse_arena = a.data.narena

    _lockstep(a, b, 11, 1.5, {200: np.array([0.0, np.inf, 0.0, 0.0])}, {1100: arena_full})
    assert a.rejected_commands == 1 and a.truth().in_contact
    for _ in range(1000):  # past step 2048: the check falls back to the bindings
        a.step(np.full(4, 0.2))
        b.step(np.full(4, 0.2))
    assert a._fused is None
    assert np.array_equal(a.measurement.p_head, b.measurement.p_head)
    assert np.array_equal(a.data.qpos, b.data.qpos)


def test_fused_step_meets_instability_as_the_bindings_do(monkeypatch: pytest.MonkeyPatch,
                                                          tmp_path: Any) -> None:
    """A state MuJoCo calls unstable (a huge or NaN joint rate, a NaN angle) behaves the
    same through mj_step's C address as through the bindings: MuJoCo's warning (the same
    kind and count in ``mjData.warning``), its reset of ``mjData`` inside the step (time
    back to 0) and the same bits afterwards. MuJoCo's default handler prints the warning
    and appends it to MUJOCO_LOG.TXT in the working directory on both paths (here a
    temporary one)."""
    monkeypatch.chdir(tmp_path)
    m = hh.load_machine("excavator-20t")
    warnings = (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
                mujoco.mjtWarning.mjWARN_BADQACC)
    for field, value, warning in (("qvel", 1e12, 1), ("qvel", np.nan, 1), ("qpos", np.nan, 0),
                                  ("qvel", 1e9, 2)):
        a, b = Plant(m, env="block"), Plant(m, env="block", fused_step=False)
        assert a._fused is not None and b._fused is None

        def blow_up(plants: tuple[Plant, Plant] = (a, b), field: str = field,
                    value: float = value) -> None:
            for p in plants:
                getattr(p.data, field)[1] = value

        _lockstep(a, b, 13, 1.0, {}, {600: blow_up})
        counts = [[int(p.data.warning[w].number) for w in warnings] for p in (a, b)]
        expected = [0, 0, 0]
        expected[warning] = 1
        assert counts == [expected, expected], (field, value, counts)
        # MuJoCo reset mjData at the bad step: 400 steps since, not 1000
        assert abs(a.data.time - 0.4) < 1e-9 and a.data.time == b.data.time
        assert a._fused is not None  # the fused path went on
        resets = [e for e in a.events if e.kind == "mujoco_reset"]  # recorded, not silent
        assert len(resets) == 1 and abs(resets[0].t - 0.6) < 1e-9, resets
        assert warnings[warning].name.removeprefix("mjWARN_") in resets[0].detail
    assert (tmp_path / "MUJOCO_LOG.TXT").read_text().count("WARNING") == 8


def test_steps_in_one_call_are_the_steps_one_by_one(monkeypatch: pytest.MonkeyPatch,
                                                     tmp_path: Any) -> None:
    """``Plant.step_n`` (a simulated session's span of machine ticks) against ``step``
    repeated: 2.5 s of the press onto the block in chunks of 1-9 steps with one command
    (contact, hydraulic events, noise refills at 1024 and 2048), a state MuJoCo resets
    inside a chunk: the same measurements, state, counters and events (with their times)."""
    monkeypatch.chdir(tmp_path)  # MuJoCo's warning goes to MUJOCO_LOG.TXT
    m = hh.load_machine("excavator-20t")
    a, b = Plant(m, env="block"), Plant(m, env="block")
    for p in (a, b):
        p.reset(seed=5)
    drive = make_input("press", b, 2.5, 5)
    rng = np.random.default_rng(1)
    k = batched = 0
    while k < 2500:
        n = int(rng.integers(1, 10))
        u = np.asarray(drive(b.measurement.t, b.measurement), dtype=float) * 3.0
        u = np.clip(u, -1.0, 1.0)  # full valve openings: relief and cavitation events
        if k <= 1400 < k + n:
            for p in (a, b):
                p.data.qvel[1] = 1e12  # MuJoCo resets mjData in this chunk
        done = 0
        while done < n:
            j = a.step_n(u, n - done)
            if j == 0:
                a.step(u)
                j = 1
            else:
                batched += j
            done += j
        for _ in range(n):
            b.step(u)
        k += n
        assert a.measurement.t == b.measurement.t, k
        for name in ("q", "p_head", "p_rod", "valve_cmd"):
            assert np.array_equal(getattr(a.measurement, name),
                                  getattr(b.measurement, name)), (k, name)
    assert np.array_equal(a.data.qpos, b.data.qpos) and np.array_equal(a.hyd.S, b.hyd.S)
    assert a.sensors._k == b.sensors._k >= 2500
    ev = [[(e.t, e.kind, e.detail) for e in p.events] for p in (a, b)]
    assert ev[0] == ev[1]
    kinds = {e[1] for e in ev[0]}
    assert "mujoco_reset" in kinds and len(kinds) >= 2, kinds
    assert batched > 2000
    assert np.array_equal(a.hyd.counters, b.hyd.counters)
