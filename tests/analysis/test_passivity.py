"""Llewellyn's criterion and the time-domain passivity observer/controller."""

from __future__ import annotations

import numpy as np
import pytest

from hydrohaptic.analysis.bounds import max_gain
from hydrohaptic.analysis.passivity import (
    PassivityController,
    hybrid_parameters,
    llewellyn,
    llewellyn_eta,
)
from hydrohaptic.onedim import OneDimParams, growth_ratio, simulate


def test_llewellyn_position_force_ideal_is_marginally_absolutely_stable() -> None:
    p = OneDimParams(machine="ideal")
    res = llewellyn(p, "position-force")
    assert res.absolutely_stable
    # eta = K_pos K_for (1 - cos(omega T)): with delay it goes negative
    w = np.array([1.0, 3.0])
    h = hybrid_parameters(p, "position-force", w, delay=0.4)
    eta = llewellyn_eta(*h)
    G = p.K_pos * p.K_for
    np.testing.assert_allclose(eta, G * (np.cos(0.4 * w) - 1.0), rtol=1e-12)
    assert not llewellyn(p.with_(delay=0.4), "position-force").absolutely_stable


@pytest.mark.parametrize("scheme", ["rate-force", "rate-derivative"])
def test_rate_schemes_are_not_absolutely_stable(scheme: str) -> None:
    res = llewellyn(OneDimParams(machine="ideal"), scheme)
    assert not res.absolutely_stable
    assert res.min_eta < 0


def test_passivity_controller_keeps_energy_nonnegative() -> None:
    rng = np.random.default_rng(1)
    pc = PassivityController()
    dt = 1e-3
    out_energy = 0.0
    for _ in range(5000):
        f, v = rng.normal(size=2)
        f_out = float(pc.step(f, v, dt))
        out_energy += f_out * v * dt
        assert float(pc.energy) >= -1e-12
        assert out_energy == pytest.approx(float(pc.energy), abs=1e-9)
    assert float(pc.dissipated) > 0


def test_passivity_controller_is_transparent_when_passive() -> None:
    pc = PassivityController()
    f = [pc.step(2.0 * v, v, 1e-3) for v in np.sin(np.linspace(0, 20, 2000))]
    np.testing.assert_allclose(np.ravel(f), 2.0 * np.sin(np.linspace(0, 20, 2000)))
    assert float(np.max(pc.alpha)) == 0.0


def test_passivity_controller_stabilises_delayed_direct_force_feedback() -> None:
    p = OneDimParams(delay=0.4)
    bound = float(max_gain(p, "rate-force"))
    kf = np.array([1.5, 3.0]) * bound / p.K_vel      # above the delay bound
    plain = simulate(p, "rate-force", duration=40.0, x_m0=1e-3, sweep={"K_for": kf},
                     decimate=10)
    guarded = simulate(p, "rate-force", duration=40.0, x_m0=1e-3, sweep={"K_for": kf},
                       passivity=True, decimate=10)
    assert np.all(growth_ratio(plain.x_m, plain.t, 10.0) > 10.0)
    assert np.all(np.abs(guarded.x_m).max(axis=0) < 2e-3)
    assert np.all(guarded.energy >= -1e-9)
