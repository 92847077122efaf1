"""Felt vs environment impedance; impedance matching (seed 000 eq. 3.5-3.6)."""

from __future__ import annotations

import numpy as np
import pytest

from hydrohaptic.analysis.transparency import (
    apparent_parameters,
    felt_impedance,
    force_ratio,
    impedance_matched,
    impedance_matching_check,
    scaled_environment_impedance,
)
from hydrohaptic.onedim import OneDimParams

W = np.logspace(-1, 2, 30)


def test_rate_force_mass_felt_as_viscosity_damping_as_spring() -> None:
    p = OneDimParams(machine="ideal")
    G = p.K_vel * p.K_for
    k, b = apparent_parameters(felt_impedance(p, "rate-force", W, include_master=False), W)
    # G E(s)/s = G m_l s + G B_e + G K_e/s
    np.testing.assert_allclose(b, G * p.m_l - G * p.K_e / W**2, rtol=1e-10)
    np.testing.assert_allclose(k, G * p.B_e, rtol=1e-10)


def test_position_force_is_transparent_with_ideal_machine() -> None:
    p = OneDimParams(machine="ideal")
    Zf = felt_impedance(p, "position-force", W, include_master=False)
    np.testing.assert_allclose(Zf, scaled_environment_impedance(p, "position-force", W),
                               rtol=1e-12)
    # the machine lag spoils it: felt/env = H(j w) = 1/(tau j w + 1)
    q = OneDimParams()
    ratio = felt_impedance(q, "position-force", W, include_master=False) / \
        scaled_environment_impedance(q, "position-force", W)
    np.testing.assert_allclose(ratio, 1.0 / (q.tau * 1j * W + 1.0), rtol=1e-12)


def test_impedance_matching_gives_half_flat_force_ratio() -> None:
    q = impedance_matched(OneDimParams(machine="ideal", K_pos=1.0, K_for=1e-4))
    assert q.m_m == pytest.approx(1e-4 * q.m_l)
    np.testing.assert_allclose(force_ratio(q, "position-force", W), 0.5, rtol=1e-12)
    check = impedance_matching_check(q)
    assert check.flat and check.max_deviation < 1e-9


def test_impedance_matching_fails_with_machine_lag_and_without_matching() -> None:
    lagged = impedance_matched(OneDimParams(K_pos=1.0, K_for=1e-4))
    assert not impedance_matching_check(lagged).flat
    unmatched = OneDimParams(machine="ideal", K_pos=1.0, K_for=1e-4)
    assert not impedance_matching_check(unmatched).flat
