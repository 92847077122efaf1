"""Figures for docs/analysis.md: ``python -m hydrohaptic.analysis.figures [OUT_DIR]``.

Writes ``analysis_*.png`` (default ``docs/figures``) and prints the numbers quoted in
the docs as JSON. Every figure is computed from the default :class:`OneDimParams`
(heavy machine: m_l = 2 t, B_e = 1e5 N s/m, K_e = 1e5 N/m, first-order lag 0.4 s).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hydrohaptic.analysis.bounds import max_gain, stable  # noqa: E402
from hydrohaptic.analysis.stiffness import convergence  # noqa: E402
from hydrohaptic.analysis.transparency import (  # noqa: E402
    felt_impedance,
    force_ratio,
    impedance_matched,
    scaled_environment_impedance,
)
from hydrohaptic.onedim import OneDimParams, growth_ratio, simulate  # noqa: E402


def _sim_threshold(p: OneDimParams, bound: float) -> float:
    """Smallest factor of ``bound`` at which the exact-delay simulation grows."""
    fac = np.linspace(0.8, 1.2, 17)
    r = simulate(p, "rate-force", duration=60.0, x_m0=1e-3,
                 sweep={"K_for": fac * bound / p.K_vel}, decimate=10)
    grow = growth_ratio(r.x_m, r.t, 15.0) > 1.0
    return float(fac[np.argmax(grow)] * bound) if grow.any() else float("nan")


def fig_bounds_vs_delay(out: Path, facts: dict[str, Any]) -> None:
    p = OneDimParams()
    delays = np.linspace(0.02, 1.0, 50)
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for scheme, style in (("rate-force", "-"), ("rate-derivative", "--"),
                          ("position-force", ":")):
        g = [float(max_gain(p.with_(delay=float(d)), scheme)) for d in delays]
        ax.semilogy(delays, g, style, label=f"{scheme} (Pade 6)")
        facts[f"{scheme}_bound_delay_0.4"] = float(max_gain(p.with_(delay=0.4), scheme))
        facts[f"{scheme}_bound_no_delay"] = float(max_gain(p, scheme))
    sims = []
    for d in (0.2, 0.4, 0.8):
        q = p.with_(delay=d)
        b = float(max_gain(q, "rate-force"))
        sims.append((d, _sim_threshold(q, b), b))
    facts["rate_force_sim_threshold"] = [{"delay": d, "sim": s, "pade": b} for d, s, b in sims]
    ax.semilogy([s[0] for s in sims], [s[1] for s in sims], "ko", mfc="none",
                label="rate-force, exact-delay simulation")
    ax.set_xlabel("machine delay [s] (plus first-order lag tau = 0.4 s)")
    ax.set_ylabel("largest stable product gain G")
    ax.set_title("Stable below each curve")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "analysis_bounds_vs_delay.png", dpi=110)
    plt.close(fig)


def fig_stability_map(out: Path, facts: dict[str, Any]) -> None:
    """Verdict map over (m_l, G) and bound over (B_e, m_l), rate + direct force, 0.4 s delay."""
    p = OneDimParams(delay=0.4)
    m_l = np.logspace(2, 4.5, 200)
    G = np.logspace(-4, 0, 200)[:, None]
    v = stable(p, "rate-force", G, {"m_l": m_l})
    B_e = np.logspace(3, 6, 120)[:, None]
    bound = max_gain(p, "rate-force", {"m_l": m_l[None, ::2], "B_e": B_e})
    bound0 = max_gain(p.with_(delay=0.0), "rate-force", {"m_l": m_l[None, ::2], "B_e": B_e})
    fig, axs = plt.subplots(1, 2, figsize=(11, 4.2))
    axs[0].pcolormesh(m_l, G[:, 0], v, cmap="RdYlGn", shading="auto", vmin=0, vmax=1)
    axs[0].plot(m_l, max_gain(p, "rate-force", {"m_l": m_l}), "k", lw=1)
    axs[0].set_xscale("log")
    axs[0].set_yscale("log")
    axs[0].set_xlabel("load mass m_l [kg]")
    axs[0].set_ylabel("G = K_vel K_for [1/s]")
    axs[0].set_title("rate + force, delay 0.4 s: stable (green)")
    cs = axs[1].contourf(m_l[::2], B_e[:, 0], np.log10(bound), levels=20, cmap="viridis")
    fig.colorbar(cs, ax=axs[1], label="log10 max G, delay 0.4 s")
    with np.errstate(divide="ignore"):
        lvl = np.log10(np.where(np.isfinite(bound0), bound0, 1e6))
    c2 = axs[1].contour(m_l[::2], B_e[:, 0], lvl, levels=[-2, -1, 0], colors="w",
                        linewidths=0.8)
    axs[1].clabel(c2, fmt="no delay: 1e%d")
    axs[1].set_xscale("log")
    axs[1].set_yscale("log")
    axs[1].set_xlabel("load mass m_l [kg]")
    axs[1].set_ylabel("environment damping B_e [N s/m]")
    axs[1].set_title("bound on K_vel K_for")
    fig.tight_layout()
    fig.savefig(out / "analysis_stability_map.png", dpi=110)
    plt.close(fig)
    facts["map_bound_range_delay_0.4"] = [float(bound.min()), float(bound.max())]


def fig_transparency(out: Path, facts: dict[str, Any]) -> None:
    w = np.logspace(-1.5, 2, 300)
    p = OneDimParams(machine="ideal", K_pos=1.0, K_for=1e-4, K_vel=1.0)
    fig, axs = plt.subplots(1, 2, figsize=(11, 4.2))
    target = scaled_environment_impedance(p, "position-force", w) / (1j * w)
    axs[0].loglog(w / (2 * np.pi), np.abs(target), "k", lw=2, label="G E(jw)/jw (target)")
    for scheme, q, lab in (("position-force", p, "position + force, H = 1"),
                           ("position-force", p.with_(machine="first"),
                            "position + force, tau = 0.4 s"),
                           ("rate-force", p, "rate + force, H = 1"),
                           ("rate-derivative", p, "rate + derivative, H = 1")):
        Z = felt_impedance(q, scheme, w, include_master=False) / (1j * w)
        axs[0].loglog(w / (2 * np.pi), np.abs(Z), label=lab)
    axs[0].set_xlabel("frequency [Hz]")
    axs[0].set_ylabel("|felt force / handle velocity| [N s/m]")
    axs[0].set_title("felt (feedback) vs environment impedance")
    axs[0].legend(fontsize=8)
    axs[0].grid(True, which="both", alpha=0.3)
    # mass felt as viscosity: apparent damping of rate + force, against G m_l
    Zr = felt_impedance(p, "rate-force", w, include_master=False)
    Zp = felt_impedance(p, "position-force", w, include_master=False)
    G = p.K_for
    axs[1].semilogx(w / (2 * np.pi), Zr.imag / w / (G * p.m_l), label="rate: damping / (G m_l)")
    axs[1].semilogx(w / (2 * np.pi), Zr.real / (G * p.B_e), label="rate: stiffness / (G B_e)")
    axs[1].semilogx(w / (2 * np.pi), -(Zp.real - G * p.K_e) / w**2 / (G * p.m_l),
                    label="position: mass / (G m_l)")
    axs[1].set_ylim(-1, 3)
    axs[1].set_xlabel("frequency [Hz]")
    axs[1].set_ylabel("apparent parameter (normalised)")
    axs[1].set_title("load mass felt as viscosity, damping as a spring")
    axs[1].legend(fontsize=8)
    axs[1].grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "analysis_transparency.png", dpi=110)
    plt.close(fig)
    # impedance matching
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    f = np.linspace(0.01, 5.0, 400)
    matched = impedance_matched(p)
    for q, lab in ((matched, "matched (eq. 3.6), H = 1"),
                   (matched.with_(machine="first"), "matched, tau = 0.4 s"),
                   (p, "unmatched master")):
        ax.plot(f, np.abs(force_ratio(q, "position-force", 2 * np.pi * f)), label=lab)
    ax.axvline(2.0, c="k", ls=":", lw=0.8)
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("|f_fb / f_hand|")
    ax.set_title("position + force: force response")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "analysis_impedance_matching.png", dpi=110)
    plt.close(fig)
    facts["matched_master"] = {"m_m": matched.m_m, "B_c": matched.B_c, "K_c": matched.K_c}


def fig_stiffness(out: Path, facts: dict[str, Any]) -> None:
    K_r = np.logspace(-3, 0, 16)[:, None]
    K_e = np.logspace(4, 7, 16)[None, :]
    fig, axs = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, d in zip(axs, (0.0, 0.4), strict=True):
        p = OneDimParams(delay=d)
        c = convergence(p, {"K_r": K_r, "K_e": K_e}, duration=15.0)
        t = np.where(c.converged, c.t_conv, np.nan)
        m = ax.pcolormesh(K_e[0], K_r[:, 0], t, shading="auto", cmap="magma_r", vmin=0,
                          vmax=15)
        ax.contour(K_e[0], K_r[:, 0], c.force_overshoot, levels=[0.25, 0.5], colors="c",
                   linewidths=0.8)
        fig.colorbar(m, ax=ax, label="time into deadband [s] (white: not within 15 s)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("environment stiffness K_e [N/m]")
        ax.set_ylabel("stiffness gain K_r [N/m per N]")
        ax.set_title(f"stiffness feedback, tau 0.4 s, delay {d} s")
        facts[f"stiffness_converged_fraction_delay_{d}"] = float(c.converged.mean())
        facts[f"stiffness_max_force_overshoot_delay_{d}"] = float(np.nanmax(c.force_overshoot))
        facts[f"stiffness_median_t_conv_delay_{d}"] = float(np.nanmedian(t))
    fig.tight_layout()
    fig.savefig(out / "analysis_stiffness_convergence.png", dpi=110)
    plt.close(fig)


def fig_passivity(out: Path, facts: dict[str, Any]) -> None:
    p = OneDimParams(delay=0.4)
    b = float(max_gain(p, "rate-force"))
    kf = 1.5 * b / p.K_vel
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for pas, lab in ((False, "direct force feedback"), (True, "with passivity controller")):
        r = simulate(p, "rate-force", duration=30.0, x_des=0.004, sweep={"K_for": kf},
                     passivity=pas, decimate=10)
        ax.plot(r.t, np.clip(r.x_m * 1e3, -20, 20), label=lab)
        facts[f"passivity_{pas}_max_abs_x_m_mm"] = float(np.abs(r.x_m).max() * 1e3)
    ax.set_ylim(-20, 20)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("handle position x_m [mm] (clipped)")
    ax.set_title("rate + force at 1.5x the 0.4 s-delay bound")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "analysis_passivity.png", dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    """Write all figures into ``argv[0]`` (default docs/figures) and print the facts."""
    args = sys.argv[1:] if argv is None else argv
    out = Path(args[0]) if args else Path("docs/figures")
    out.mkdir(parents=True, exist_ok=True)
    facts: dict[str, Any] = {}
    for fn in (fig_bounds_vs_delay, fig_stability_map, fig_transparency, fig_stiffness,
               fig_passivity):
        fn(out, facts)
    sys.stdout.write(json.dumps(facts, indent=2) + "\n")


if __name__ == "__main__":
    main()
