"""Command laws, feedback laws, composed schemes and the registry."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hydrohaptic.master import MaglevMaster
from hydrohaptic.teleop import (
    SCHEME_NAMES,
    AxisMap,
    EnvironmentImpedance,
    ForceDerivative,
    ImpedanceMatching,
    PositionCommand,
    RateCommand,
    StiffnessFeedback,
    available_schemes,
    deadband,
    impedance_match,
    make_scheme,
)


def test_registry_names() -> None:
    assert available_schemes() == (
        "position-force", "rate-none", "rate-force", "rate-derivative", "rate-stiffness",
        "position-impedance")
    for name in SCHEME_NAMES:
        s = make_scheme(name)
        assert s.name == name and s.mode == name.split("-")[0]
    with pytest.raises(ValueError, match="named schemes"):
        make_scheme("velocity-force")
    with pytest.raises(ValueError, match="position"):
        make_scheme("rate-impedance")
    with pytest.raises(ValueError, match="unknown scheme parameter"):
        make_scheme("rate-force", K_foo=1.0)


def test_deadband_eq_3_17() -> None:
    assert deadband(0.0004, 0.0005) == 0.0
    assert deadband(-0.0005, 0.0005) == 0.0
    assert deadband(0.002, 0.0005) == pytest.approx(0.0015)
    assert deadband(-0.002, 0.0005) == pytest.approx(-0.0015)
    r = RateCommand(K_vel=100.0, x_db=5e-4, v_max=0.8, n=1)
    assert r.update([4e-4]) == [0.0]
    assert r.update([2e-3]) == [pytest.approx(0.15)]
    assert r.update([-2e-3]) == [pytest.approx(-0.15)]
    # saturation
    assert r.update([0.05]) == [0.8] and r.update([-0.05]) == [-0.8]
    r.set_clutch(False)
    assert r.update([2e-3]) == [0.0]


def test_position_indexing_clutch() -> None:
    p = PositionCommand(K_pos=100.0, n=1)
    assert p.update([0.004]) == [pytest.approx(0.4)]
    p.set_clutch(False)
    # handle returns to centre while released: the reference holds
    assert p.update([0.0]) == [pytest.approx(0.4)]
    assert p.update([-0.004]) == [pytest.approx(0.4)]
    p.set_clutch(True)
    # re-engaged at -4 mm: no jump, then continues
    assert p.update([-0.004]) == [pytest.approx(0.4)]
    assert p.update([0.004]) == [pytest.approx(1.2)]
    p.reset()
    assert p.update([0.001]) == [pytest.approx(0.1)]


def test_direct_force_and_axis_map() -> None:
    axes = AxisMap(((0, 1.0), (2, -1.0)))  # 2-axis master: forward, down
    s = make_scheme("rate-force", axes=axes, K_for=1e-4, f_max=5.0)
    out = s.step([0.002, 0.002], [0.0, 0.0], [1e4, 3e4, -2e4])
    assert out.f_fb == pytest.approx([1.0, 2.0])
    assert out.command == pytest.approx([0.15, 0.0, -0.15])
    out = s.step([0.0, 0.0], [0.0, 0.0], [1e6, 0.0, 0.0])
    assert out.f_fb[0] == 5.0  # clipped


def test_force_derivative_responds_to_change_only() -> None:
    fb = ForceDerivative(K_for=1e-3, tau=0.05)
    dt = 1e-3
    fb.reset(1, dt)
    out = [0.0]
    # a ramp of 1000 N/s settles at K_for * 1000 = 1 N
    for k in range(1000):
        fb.force([1.0 * k], out)
    assert out[0] == pytest.approx(1.0, rel=1e-3)
    # constant force: the derivative decays to zero
    for _ in range(1000):
        fb.force([999.0], out)
    assert abs(out[0]) < 1e-6


def test_stiffness_saturated_and_rate_limited() -> None:
    fb = StiffnessFeedback(K_nom=300.0, K_r=0.02, K_min=100.0, K_max=3000.0, Kdot_max=2e4)
    fb.reset(1, 1e-3)
    assert fb.target(5e4) == pytest.approx(1300.0)
    assert fb.target(1e6) == 3000.0
    assert fb.target(-5e4) == pytest.approx(1300.0)  # magnitude
    K = [0.0]
    fb.stiffness([5e4], K)
    assert K[0] == pytest.approx(320.0)  # 2e4 N/m/s * 1 ms
    for _ in range(100):
        fb.stiffness([5e4], K)
    assert K[0] == pytest.approx(1300.0)
    signed = StiffnessFeedback(300.0, 0.02, K_min=100.0, magnitude=False)
    assert signed.target(-5e4) == 100.0  # eq. 3.12 verbatim, saturated below
    with pytest.raises(ValueError):
        StiffnessFeedback(300.0, 0.02, K_min=400.0)


def test_rate_stiffness_scheme_sets_stiffness_not_force() -> None:
    s = make_scheme("rate-stiffness", Kdot_max=1e9)
    out = s.step([0.002, 0.0, 0.0], [0.0] * 3, [5e4, 0.0, 0.0])
    assert out.f_fb == [0.0, 0.0, 0.0]
    assert out.stiffness == pytest.approx([1300.0, 300.0, 300.0])


def test_impedance_matching_eq_3_6() -> None:
    env = EnvironmentImpedance(m_l=2000.0, B_e=2e4, K_e=1e5)
    K_pos, K_for = 200.0, 1e-4
    m_m, B_c, K_c = impedance_match(K_pos, K_for, env)
    assert m_m == pytest.approx(K_pos * K_for * env.m_l)
    assert B_c == pytest.approx(K_pos * K_for * env.B_e)
    assert K_c == pytest.approx(K_pos * K_for * env.K_e)
    # eq. 3.5: the impedance ratio is K_pos K_for at every frequency
    for f in (0.01, 0.5, 2.0, 10.0):
        s = 2j * math.pi * f
        ratio = (m_m * s * s + B_c * s + K_c) / (env.m_l * s * s + env.B_e * s + env.K_e)
        assert ratio == pytest.approx(K_pos * K_for, rel=1e-12)
    fb = ImpedanceMatching(K_pos, K_for, EnvironmentImpedance(1.0, 10.0, 1e4), mass_min=0.6)
    assert fb.mass_clamped and fb.m_m == 0.6
    sch = make_scheme("position-impedance", K_pos=K_pos, K_for=K_for, env=env)
    out = sch.step([0.001, 0.0, 0.0], [0.0] * 3, [1e3, 0.0, 0.0])
    assert (out.mass, out.damping, out.stiffness) == (
        pytest.approx(m_m), pytest.approx(B_c), [pytest.approx(K_c)] * 3)
    assert out.f_fb[0] == pytest.approx(0.1)


def test_impedance_matching_hand_feels_scaled_environment() -> None:
    """Position control with matched impedance, ideal slave x_e = K_pos x_m: the master's
    own impedance force equals K_for f_e at every instant (a flat force ratio)."""
    env = EnvironmentImpedance(m_l=100.0, B_e=2e3, K_e=5e4)
    K_pos, K_for = 50.0, 1e-3
    sch = make_scheme("position-impedance", K_pos=K_pos, K_for=K_for, env=env, n=1)
    out = sch.step([0.0], [0.0], [0.0, 0.0, 0.0])
    dev = MaglevMaster(dof=3, mass=out.mass, damping=out.damping, stiffness=out.stiffness[0])
    dt = dev.dt
    s = dev.initial_state()
    f_e = 0.0
    x_prev = v_prev = 0.0
    worst = 0.0
    for k in range(3000):
        f_hand = 2.0 * math.sin(2 * math.pi * 2.0 * k * dt)
        out = sch.step([s.x[0]], [s.xd[0]], [f_e, 0.0, 0.0])
        dev.step(s, [f_hand, 0.0, 0.0], [out.f_fb[0], 0.0, 0.0])
        a = (s.xd[0] - v_prev) / dt
        x_e, v_e, a_e = K_pos * s.x[0], K_pos * s.xd[0], K_pos * a
        f_e = env.m_l * a_e + env.B_e * v_e + env.K_e * x_e
        f_master = out.mass * a + out.damping * s.xd[0] + out.stiffness[0] * s.x[0]
        if k > 10:
            worst = max(worst, abs(f_master - K_for * f_e))
        x_prev, v_prev = s.x[0], s.xd[0]
    assert x_prev != 0.0
    assert worst < 1e-9


bad = st.sampled_from([float("nan"), float("inf"), -float("inf")])
fin = st.floats(-1e5, 1e5)


@settings(max_examples=150, deadline=None)
@given(name=st.sampled_from(SCHEME_NAMES), vals=st.lists(fin, min_size=9, max_size=9),
       where=st.integers(0, 8), b=bad)
def test_bad_input_gives_neutral_output_and_is_counted(
    name: str, vals: list[float], where: int, b: float
) -> None:
    s = make_scheme(name)
    good = s.step([0.001, -0.002, 0.0], [0.0] * 3, [1e3, 0.0, 2e4])
    ref_before = list(good.command)
    vals[where] = b
    out = s.step(vals[0:3], vals[3:6], vals[6:9])
    assert out.rejected and s.rejected == 1
    assert out.f_fb == [0.0, 0.0, 0.0]
    assert all(math.isfinite(c) for c in out.command)
    if s.mode == "rate":
        assert out.command == [0.0, 0.0, 0.0]
    else:
        assert out.command == ref_before  # hold the reference
    if out.stiffness is not None:
        assert all(math.isfinite(k) and k > 0.0 for k in out.stiffness)
    # good input afterwards is accepted again
    assert not s.step([0.0] * 3, [0.0] * 3, [0.0] * 3).rejected


@settings(max_examples=100, deadline=None)
@given(name=st.sampled_from(SCHEME_NAMES),
       x=st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3),
       f=st.lists(fin, min_size=3, max_size=3))
def test_finite_input_gives_finite_bounded_output(
    name: str, x: list[float], f: list[float]
) -> None:
    s = make_scheme(name)
    out = s.step(x, [0.0] * 3, f)
    assert not out.rejected
    assert all(math.isfinite(c) for c in out.command + out.f_fb)
    if s.mode == "rate":
        assert all(abs(c) <= 0.8 for c in out.command)
    if name in ("position-force", "rate-force", "rate-derivative"):
        assert all(abs(c) <= 20.0 for c in out.f_fb)


def test_wrong_length_is_rejected() -> None:
    s = make_scheme("rate-force")
    assert s.step([0.0, 0.0], [0.0] * 3, [0.0] * 3).rejected
    assert s.rejected == 1
