"""Passivity: Llewellyn's absolute stability of the teleoperator two-port.

The time-domain passivity observer/controller (after Ryu & Hannaford), a control block
of the schemes, is :class:`hydrohaptic.teleop.passivity.PassivityController`.

Two-port in hybrid form, hand port (f_h, v_m) and environment port (f_e, v_e)::

    [ f_h  ]   [ h11  h12 ] [ v_m ]
    [ -v_e ] = [ h21  h22 ] [ f_e ]

For the schemes of seed 000 (machine ``H``, ``Z_m = m_m s + B_c + K_c/s``):

- position + direct force: ``h11 = Z_m``, ``h12 = K_for``, ``h21 = -K_pos H``, ``h22 = 0``;
- rate + direct force: ``h21 = -K_vel H / s`` (the command integrates);
- rate + force derivative: ``h12 = K_for s/(tau_f s + 1)``, ``h21 = -K_vel H / s``.

In general ``h12 = F(s)`` and ``h21 = -C(s) H``, from the scheme's linear model
(:attr:`hydrohaptic.teleop.SchemeSpec.linear`).

Llewellyn: the two-port is absolutely stable (stable with every passive hand and
environment) iff, for all frequencies, ``Re h11 >= 0``, ``Re h22 >= 0`` and
``eta = 2 Re h11 Re h22 - Re(h12 h21) - |h12 h21| >= 0``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hydrohaptic.analysis.models import linear_model, machine_response
from hydrohaptic.onedim import OneDimParams

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]


def hybrid_parameters(
    p: OneDimParams, scheme: str, omega: ArrayLike, *, delay: float | None = None
) -> tuple[ComplexArray, ComplexArray, ComplexArray, ComplexArray]:
    """Hybrid parameters (h11, h12, h21, h22) of a scheme's two-port at ``s = j omega``.

    Parameters
    ----------
    p : OneDimParams
        Parameters (gains ``K_pos``/``K_vel``, ``K_for``, master, machine).
    scheme : str
        A registered scheme with a linear model (``position-force``, ``rate-force``,
        ``rate-derivative``...).
    omega : array_like
        Frequencies [rad/s], > 0.
    delay : float, optional
        Overrides ``p.delay`` [s]; the delay is exact (``exp(-j omega T)``).

    Returns
    -------
    h11 [N s/m], h12 [-], h21 [-], h22 [m/(N s)] : complex arrays
    """
    model = linear_model(scheme)
    w = np.asarray(omega, dtype=float)
    s = 1j * w
    T = p.delay if delay is None else delay
    H = machine_response(p, s) * np.exp(-s * T)
    h11 = (p.m_m + p.m_h) * s + p.B_c + p.K_c / s
    h22 = np.zeros_like(s)
    h12 = model.feedback(p.as_dict(), s)
    if model.command == "position":
        h21 = -p.K_pos * H
    else:
        h21 = -p.K_vel * H / s
    return h11, h12, h21, h22


def llewellyn_eta(h11: ArrayLike, h12: ArrayLike, h21: ArrayLike, h22: ArrayLike
                  ) -> FloatArray:
    """Llewellyn's ``eta = 2 Re h11 Re h22 - Re(h12 h21) - |h12 h21|`` (per frequency)."""
    h11, h12, h21, h22 = (np.asarray(h, dtype=complex) for h in (h11, h12, h21, h22))
    p = h12 * h21
    return np.asarray(2.0 * h11.real * h22.real - p.real - np.abs(p))


@dataclass(frozen=True)
class LlewellynResult:
    """Outcome of Llewellyn's test over a frequency grid.

    ``absolutely_stable`` is True when ``Re h11 >= 0``, ``Re h22 >= 0`` and ``eta >= 0``
    hold (to ``tol``) at every frequency; ``worst_omega`` [rad/s] is where ``eta`` is least.
    """

    absolutely_stable: bool
    min_eta: float
    worst_omega: float
    min_re_h11: float
    min_re_h22: float


def llewellyn(p: OneDimParams, scheme: str, omega: ArrayLike | None = None, *,
              delay: float | None = None, tol: float = 1e-12) -> LlewellynResult:
    """Llewellyn's absolute-stability criterion for a scheme's two-port.

    Examples
    --------
    >>> llewellyn(OneDimParams(machine="ideal"), "position-force").absolutely_stable
    True
    >>> llewellyn(OneDimParams(machine="ideal"), "rate-force").absolutely_stable
    False
    """
    w = np.logspace(-3, 3, 2000) if omega is None else np.asarray(omega, dtype=float)
    h11, h12, h21, h22 = hybrid_parameters(p, scheme, w, delay=delay)
    eta = llewellyn_eta(h11, h12, h21, h22)
    scale = np.abs(h12 * h21) + 1e-300
    eta_rel = eta / scale
    i = int(np.argmin(eta_rel))
    ok = bool(np.all(h11.real >= -tol) and np.all(h22.real >= -tol)
              and np.all(eta_rel >= -1e-9))
    return LlewellynResult(ok, float(eta[i]), float(w[i]), float(h11.real.min()),
                           float(h22.real.min()))
