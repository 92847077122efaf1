"""Inverse flow model and coordinated control on the bundled excavator."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import hydrohaptic as hh
from hydrohaptic.teleop import CoordinatedController, ValveParams, orifice_flow, tip_servo
from hydrohaptic.teleop.flow import cylinder_velocity, default_valves, flow_ratio, valve_command

Q0 = np.array([0.0, 0.3, -1.5, -1.0])


@pytest.fixture(scope="module")
def ctl(excavator: hh.Machine) -> CoordinatedController:
    return CoordinatedController(excavator)


def test_orifice_equation() -> None:
    q = orifice_flow(0.61, 1e-5, 10e6, 870.0)
    assert q == pytest.approx(0.61 * 1e-5 * math.sqrt(2 * 10e6 / 870.0))
    assert orifice_flow(0.61, 1e-5, -10e6) == -orifice_flow(0.61, 1e-5, 10e6)


def test_valve_command_inverts_flow_model() -> None:
    v = ValveParams.sized(q_rated=3e-3, dp_nominal=10e6, u_deadband=0.1)
    A_h, A_r = 0.0226, 0.0113
    for vc in (-0.2, -0.05, 0.01, 0.1):
        u = valve_command(vc, A_h, A_r, v)
        assert -1.0 <= u <= 1.0
        assert cylinder_velocity(u, A_h, A_r, v) == pytest.approx(vc, rel=1e-12)
    # extension needs the head area, retraction the smaller rod annulus
    assert abs(valve_command(0.1, A_h, A_r, v)) > abs(valve_command(-0.1, A_h, A_r, v))
    # halving the pressure drop needs sqrt(2) more opening
    z = ValveParams.sized(q_rated=3e-3, dp_nominal=10e6)
    assert valve_command(0.05, A_h, A_r, z, dp=5e6) == pytest.approx(
        math.sqrt(2) * valve_command(0.05, A_h, A_r, z))
    assert valve_command(10.0, A_h, A_r, v) == 1.0
    assert flow_ratio(10.0, A_h, A_r, z) > 1.0
    assert valve_command(float("nan"), A_h, A_r, v) == 0.0
    with pytest.raises(ValueError):
        ValveParams(w=-1.0)


def test_default_valves_reach_rated_joint_speed(excavator: hh.Machine) -> None:
    valves = default_valves(excavator)
    assert set(valves) == set(excavator.cylinders)
    for v in valves.values():
        assert v.dp_nominal == pytest.approx(excavator.spec.supply.p_working / 3)


def test_coordinated_tip_velocity_is_achieved(
    ctl: CoordinatedController, excavator: hh.Machine
) -> None:
    v_C = [0.2, 0.0, -0.1]
    out = ctl.step(Q0, v_C)
    assert not out.rejected and out.scale == 1.0
    J = excavator.jacobian(Q0)
    v_B = J @ np.array(out.qd)  # swing at 0: cabin frame = base frame
    np.testing.assert_allclose(v_B, v_C, atol=1e-6)
    rates = excavator.cylinder_rates(Q0, np.array(out.qd))
    for k, vc in rates.items():
        assert out.v_cyl[k] == pytest.approx(vc)
        g = excavator.cylinders[k]
        assert out.u[k] == pytest.approx(valve_command(vc, g.area_head, g.area_rod,
                                                       ctl.valves[k]))
    # pure forward motion moves the boom and stick, not the swing
    assert out.u["swing"] == 0.0


def test_cabin_frame_turns_with_swing(ctl: CoordinatedController, excavator: hh.Machine) -> None:
    q = Q0.copy()
    q[0] = 0.7
    out = ctl.step(q, [0.2, 0.0, 0.0])
    v_B = excavator.jacobian(q) @ np.array(out.qd)
    np.testing.assert_allclose(v_B, [0.2 * math.cos(0.7), 0.2 * math.sin(0.7), 0.0], atol=1e-6)


def test_saturation_scales_the_whole_motion(excavator: hh.Machine) -> None:
    ctl = CoordinatedController(excavator, v_tip_max=50.0)
    slow = ctl.step(Q0, [0.1, 0.0, 0.1])
    fast = ctl.step(Q0, [8.0, 0.0, 8.0])
    assert fast.scale < 1.0
    assert max(abs(u) for u in fast.u.values()) <= 1.0 + 1e-12
    # same direction in joint space
    a, b = np.array(slow.qd), np.array(fast.qd)
    assert abs(a @ b) / (np.linalg.norm(a) * np.linalg.norm(b)) == pytest.approx(1.0, abs=1e-9)
    for j, w in enumerate(fast.qd):
        assert abs(w) <= ctl.qd_max[j] + 1e-12


def test_joint_limit_holding(ctl: CoordinatedController, excavator: hh.Machine) -> None:
    q = Q0.copy()
    q[1] = excavator.upper[1]  # boom at its upper limit
    out = ctl.step(q, [0.0, 0.0, 0.3])  # asks for more lift
    assert "boom" in out.limited
    assert out.qd[1] == 0.0 and out.u["boom"] == 0.0


def test_singularity_is_damped(ctl: CoordinatedController, excavator: hh.Machine) -> None:
    # stick and bucket folded so the arm is near a singular pose
    q = np.array([0.0, 0.0, excavator.lower[2], excavator.lower[3]])
    out = ctl.step(q, [0.3, 0.3, 0.3])
    assert all(math.isfinite(w) for w in out.qd)
    assert all(abs(u) <= 1.0 for u in out.u.values())


def test_tip_servo() -> None:
    assert tip_servo([1.0, 0.0, 0.0], [0.0, 0.0, 0.0], 2.0, 10.0) == [2.0, 0.0, 0.0]
    v = tip_servo([1.0, 1.0, 0.0], [0.0, 0.0, 0.0], 2.0, 1.0)
    assert math.hypot(*v) == pytest.approx(1.0)


bad = st.sampled_from([float("nan"), float("inf"), -float("inf")])


@settings(max_examples=40, deadline=None)
@given(where=st.integers(0, 6), b=bad)
def test_bad_input_closes_the_valves(where: int, b: float) -> None:
    ctl = _CTL
    before = ctl.rejected
    q = list(Q0)
    v = [0.1, 0.0, 0.1]
    if where < 4:
        q[where] = b
    else:
        v[where - 4] = b
    out = ctl.step(q, v)
    assert out.rejected and ctl.rejected == before + 1
    assert all(u == 0.0 for u in out.u.values())
    assert out.qd == [0.0] * 4


_CTL = CoordinatedController(hh.load_machine("excavator-20t"))


# ------------------------------------------------------------------ compiled step


def test_fast_coordinated_matches_reference(excavator: hh.Machine) -> None:
    from hydrohaptic.actuators import Actuators
    from hydrohaptic.kinematics_fast import FastKinematics
    from hydrohaptic.teleop.coordinated import FastCoordinated

    act = Actuators.from_machine(excavator)
    for rows in ((0, 1, 2), (0, 2)):
        ref = CoordinatedController(excavator, rows=rows,
                                    kinematics=FastKinematics(excavator))
        numpy_ref = CoordinatedController(excavator, rows=rows)
        fast = FastCoordinated(CoordinatedController(excavator, rows=rows), act.names, act)
        rng = np.random.default_rng(11)
        lo, hi = excavator.lower, excavator.upper
        for _ in range(150):
            q = lo + 0.03 + (hi - lo - 0.06) * rng.random(excavator.n)
            v = list(rng.normal(size=3) * 0.6)
            a, b, c = ref.step(q, v), fast.step(q, v), numpy_ref.step(q, v)
            assert set(b.u) == set(a.u)
            for name in a.u:
                # same tables as FastKinematics: rounding; the analytic arms: table error
                assert b.u[name] == pytest.approx(a.u[name], abs=1e-9)
                assert b.u[name] == pytest.approx(c.u[name], abs=1e-6)
            np.testing.assert_allclose(b.qd, a.qd, rtol=0, atol=1e-9)
            for name in a.v_cyl:
                assert b.v_cyl[name] == pytest.approx(a.v_cyl[name], abs=1e-9)
            assert b.scale == pytest.approx(a.scale, rel=1e-9)
            assert b.manipulability == pytest.approx(a.manipulability, rel=1e-9)
            assert b.limited == a.limited
        assert fast.fallbacks == 0


def test_fast_coordinated_rejects_and_writes_valve_order(excavator: hh.Machine) -> None:
    from hydrohaptic.actuators import Actuators
    from hydrohaptic.teleop.coordinated import FastCoordinated

    act = Actuators.from_machine(excavator)
    ctl = CoordinatedController(excavator)
    order = ("bucket", "swing", "not-a-valve", "boom", "stick")
    fast = FastCoordinated(ctl, order, act)
    u = np.full(len(order), 9.0)
    assert fast.step_into(Q0, [0.2, 0.1, -0.1], u)
    ref = ctl.step(Q0, [0.2, 0.1, -0.1])
    assert u[2] == 0.0
    for s, name in enumerate(order):
        if name in ref.u:
            assert u[s] == pytest.approx(ref.u[name], abs=1e-6)
    assert not fast.step_into(np.array([0.0, math.nan, 0.0, 0.0]), [0.1, 0.0, 0.0], u)
    assert not np.any(u) and ctl.rejected == 1
    with pytest.raises(ValueError):
        fast.step_into(Q0, [0.1, 0.0, 0.0, 0.0], u)
