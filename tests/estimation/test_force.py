"""The force estimators of the stations and the simulation (hydrohaptic.estimation.force)
against their references: the numpy chain of hydrohaptic.estimation.endpoint, and the
frame conversion against the rotation of the numpy kinematics."""

from __future__ import annotations

import math

import numpy as np
import pytest

import hydrohaptic as hh
from hydrohaptic.estimation.force import QuasiStaticForce, ZeroForce, cabin_force
from hydrohaptic.kinematics import joint_poses
from hydrohaptic.kinematics_fast import FastPose
from hydrohaptic.sim.plant import Plant


@pytest.fixture(scope="module")
def exc() -> hh.Machine:
    return hh.load_machine("excavator-20t")


@pytest.fixture(scope="module")
def names(exc: hh.Machine) -> tuple[str, ...]:
    return tuple(Plant(exc, env="none").valve_names)


def _samples(exc: hh.Machine, n_valves: int, count: int, seed: int):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(seed)
    lo, hi = exc.lower, exc.upper
    for _ in range(count):
        yield (lo + (hi - lo) * rng.random(exc.n), rng.uniform(0.5e6, 30e6, n_valves),
               rng.uniform(0.5e6, 30e6, n_valves))


def test_compiled_quasi_static_matches_the_numpy_chain(exc: hh.Machine, names) -> None:  # type: ignore[no-untyped-def]
    """The compiled one-pass kernel against joint_torque_from_pressures, external_torque,
    endpoint_force(method="point") and the cabin rotation of the numpy kinematics."""
    from hydrohaptic.estimation.endpoint import (
        Actuators,
        endpoint_force,
        external_torque,
        joint_torque_from_pressures,
    )

    est = QuasiStaticForce(exc, names, 0.01)
    act = Actuators.from_machine(exc)
    order = [names.index(a) for a in act.names]
    for q, p_head, p_rod in _samples(exc, len(names), 100, 5):
        a = np.array(est.raw(q, p_head, p_rod))
        b = np.array(est.raw_reference(q, p_head, p_rod))
        tau = joint_torque_from_pressures(act, q, p_head[order], p_rod[order], exc.n)
        F_B = endpoint_force(exc, q, external_torque(exc.gravity_torque(q), tau),
                             method="point")
        R_C = joint_poses(exc.chain, q)[0][0]
        c = -(R_C.T @ F_B)
        scale = max(1.0, float(np.max(np.abs(c))))
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9 * scale)
        np.testing.assert_allclose(a, c, rtol=0, atol=1e-6 * scale)
        np.testing.assert_allclose(est.tip_C, R_C.T @ exc.forward_kinematics(q), atol=1e-9)
    assert est.fallbacks == 0


def test_quasi_static_tares_on_its_first_sample_and_on_request(exc: hh.Machine, names) -> None:  # type: ignore[no-untyped-def]
    (q, p_head, p_rod), (q2, p_head2, p_rod2) = _samples(exc, len(names), 2, 9)
    est = QuasiStaticForce(exc, names, 0.01, f_c=math.inf)
    assert est(q, p_head, p_rod) == [0.0, 0.0, 0.0]
    moved = np.array(est(q2, p_head2, p_rod2))
    expected = np.array(est.raw(q2, p_head2, p_rod2)) - np.array(est.raw(q, p_head, p_rod))
    np.testing.assert_allclose(moved, expected, rtol=1e-12, atol=1e-6)
    est.retare()
    assert est(q2, p_head2, p_rod2) == [0.0, 0.0, 0.0] and est.retares == 1
    untared = QuasiStaticForce(exc, names, 0.01, f_c=math.inf, tare=False)
    np.testing.assert_allclose(untared(q, p_head, p_rod), est.raw(q, p_head, p_rod))
    # the 20 Hz low-pass: a step reaches 1 - exp(-2 pi f_c dt) of its size in one sample
    lp = QuasiStaticForce(exc, names, 0.01, f_c=20.0)
    lp(q, p_head, p_rod)
    f1 = np.array(lp(q2, p_head2, p_rod2))
    np.testing.assert_allclose(f1, (1.0 - math.exp(-2 * math.pi * 20.0 * 0.01)) * expected,
                               rtol=1e-9, atol=1e-6)
    with pytest.raises(ValueError, match="dt"):
        QuasiStaticForce(exc, names, 0.0)
    with pytest.raises(ValueError, match="valves"):
        QuasiStaticForce(exc, ("a", "b", "c", "d"), 0.01)


def test_cabin_force_is_the_rotation_of_the_numpy_kinematics(exc: hh.Machine) -> None:
    pose = FastPose(exc)
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = exc.lower + (exc.upper - exc.lower) * rng.random(exc.n)
        F = rng.normal(size=3) * 1e4
        R_C = joint_poses(exc.chain, q)[0][0]
        out = [0.0, 0.0, 0.0]
        f = cabin_force(pose, F, q, out)
        assert f is out
        np.testing.assert_allclose(f, -(R_C.T @ F), rtol=0, atol=1e-9 * 1e4)
    assert ZeroForce()(q, np.zeros(4), np.zeros(4)) == [0.0, 0.0, 0.0]


def test_identified_force_answers_in_the_cabin_at_the_samples_swing(exc: hh.Machine,  # type: ignore[no-untyped-def]
                                                                    names) -> None:
    """The identified estimator's f_e is -R_C^T F_end_B at the sample's own swing angle
    (the swing turns the cabin about z)."""
    from hydrohaptic.estimation.identification import Identification, parameter_names
    from hydrohaptic.estimation.identified_force import IdentifiedForce

    pn = parameter_names(exc, "gravity")
    ident = Identification(exc.name, "gravity", pn, np.ones(len(pn)) * 100.0,
                           np.zeros(len(pn)), 1.0, {}, 10)
    est = IdentifiedForce(exc, names, ident, 0.0, dt=0.01)
    twin = IdentifiedForce(exc, names, ident, 0.0, dt=0.01)
    for q, p_head, p_rod in _samples(exc, len(names), 30, 11):
        q[0] = 0.6
        f = est(q, p_head, p_rod)
        F = np.array(twin.update(q, p_head, p_rod))
        c, sn = math.cos(0.6), math.sin(0.6)
        R = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
        np.testing.assert_allclose(f, -(R.T @ F), atol=1e-6 * (1.0 + np.max(np.abs(F))))
