"""Seed 001's joystick: eq. 1-8 and the issue's "Done when" figures."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hydrohaptic.master import GimbalJoystick, gimbal

DEG = math.pi / 180.0


def test_lever_length_is_277_15_mm() -> None:
    assert abs(gimbal.R * 1e3 - 277.15) <= 0.01
    assert gimbal.lever_length() == gimbal.R
    # eq. 1 figures are in metres
    assert (gimbal.L1, gimbal.L2, gimbal.L3, gimbal.L4) == (0.095, 0.04524, 0.146, 0.13734)


def test_cartesian_is_eq3_and_keeps_radius() -> None:
    x, y, z = gimbal.cartesian(25 * DEG, 25 * DEG)
    assert (x, y, z) == pytest.approx((0.0, 0.0, gimbal.R), abs=1e-15)
    for a in np.linspace(-25, 25, 7):
        for b in np.linspace(-25, 25, 7):
            p = gimbal.cartesian(a * DEG, b * DEG)
            assert math.hypot(*p) == pytest.approx(gimbal.R, rel=1e-14)
    x, y, z = gimbal.cartesian(0.0, 0.0)
    c, s = math.cos(-25 * DEG), math.sin(-25 * DEG)
    assert (x, y, z) == pytest.approx((gimbal.R * c * s, -gimbal.R * s, gimbal.R * c * c))


def test_det_j_equals_eq4_across_workspace() -> None:
    for a in np.linspace(-25, 25, 51):
        for b in np.linspace(-25, 25, 11):
            for r in (0.1, gimbal.R, 0.4):
                J = gimbal.jacobian(a * DEG, b * DEG, r)
                det = gimbal.det3(J)
                assert det == pytest.approx(r * r * math.cos((a - 25) * DEG), rel=1e-12)
                assert det == pytest.approx(float(np.linalg.det(np.array(J))), rel=1e-12)
                assert det > 0.0


def test_singularities_exactly_at_minus65_and_115_deg() -> None:
    assert gimbal.SINGULAR_ALPHA[0] == pytest.approx(-65 * DEG, abs=1e-15)
    assert gimbal.SINGULAR_ALPHA[1] == pytest.approx(115 * DEG, abs=1e-15)
    # zeros of det J over a full turn of alpha: only those two
    alphas = np.linspace(-180, 180, 36001)
    dets = [gimbal.det3(gimbal.jacobian(a * DEG, 3 * DEG)) for a in alphas]
    sign_changes = alphas[1:][np.diff(np.sign(dets)) != 0]
    assert sign_changes.tolist() == pytest.approx([-65.0, 115.0], abs=0.011)
    for a in gimbal.SINGULAR_ALPHA:
        J = np.array(gimbal.jacobian(a, 0.1))
        assert abs(np.linalg.det(J)) < 1e-15
        assert np.linalg.matrix_rank(J, tol=1e-9) == 2
    # and none inside the workspace
    assert min(abs(d) for d in dets[15500:20501]) > 0.0


def test_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(1)
    h = 1e-6
    for _ in range(50):
        a, b = rng.uniform(-25, 25, 2) * DEG
        r = rng.uniform(0.1, 0.4)
        J = np.array(gimbal.jacobian(a, b, r))
        fd = np.empty((3, 3))
        for j, d in enumerate(np.eye(3) * h):
            plus = np.array(gimbal.cartesian(a + d[0], b + d[1], r + d[2]))
            minus = np.array(gimbal.cartesian(a - d[0], b - d[1], r - d[2]))
            fd[:, j] = (plus - minus) / (2 * h)
        np.testing.assert_allclose(J, fd, atol=1e-8)


def test_spring_return_and_reflected_force_eq5_to_8() -> None:
    js = GimbalJoystick(K_p=2.0, K_d=0.05)
    assert js.K_f == 2.0  # K_f = K_p by default (eq. 8)
    assert js.spring_return_torque(0.1, 0.5) == pytest.approx(-2.0 * 0.1 - 0.05 * 0.5)
    assert js.reflected_torque(0.2) == pytest.approx(-0.4)
    # eq. 8 with K_f = K_p: F = -K_p (beta + alpha_v) - K_d beta_dot
    assert js.total_torque(0.1, 0.5, 0.2) == pytest.approx(-2.0 * 0.3 - 0.05 * 0.5)
    js2 = GimbalJoystick(K_p=2.0, K_d=0.05, K_f=0.5)
    assert js2.total_torque(0.1, 0.0, 0.2) == pytest.approx(-0.2 - 0.1)


def test_spring_returns_handle_to_neutral() -> None:
    js = GimbalJoystick(K_p=1.5, K_d=0.03)
    s = js.initial_state([0.3, -0.2])
    for _ in range(3000):
        js.step(s, [0.0, 0.0], [0.0, 0.0])
    assert abs(s.x[0]) < 1e-3 and abs(s.x[1]) < 1e-3


def test_reflected_error_moves_rest_point() -> None:
    js = GimbalJoystick(K_p=1.5, K_d=0.05)
    s = js.initial_state()
    fb = js.feedback_for_error([0.1, 0.0])
    for _ in range(5000):
        js.step(s, [0.0, 0.0], fb)
    # with no hand, the handle settles at -theta_v * K_f / K_p
    assert s.x[0] == pytest.approx(-0.1, abs=1e-4)


def test_workspace_stops_and_torque_limit() -> None:
    assert gimbal.axis_torque_limit() == pytest.approx(min(20 * 0.8 * 0.12, 1.5))
    assert gimbal.axis_torque_limit(gear_torque_max=10.0) == pytest.approx(1.92)
    js = GimbalJoystick(K_p=100.0, K_d=0.05)
    s = js.initial_state()
    for _ in range(500):
        js.step(s, [5.0, -5.0], [0.0, 0.0])
    assert s.x[0] == pytest.approx(25 * DEG) and s.x[1] == pytest.approx(-25 * DEG)
    assert s.at_stop == [True, True]
    assert s.saturated == [True, True]
    assert abs(s.f_cmd[0]) == pytest.approx(js.torque_max)
    with pytest.raises(ValueError):
        js.set_impedance(mass=0.1)


def test_generalized_force_is_jacobian_transpose() -> None:
    js = GimbalJoystick()
    F = (1.0, -2.0, 0.5)
    a, b = 0.1, -0.2
    J = np.array(gimbal.jacobian(a, b))
    np.testing.assert_allclose(js.generalized_force(a, b, F), J.T @ np.array(F), rtol=1e-14)
