"""The time-domain passivity observer/controller (Ryu & Hannaford) at one port."""

from __future__ import annotations

import numpy as np
import pytest

from hydrohaptic.teleop import PassivityController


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
