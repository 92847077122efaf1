"""Stability bounds: closed form (Routh) vs crossings vs python-control."""

from __future__ import annotations

import zlib

import control as ct
import numpy as np
import pytest

from hydrohaptic.analysis.bounds import (
    is_hurwitz,
    max_gain,
    pc_boundary,
    pc_stable,
    routh_bound,
    stable,
)
from hydrohaptic.analysis.models import closed_loop_tf, loop_polys, pade
from hydrohaptic.onedim import OneDimParams

RNG = np.random.default_rng(20260413)


def random_params(rng: np.random.Generator, **fixed: object) -> OneDimParams:
    """Random but physical parameters around a heavy machine (log-uniform)."""

    def lu(lo: float, hi: float) -> float:
        return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))

    kw: dict[str, object] = dict(
        m_m=lu(0.1, 2.0), B_c=lu(0.5, 50.0), K_c=lu(20.0, 2000.0), B_h=lu(1.0, 50.0),
        K_h=lu(50.0, 2000.0), m_l=lu(200.0, 2e4), B_e=lu(1e3, 1e6), K_e=lu(1e3, 1e7),
        tau=lu(0.05, 1.0), omega_n=lu(1.0, 20.0), zeta=rng.uniform(0.2, 1.2),
        tau_f=lu(0.01, 0.2),
    )
    kw.update(fixed)
    return OneDimParams(**kw)  # type: ignore[arg-type]


def test_design_md_polynomial_for_ideal_machine() -> None:
    # design.md section 4: m_m s^3 + (B_h + B_c + G m_l) s^2 + (K_h + K_c + G B_e) s + G K_e
    p = OneDimParams(machine="ideal")
    D, N = loop_polys(p, "rate-force")
    G = 0.02
    chi = np.polynomial.polynomial.polyadd(D[::-1], G * N[::-1])[::-1]
    expect = [p.m_m, p.B_h + p.B_c + G * p.m_l, p.K_h + p.K_c + G * p.B_e, G * p.K_e]
    np.testing.assert_allclose(chi, expect, rtol=1e-14)


def test_eq_3_3_position_force_transfer_function() -> None:
    p = OneDimParams(machine="ideal", K_pos=2.0, K_for=1e-4)
    T = closed_loop_tf(p, "position-force")
    G = p.K_pos * p.K_for
    den = [p.m_m + G * p.m_l, p.B_h + p.B_c + G * p.B_e, p.K_h + p.K_c + G * p.K_e]
    ref = ct.tf([p.K_pos * p.B_h, p.K_pos * p.K_h], den)
    w = np.logspace(-2, 3, 50)
    np.testing.assert_allclose(T(1j * w), ref(1j * w), rtol=1e-9)


def test_rate_force_no_delay_routh_equals_python_control_boundary() -> None:
    p = OneDimParams()
    g_routh = float(routh_bound(p, "rate-force"))
    g_cross = float(max_gain(p, "rate-force"))
    assert np.isfinite(g_routh) and g_routh > 0
    assert g_cross == pytest.approx(g_routh, rel=1e-9)
    g_pc = pc_boundary(p, "rate-force", 0.9 * g_routh, 1.1 * g_routh, rtol=1e-9)
    assert g_pc == pytest.approx(g_routh, rel=1e-6)
    assert pc_stable(p, "rate-force", g_routh * (1 - 1e-6))
    assert not pc_stable(p, "rate-force", g_routh * (1 + 1e-6))


@pytest.mark.parametrize("machine", ["ideal", "first"])
@pytest.mark.parametrize("scheme", ["position-force", "rate-force", "rate-derivative"])
def test_closed_form_equals_crossings_on_random_points(machine: str, scheme: str) -> None:
    rng = np.random.default_rng(zlib.crc32(f"{machine}{scheme}".encode()))
    n_finite = 0
    for _ in range(40):
        p = random_params(rng, machine=machine)
        g_r = float(routh_bound(p, scheme))
        g_c = float(max_gain(p, scheme))
        if np.isinf(g_r):
            assert np.isinf(g_c) or g_c > 1e6
            # no finite gain destabilises: python-control agrees at a large gain
            assert pc_stable(p, scheme, 10.0)
        else:
            n_finite += 1
            assert g_c == pytest.approx(g_r, rel=1e-6)
    if machine == "first" and scheme == "rate-force":
        assert n_finite > 5


def test_random_verdicts_equal_python_control() -> None:
    """>= 1000 random points, several schemes, machines and Pade delays."""
    rng = np.random.default_rng(7)
    n = 0
    mismatches = []
    cases = [("rate-force", "first", 0.4), ("rate-force", "second", 0.2),
             ("position-force", "first", 0.4), ("rate-derivative", "ideal", 0.1),
             ("rate-force", "first", 0.0)]
    for scheme, machine, delay in cases:
        for _ in range(210):
            p = random_params(rng, machine=machine, delay=delay, pade_order=int(rng.integers(2, 7)))
            bound = float(max_gain(p, scheme))
            base = bound if np.isfinite(bound) else 1e-2
            G = base * float(np.exp(rng.uniform(np.log(0.2), np.log(5.0))))
            if abs(G / base - 1.0) < 1e-6:
                continue
            ours = bool(stable(p, scheme, G))
            theirs = pc_stable(p, scheme, G)
            n += 1
            if ours != theirs:
                mismatches.append((scheme, machine, delay, G, bound))
            # and the bound itself tells the same story
            assert ours == (G < bound), (scheme, machine, delay, G, bound)
    assert n >= 1000
    assert mismatches == []


def test_bound_with_delay_matches_python_control_boundary() -> None:
    for machine in ("first", "second"):
        p = OneDimParams(machine=machine, delay=0.4)
        g = float(max_gain(p, "rate-force"))
        g_pc = pc_boundary(p, "rate-force", 0.8 * g, 1.2 * g, rtol=1e-8)
        assert g_pc == pytest.approx(g, rel=1e-6)


def test_delay_shrinks_the_bound() -> None:
    p = OneDimParams()
    g0 = float(routh_bound(p, "rate-force"))
    g4 = float(max_gain(p.with_(delay=0.4), "rate-force"))
    assert g4 < 0.2 * g0
    delays = np.linspace(0.05, 1.0, 12)
    gs = [float(max_gain(p.with_(delay=float(d)), "rate-force")) for d in delays]
    assert all(b < a for a, b in zip(gs, gs[1:], strict=False))


def test_ideal_machine_rate_force_unbounded_for_heavy_load() -> None:
    # design.md: with H = 1 and a heavy load the quadratic Routh condition holds for all G
    p = OneDimParams(machine="ideal")
    assert np.isinf(float(routh_bound(p, "rate-force")))
    assert pc_stable(p, "rate-force", 1e3)


def test_grid_sweep_shape_and_agreement() -> None:
    p = OneDimParams(delay=0.4)
    m_l = np.logspace(2, 4, 30)
    G = np.logspace(-3, -1, 40)[:, None]
    verdict = stable(p, "rate-force", G, {"m_l": m_l})
    bound = max_gain(p, "rate-force", {"m_l": m_l})
    assert verdict.shape == (40, 30)
    np.testing.assert_array_equal(verdict, G < bound[None, :])


def test_pade_matches_python_control() -> None:
    for order in (1, 3, 6):
        num, den = pade(0.4, order)
        n_ref, d_ref = ct.pade(0.4, order)
        np.testing.assert_allclose(num / den[-1], np.asarray(n_ref) / d_ref[-1], rtol=1e-12)
        np.testing.assert_allclose(den / den[-1], np.asarray(d_ref) / d_ref[-1], rtol=1e-12)


def test_hurwitz_against_numpy_roots() -> None:
    rng = np.random.default_rng(3)
    # polynomials from random roots, half of them stable
    polys, truth = [], []
    for _ in range(400):
        k = int(rng.integers(2, 8))
        re = -np.abs(rng.normal(size=k)) * rng.choice([1.0, 1.0, 1.0, -1.0], size=k)
        c = np.real(np.poly(re + 0j))
        polys.append(np.concatenate([np.zeros(8 - c.size), c]) if c.size < 8 else c)
        truth.append(bool(np.all(re < 0)))
    out = [bool(is_hurwitz(np.trim_zeros(c, "f"))) for c in polys]
    assert out == truth
    assert 0.2 < np.mean(truth) < 0.8


def test_force_source_hand_variant_differs() -> None:
    p = OneDimParams(delay=0.4)
    g_comp = float(max_gain(p, "rate-force"))
    g_force = float(max_gain(p.with_(hand="force-source"), "rate-force"))
    assert g_force != pytest.approx(g_comp, rel=1e-3)
    g_pc = pc_boundary(p.with_(hand="force-source"), "rate-force", 0.8 * g_force,
                       1.2 * g_force)
    assert g_pc == pytest.approx(g_force, rel=1e-6)
