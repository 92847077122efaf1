"""Gain bounds of a 1-D teleoperation loop of seed 000 as one JSON-ready document.

:func:`stability_report` is what ``hydrohaptic stability --json`` prints and what the demo
report quotes. It works on any registered scheme (:func:`hydrohaptic.teleop.schemes`)
that has a linear model (:attr:`~hydrohaptic.teleop.SchemeSpec.linear`: a bound on the
product gain) or a 1-D law with a deadband and a gain grid (``oned.gain_grid``: the
largest gain on the grid whose simulated handle converges into the deadband); any other
raises :class:`NotApplicableError`, a ValueError naming the scheme and what it lacks.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from hydrohaptic.onedim import OneDimParams
from hydrohaptic.teleop.registry import scheme_spec, schemes
from hydrohaptic.teleop.spec import SchemeSpec


class NotApplicableError(ValueError):
    """The stability analysis does not apply to a scheme (the message says why)."""


def studied(spec: SchemeSpec) -> str | None:
    """How :func:`stability_report` bounds a scheme's gain: ``"linear"``,
    ``"simulation"``, or None where it cannot."""
    if spec.linear is not None:
        return "linear"
    if spec.oned is not None and spec.oned.deadband and spec.oned.gain_grid:
        return "simulation"
    return None


def stability_schemes() -> tuple[str, ...]:
    """Names of the registered schemes :func:`stability_report` applies to."""
    return tuple(s.name for s in schemes() if studied(s) is not None)


def gain_name(scheme: str) -> str:
    """Name of the gain that a scheme's ``max_gain`` bounds (``"K_vel*K_for"``, ``"K_r"``).

    Raises
    ------
    ValueError
        Unknown scheme; :class:`NotApplicableError` if it has no stability analysis.
    """
    spec = _applicable(scheme)
    if spec.linear is not None:
        return spec.linear.gain_name
    assert spec.oned is not None
    return spec.oned.gain


def _applicable(scheme: str) -> SchemeSpec:
    spec = scheme_spec(scheme)
    if studied(spec) is None:
        lacks = ("no 1-D law" if spec.oned is None else
                 "a 1-D law without a deadband convergence study (oned.deadband, "
                 "oned.gain_grid)")
        raise NotApplicableError(f"scheme {scheme!r} has no linear model and {lacks}: the "
                            f"stability analysis does not apply to it; it applies to "
                            f"{', '.join(stability_schemes())}")
    return spec


#: Name of the gain that ``max_gain`` bounds, per built-in scheme (:func:`gain_name` for
#: every registered one).
GAIN_NAMES = {s.name: gain_name(s.name) for s in schemes(load=False)
              if studied(s) is not None}
#: Grid of K_r [N/m per N] on which the rate-stiffness bound is searched (its
#: ``oned.gain_grid``).
STIFFNESS_GRID = np.asarray(scheme_spec("rate-stiffness").oned.gain_grid  # type: ignore[union-attr]
                            )


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _short(x: float) -> str:
    """``1e-4``, ``0.05``, ``10``: a grid end for the method's text."""
    mant, exp = f"{x:.6e}".split("e")
    e = int(exp)
    return f"{mant.rstrip('0').rstrip('.')}e{e}" if abs(e) >= 3 else f"{x:g}"


def stability_report(p: OneDimParams, scheme: str) -> dict[str, Any]:
    """The JSON document of ``hydrohaptic stability`` (pure; used by the command and tests).

    For a scheme with a linear model ``max_gain`` is the bound on the product gain
    (``K_pos K_for`` or ``K_vel K_for``, [-] or [1/s]): the closed-form Routh bound when
    the machine is ideal or first order without delay, else the first imaginary-axis
    crossing with the delay as a Pade approximant (also where the characteristic
    polynomial is beyond the closed form's degree 4). Without one (``rate-stiffness``) it is
    the largest value of the 1-D law's gain (``K_r`` [N/m per N]) on its grid (1e-4 ...
    10) for which the simulated handle converges into the deadband; ``null`` stands for
    infinity.

    Raises
    ------
    ValueError
        Unknown scheme; :class:`NotApplicableError` for a scheme with neither analysis.
    """
    from hydrohaptic.analysis.bounds import max_gain, routh_bound
    from hydrohaptic.analysis.models import command_gain, loop_polys, product_gain

    spec = _applicable(scheme)
    doc: dict[str, Any] = {"scheme": scheme, "params": p.as_dict(),
                           "gain_name": gain_name(scheme)}
    if spec.linear is None:
        from hydrohaptic.analysis.stiffness import convergence

        law = spec.oned
        assert law is not None
        grid = np.asarray(law.gain_grid, dtype=float)
        # the grid and the nominal gain in one simulation (element-wise: each the same as
        # alone), the nominal last
        c = convergence(p, {law.gain: np.append(grid, float(getattr(p, law.gain)))},
                        scheme=scheme)
        ok = c.converged[:-1]
        best = float(grid[ok].max()) if ok.any() else 0.0
        doc.update({
            "max_gain": best,
            "method": f"simulation (exact delay), {law.gain} grid "
                      f"{_short(grid.min())}..{_short(grid.max())}",
            "gain": float(getattr(p, law.gain)),
            "converged": bool(c.converged[-1]),
            "t_conv_s": _finite(float(c.t_conv[-1])),
            "force_overshoot": _finite(float(c.force_overshoot[-1])),
            f"converged_{law.gain}": grid[ok].tolist(),
        })
        return doc
    G = product_gain(p, scheme)
    D, N = loop_polys(p, scheme)
    closed_form = D.shape[-1] <= 5 and N.shape[-1] <= min(3, D.shape[-1])
    if p.delay == 0 and p.machine != "second" and closed_form:
        bound = float(routh_bound(p, scheme))
        method = "routh (closed form)"
    else:
        bound = float(max_gain(p, scheme))
        method = f"imaginary-axis crossing, Pade order {p.pade_order}"
    k = command_gain(p, scheme)
    doc.update({
        "max_gain": _finite(bound),
        "method": method,
        "gain": G,
        "stable": bool(G < bound),
        "max_K_for": _finite(bound / k),
        "delay_free_max_gain": _finite(float(max_gain(p.with_(delay=0.0), scheme))),
    })
    return doc
