"""Gain bounds of a 1-D teleoperation loop of seed 000 as one JSON-ready document.

:func:`stability_report` is what ``hydrohaptic stability --json`` prints and what the demo
report quotes.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from hydrohaptic.onedim import OneDimParams

#: Name of the gain that ``max_gain`` bounds, per scheme.
GAIN_NAMES = {
    "position-force": "K_pos*K_for",
    "rate-force": "K_vel*K_for",
    "rate-derivative": "K_vel*K_for",
    "rate-stiffness": "K_r",
}
#: Grid of K_r [N/m per N] on which the rate-stiffness bound is searched.
STIFFNESS_GRID = np.logspace(-4, 1, 26)


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def stability_report(p: OneDimParams, scheme: str) -> dict[str, Any]:
    """The JSON document of ``hydrohaptic stability`` (pure; used by the command and tests).

    For the linear schemes ``max_gain`` is the bound on the product gain
    (``K_pos K_for`` or ``K_vel K_for``, [-] or [1/s]): the closed-form Routh bound when
    the machine is ideal or first order without delay, else the first imaginary-axis
    crossing with the delay as a Pade approximant. For ``rate-stiffness`` it is the
    largest ``K_r`` [N/m per N] on a grid (1e-4 ... 10) for which the simulated handle
    converges into the deadband; ``null`` stands for infinity.
    """
    from hydrohaptic.analysis.bounds import max_gain, routh_bound
    from hydrohaptic.analysis.models import product_gain

    doc: dict[str, Any] = {"scheme": scheme, "params": p.as_dict(),
                           "gain_name": GAIN_NAMES[scheme]}
    if scheme == "rate-stiffness":
        from hydrohaptic.analysis.stiffness import convergence

        c = convergence(p, {"K_r": STIFFNESS_GRID})
        ok = c.converged
        best = float(STIFFNESS_GRID[ok].max()) if ok.any() else 0.0
        here = convergence(p)
        doc.update({
            "max_gain": best,
            "method": "simulation (exact delay), K_r grid 1e-4..10",
            "gain": p.K_r,
            "converged": bool(here.converged),
            "t_conv_s": _finite(float(here.t_conv)),
            "force_overshoot": _finite(float(here.force_overshoot)),
            "converged_K_r": STIFFNESS_GRID[ok].tolist(),
        })
        return doc
    G = product_gain(p, scheme)
    if p.delay == 0 and p.machine != "second":
        bound = float(routh_bound(p, scheme))
        method = "routh (closed form)"
    else:
        bound = float(max_gain(p, scheme))
        method = f"imaginary-axis crossing, Pade order {p.pade_order}"
    k = p.K_pos if scheme.startswith("position") else p.K_vel
    doc.update({
        "max_gain": _finite(bound),
        "method": method,
        "gain": G,
        "stable": bool(G < bound),
        "max_K_for": _finite(bound / k),
        "delay_free_max_gain": _finite(float(max_gain(p.with_(delay=0.0), scheme))),
    })
    return doc
