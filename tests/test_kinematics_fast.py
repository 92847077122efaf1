"""The compiled and pinocchio twins (hydrohaptic.kinematics_fast) against their references:
the numpy kinematics and rigid-body gravity of hydrohaptic.machine (itself checked
against pinocchio in tests/test_dynamics.py)."""

from __future__ import annotations

import numpy as np
import pytest

import hydrohaptic as hh
from hydrohaptic.kinematics import chain_arrays, joint_poses, pose_jacobian_into
from hydrohaptic.kinematics_fast import FastKinematics, FastPose, gravity_into


@pytest.fixture(scope="module")
def exc() -> hh.Machine:
    return hh.load_machine("excavator-20t")


def _poses(machine: hh.Machine, n_samples: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    lo, hi = machine.lower, machine.upper
    return [lo + rng.uniform(0.05, 0.95, machine.n) * (hi - lo) for _ in range(n_samples)]


def test_fast_kinematics_matches_reference(exc: hh.Machine) -> None:
    from hydrohaptic.estimation.endpoint import endpoint_force

    kin = FastKinematics(exc)
    rng = np.random.default_rng(0)
    for q in _poses(exc, 5, 0):
        v = rng.normal(size=3) * 0.3
        ref = exc.tip_velocity_to_joint_rates(q, v, frame="cabin", rows=(0, 1, 2),
                                              limit_margin=0.02)
        fast = kin.tip_velocity_to_joint_rates(q, v, frame="cabin", rows=(0, 1, 2),
                                               limit_margin=0.02)
        np.testing.assert_allclose(fast.qd, ref.qd, rtol=1e-8, atol=1e-10)
        assert fast.limited == ref.limited
        qd = rng.normal(size=exc.n)
        ref_v = exc.cylinder_rates(q, qd)
        for name, val in kin.cylinder_rates(q, qd).items():
            assert val == pytest.approx(ref_v[name], rel=1e-4, abs=1e-7)
        F = rng.normal(size=3) * 1e4
        tau = exc.jacobian(q).T @ F
        np.testing.assert_allclose(np.linalg.lstsq(kin.jacobian(q).T, tau, rcond=1e-10)[0],
                                   endpoint_force(exc, q, tau, method="point"), rtol=1e-8)


def test_gravity_kernel_matches_the_rigid_body_model(exc: hh.Machine) -> None:
    kin = FastKinematics(exc)
    ch = exc.chain
    arrays = chain_arrays(ch)
    n = exc.n
    for q in _poses(exc, 50, 5):
        R_B, p_B, tip, J = np.zeros((n, 3, 3)), np.zeros((n, 3)), np.zeros(3), np.zeros((3, n))
        pose_jacobian_into(*arrays[:3], ch.tool_index, arrays[3], q, R_B, p_B, tip, J)
        g = np.zeros(n)
        gravity_into(ch.pi, ch.gravity_B, R_B, p_B, ch.axis, g)
        g_ref = exc.gravity_torque(q)
        tol = 1e-9 * float(np.max(np.abs(g_ref)))
        np.testing.assert_allclose(g, g_ref, rtol=0, atol=tol)
        np.testing.assert_allclose(g, kin.gravity(q), rtol=0, atol=tol)


def test_fast_pose_matches_the_reference_kinematics(exc: hh.Machine) -> None:
    pose = FastPose(exc)
    rng = np.random.default_rng(7)
    for q in _poses(exc, 50, 6):
        R_C = joint_poses(exc.chain, q)[0][0]
        p_C = R_C.T @ exc.forward_kinematics(q)
        np.testing.assert_allclose(pose.tip_cabin(q), p_C, rtol=0, atol=1e-9)
        v = rng.normal(size=3) * 1e4
        np.testing.assert_allclose(pose.to_cabin(v, q, -1.0), -(R_C.T @ v), rtol=0,
                                   atol=1e-9 * float(np.max(np.abs(v))))


def test_pose_cabin_kernel_equals_update_then_rotate_to_the_bit(exc: hh.Machine) -> None:
    """FastPose.tip_cabin / to_cabin (one compiled call) give the bits of update() then
    the Python-float rotation they replace, and leave the same frames behind."""
    import struct

    pose, ref = FastPose(exc), FastPose(exc)
    rng = np.random.default_rng(11)
    bits = struct.Struct("<3d").pack
    qs = [*_poses(exc, 300, 12), *(rng.uniform(-7.0, 7.0, exc.n) for _ in range(300))]
    for q in qs:
        assert bits(*pose.tip_cabin(q)) == bits(*ref.tip_cabin_reference(q))
        for a, b in ((pose.R_B, ref.R_B), (pose.p_B, ref.p_B), (pose.tip, ref.tip),
                     (pose.J, ref.J)):
            assert a.tobytes() == b.tobytes()
        v = rng.normal(size=3) * 10.0 ** rng.uniform(-3, 6)
        sign = float(rng.choice([1.0, -1.0]))
        got, want = pose.to_cabin(v, q, sign), ref.to_cabin_reference(v, q, sign)
        assert bits(*got) == bits(*want)
        assert all(type(x) is float for x in got)
    # non-finite input passes through as the reference does (NaN stays NaN)
    q = qs[0].copy()
    q[1] = np.nan
    got, want = pose.tip_cabin(q), ref.tip_cabin_reference(q)
    assert [np.isnan(x) for x in got] == [np.isnan(x) for x in want]
