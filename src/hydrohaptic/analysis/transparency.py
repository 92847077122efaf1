"""Transparency of the 1-D schemes: what the hand feels against what the environment is.

The hand feels, per master displacement (``s = j omega``)::

    Z_felt(s) = m_m s^2 + B_c s + K_c  +  F(s) E(s) H(s) C(s)        [N/m]

A transparent position-scaled link would feel ``G E(s)`` (``G = K_pos K_for``). Under
rate control ``C = K_vel / s`` so the feedback part is ``G E(s) H(s) / s``: the load mass
``m_l s^2`` becomes ``G m_l s`` (felt as viscosity) and the damping ``B_e s`` becomes
``G B_e`` (felt as a spring) — seed 000's finding, made quantitative by
:func:`apparent_parameters`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hydrohaptic.analysis.models import linear_model, machine_response, product_gain
from hydrohaptic.onedim import OneDimParams

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]


def _s(omega: ArrayLike) -> ComplexArray:
    return np.asarray(1j * np.asarray(omega, dtype=float))


def environment_impedance(p: OneDimParams, omega: ArrayLike) -> ComplexArray:
    """``E(j omega) = -m_l omega^2 + j B_e omega + K_e`` [N/m] (force per endpoint
    displacement); behind a compliant machine (``C_s > 0``) ``E / (1 + C_s E)``."""
    s = _s(omega)
    E = p.m_l * s * s + p.B_e * s + p.K_e
    return np.asarray(E / (1.0 + p.C_s * E))


def master_impedance(p: OneDimParams, omega: ArrayLike) -> ComplexArray:
    """``m_m s^2 + B_c s + K_c`` at ``s = j omega`` [N/m] (the handle alone)."""
    s = _s(omega)
    return np.asarray(p.m_m * s * s + p.B_c * s + p.K_c)


def feedback_impedance(p: OneDimParams, scheme: str, omega: ArrayLike) -> ComplexArray:
    """Feedback force per master displacement, ``F E H C`` at ``s = j omega`` [N/m].

    The delay is exact here (``exp(-j omega delay)``); ``F`` and ``C`` are the scheme's
    linear model (:attr:`hydrohaptic.teleop.SchemeSpec.linear`).
    """
    model = linear_model(scheme)
    s = _s(omega)
    H = machine_response(p, s) * np.exp(-s * p.delay)
    E = environment_impedance(p, omega)
    F = model.feedback(p.as_dict(), s)
    if model.command == "position":
        return np.asarray(F * E * H * p.K_pos)
    return np.asarray(F * E * H * p.K_vel / s)


def felt_impedance(p: OneDimParams, scheme: str, omega: ArrayLike,
                   include_master: bool = True) -> ComplexArray:
    """Impedance the hand feels, force per master displacement [N/m].

    Examples
    --------
    >>> p = OneDimParams(machine="ideal", m_m=1e-9, B_c=0.0, K_c=0.0, B_e=0.0, K_e=0.0)
    >>> k, b = apparent_parameters(felt_impedance(p, "rate-force", [2.0]), [2.0])
    >>> bool(np.isclose(b[0], p.K_vel * p.K_for * p.m_l))   # mass felt as viscosity
    True
    """
    Z = feedback_impedance(p, scheme, omega)
    if include_master:
        Z = Z + master_impedance(p, omega)
    return np.asarray(Z)


def scaled_environment_impedance(p: OneDimParams, scheme: str, omega: ArrayLike
                                 ) -> ComplexArray:
    """``G E(j omega)``: what a transparent link with the scheme's product gain would feel [N/m]."""
    return np.asarray(product_gain(p, scheme) * environment_impedance(p, omega))


def apparent_parameters(Z: ArrayLike, omega: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Apparent stiffness ``Re Z`` [N/m] and damping ``Im Z / omega`` [N s/m] of ``Z(j omega)``.

    A mass ``m`` shows as the negative stiffness ``-m omega^2``.
    """
    Z = np.asarray(Z, dtype=complex)
    w = np.asarray(omega, dtype=float)
    return np.asarray(Z.real), np.asarray(Z.imag / w)


def impedance_matched(p: OneDimParams) -> OneDimParams:
    """Master set by seed 000 eq. 3.6: ``m_m = G m_l``, ``B_c = G B_e``, ``K_c = G K_e``
    with ``G = K_pos K_for``."""
    G = p.K_pos * p.K_for
    return p.with_(m_m=G * p.m_l, B_c=G * p.B_e, K_c=G * p.K_e)


def force_ratio(p: OneDimParams, scheme: str, omega: ArrayLike) -> ComplexArray:
    """Feedback force over total handle force, ``f_fb / (f_fb + f_master)``, at ``j omega``.

    With eq. 3.6 matching and ``H = 1`` it is exactly 1/2 at every frequency: the hand
    feels a fixed fraction of the (scaled) environment force.
    """
    Zf = feedback_impedance(p, scheme, omega)
    return np.asarray(Zf / (Zf + master_impedance(p, omega)))


@dataclass(frozen=True)
class MatchingCheck:
    """Flatness of the force response up to ``f_max`` [Hz]: ``max |r(f)/r(0) - 1|``."""

    f_max: float
    max_deviation: float
    flat: bool


def impedance_matching_check(p: OneDimParams, f_max: float = 2.0, tol: float = 0.05
                             ) -> MatchingCheck:
    """Check eq. 3.6: is the position-force force response flat within ``tol`` to ``f_max``?

    Examples
    --------
    >>> q = impedance_matched(OneDimParams(machine="ideal", K_pos=1.0, K_for=1e-4))
    >>> impedance_matching_check(q).flat
    True
    """
    f = np.linspace(1e-3, f_max, 400)
    r = force_ratio(p, "position-force", 2 * np.pi * f)
    r0 = force_ratio(p, "position-force", [1e-6])[0]
    dev = float(np.max(np.abs(r / r0 - 1.0)))
    return MatchingCheck(f_max, dev, dev <= tol)
