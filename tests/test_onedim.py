"""The 1-D master/slave simulation of seed 000 section 3."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hydrohaptic.analysis.models import closed_loop_tf
from hydrohaptic.onedim import PARAM_NAMES, OneDimParams, deadband, parse_assignment, simulate


def test_position_force_statics_match_dc_gain() -> None:
    for machine in ("ideal", "first", "second"):
        p = OneDimParams(machine=machine, K_pos=1.0, K_for=2e-4)
        r = simulate(p, "position-force", duration=20.0, x_des=0.01, decimate=100)
        dc = float(np.real(closed_loop_tf(p, "position-force").dcgain()))
        assert r.x_e[-1] == pytest.approx(dc * 0.01, rel=1e-3)


def test_rate_force_equilibrium_balances_hand_force() -> None:
    # at rest x_m -> 0 and K_for f_e = K_h x_des: x_e = K_h x_des / (K_for K_e)
    p = OneDimParams(K_for=2e-4)
    r = simulate(p, "rate-force", duration=40.0, x_des=0.004, decimate=100)
    assert abs(r.x_m[-1]) < 1e-6
    assert r.f_e[-1] * p.K_for == pytest.approx(p.K_h * 0.004, rel=1e-3)
    assert r.x_e[-1] == pytest.approx(p.K_h * 0.004 / (p.K_for * p.K_e), rel=1e-3)


def test_exact_delay_shifts_the_response() -> None:
    p = OneDimParams(machine="ideal", K_for=0.0, K_pos=1.0)
    a = simulate(p, "position-force", duration=2.0, x_des=0.01)
    b = simulate(p.with_(delay=0.25), "position-force", duration=2.0, x_des=0.01)
    np.testing.assert_allclose(b.x_e[250:], a.x_e[:-250], atol=1e-15)
    assert np.all(b.x_e[:250] == 0.0)


def test_vectorised_grid_equals_single_runs() -> None:
    p = OneDimParams(delay=0.1)
    kf = np.array([1e-5, 5e-5, 2e-4])
    grid = simulate(p, "rate-force", duration=3.0, x_des=0.003, sweep={"K_for": kf})
    for i, k in enumerate(kf):
        one = simulate(p.with_(K_for=float(k)), "rate-force", duration=3.0, x_des=0.003)
        np.testing.assert_allclose(grid.x_m[:, i], one.x_m, rtol=1e-12, atol=1e-15)


def test_derivative_feedback_feels_force_rate_not_force() -> None:
    p = OneDimParams(K_for=1e-4)
    r = simulate(p, "rate-derivative", duration=30.0, x_des=0.004, decimate=100)
    # the contact force ramps without bound while the hand feels only its rate,
    # K_for d f_e/dt = K_for K_e v_e in the steady ramp (seed 000: no constant force felt)
    assert r.f_e[-1] > 1.9 * r.f_e[len(r.t) // 2] > 0
    assert r.f_fb[-1] == pytest.approx(p.K_for * p.K_e * r.v_e[-1], rel=1e-3)


def test_deadband_and_stiffness_saturation() -> None:
    np.testing.assert_allclose(deadband([-0.005, -0.001, 0.0, 0.001, 0.004], 0.002),
                               [-0.003, 0.0, 0.0, 0.0, 0.002])
    p = OneDimParams(K_max=400.0)
    r = simulate(p, "rate-stiffness", duration=5.0, x_des=0.006, decimate=10)
    assert r.K_c.max() == pytest.approx(400.0)
    assert r.K_c.min() >= p.K_c


def test_bad_scheme_and_sweep_rejected() -> None:
    with pytest.raises(ValueError, match="unknown scheme 'rate-magic'"):
        simulate(OneDimParams(), "rate-magic", duration=1.0)
    with pytest.raises(ValueError, match="cannot sweep parameter 'hand'"):
        simulate(OneDimParams(), "rate-force", duration=1.0, sweep={"hand": [1.0]})


def test_parse_assignment() -> None:
    p = parse_assignment("K_e = 2e6", OneDimParams())
    assert p.K_e == 2e6
    assert parse_assignment("machine=second", p).machine == "second"
    with pytest.raises(ValueError, match="unknown parameter 'Kx'"):
        parse_assignment("Kx=1", p)
    with pytest.raises(ValueError, match="'m_m'.*not a number"):
        parse_assignment("m_m=heavy", p)
    with pytest.raises(ValueError, match="'tau'.*> 0"):
        parse_assignment("tau=0", p)


@given(name=st.sampled_from([n for n in PARAM_NAMES if n not in ("machine", "hand")]),
       text=st.text(alphabet="abcxyz!?", min_size=1, max_size=6))
def test_parse_assignment_rejects_garbage_values(name: str, text: str) -> None:
    with pytest.raises(ValueError, match=repr(name)):
        parse_assignment(f"{name}={text}", OneDimParams())
