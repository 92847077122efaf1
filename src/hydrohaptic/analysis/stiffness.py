"""Stiffness feedback (seed 000 section 3.2.2): convergence into the deadband, mapped numerically.

Seed 000 could not prove that the handle enters the deadband in finite time. Here the
1-D loop (:func:`hydrohaptic.onedim.simulate`, scheme ``rate-stiffness``, exact delay) is
integrated over parameter grids at once, from a hand that pulls towards
``x_des`` beyond the deadband while the endpoint is against the environment.

A necessary condition follows from the statics inside the deadband: the handle rests at
``x_m = K_h x_des / (K_h + K_c)``, so it can rest within ``x_db`` only if the stiffness
can reach ``K_need = K_h (x_des - x_db) / x_db``; with saturation ``K_max < K_need`` it
never converges (:func:`required_stiffness`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hydrohaptic.onedim import OneDimParams, simulate

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def required_stiffness(K_h: ArrayLike, x_des: ArrayLike, x_db: ArrayLike) -> FloatArray:
    """``K_need = K_h (x_des - x_db) / x_db`` [N/m]: stiffness that holds the handle at the
    deadband edge against a hand pulling to ``x_des``."""
    K_h, x_des, x_db = (np.asarray(a, dtype=float) for a in (K_h, x_des, x_db))
    return np.asarray(K_h * (np.abs(x_des) - x_db) / x_db)


@dataclass(frozen=True)
class Convergence:
    """Convergence of stiffness feedback over a grid (arrays of the grid's shape).

    Attributes
    ----------
    converged : bool array
        The handle is inside the deadband (``|x_m| <= x_db (1 + tol)``) from ``t_conv`` to
        the end of the run.
    t_conv : float array
        Time of the last entry into the deadband [s] (``nan`` if not converged).
    force_overshoot : float array
        ``max f_e / f_e(end) - 1`` [-]: the endpoint force overshoot the machine lag causes.
    handle_overshoot : float array
        Largest excursion of the handle past the far side of the deadband, over ``x_db`` [-].
    f_final : float array
        Endpoint force at the end [N].
    """

    converged: BoolArray
    t_conv: FloatArray
    force_overshoot: FloatArray
    handle_overshoot: FloatArray
    f_final: FloatArray


def convergence(p: OneDimParams, sweep: Mapping[str, ArrayLike] | None = None, *,
                x_des: float | ArrayLike = 0.006, duration: float = 15.0, dt: float = 1e-3,
                tol: float = 0.02, scheme: str = "rate-stiffness") -> Convergence:
    """Map convergence into the deadband over a parameter grid (one vectorised simulation).

    Parameters
    ----------
    p : OneDimParams
        Nominal parameters (``x_db``, ``K_r``, ``K_max``, machine, delay ...).
    sweep : mapping, optional
        Parameter name -> array (broadcast into one grid).
    x_des : float or array
        Where the hand pulls the handle [m] (beyond ``x_db``).
    duration, dt : float
        Run length and step [s].
    tol : float
        Relative tolerance on the deadband edge.
    scheme : str
        The scheme whose 1-D law is simulated (one whose command has the deadband).

    Examples
    --------
    >>> c = convergence(OneDimParams(), {"K_r": [0.01, 0.1]}, duration=8.0)
    >>> c.converged.tolist()  # K_r 0.01 is still outside the deadband after 8 s
    [False, True]
    >>> convergence(OneDimParams(), {"K_r": [0.01, 0.1]}, duration=20.0).converged.tolist()
    [True, True]
    """
    r = simulate(p, scheme, duration=duration, dt=dt, x_des=x_des, sweep=sweep)
    x_db = np.broadcast_to(np.asarray((sweep or {}).get("x_db", p.x_db), dtype=float),
                           r.x_m.shape[1:])
    inside = np.abs(r.x_m) <= x_db * (1.0 + tol)
    outside = ~inside
    n = r.t.size
    # index of the last sample outside the deadband (-1 if always inside)
    last_out = np.where(outside.any(axis=0),
                        n - 1 - np.argmax(outside[::-1], axis=0), -1)
    converged = last_out < n - 1
    t_conv = np.where(converged, r.t[np.clip(last_out + 1, 0, n - 1)], np.nan)
    f_end = r.f_e[-1]
    sgn = np.sign(np.where(f_end != 0, f_end, 1.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        f_over = np.where(np.abs(f_end) > 0, (sgn * r.f_e).max(axis=0) / np.abs(f_end) - 1.0,
                          np.nan)
    x_sign = np.sign(np.asarray(x_des, dtype=float))
    far = np.maximum(-(x_sign * r.x_m) - x_db, 0.0).max(axis=0) / x_db
    return Convergence(np.asarray(converged), np.asarray(t_conv), np.asarray(f_over),
                       np.asarray(far), np.asarray(f_end))


def quasi_static_rate(p: OneDimParams, x_des: float) -> FloatArray:
    """Rate [1/s] of the quasi-static approach to the deadband edge (ideal machine).

    Holding the handle at ``x_m = K_h x_des / (K_h + K_c(f_e))`` and linearising about
    ``K_need``: ``d f_e/dt = K_e K_vel (x_m - x_db) = -lambda (f_e - f_need)`` with
    ``lambda = K_e K_vel K_r K_h x_des / (K_h + K_need)^2``. Without lag the handle only
    approaches the edge exponentially; the machine lag's overshoot is what carries it in.
    """
    K_need = required_stiffness(p.K_h, x_des, p.x_db)
    K_e = p.K_e / (1.0 + p.C_s * p.K_e)  # the static stiffness behind the machine's compliance
    return np.asarray(K_e * p.K_vel * p.K_r * p.K_h * abs(x_des) / (p.K_h + K_need) ** 2)
