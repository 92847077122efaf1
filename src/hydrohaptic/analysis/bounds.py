"""Stability bounds on the product gain ``G`` of the 1-D loops: closed form, vectorised
numerics, and python-control references (for checks, never inside a grid loop).

The closed-loop characteristic polynomial is ``chi(s) = D(s) + G N(s)``
(:func:`hydrohaptic.analysis.models.loop_polys`). The *bound* is

    max_gain = sup { G > 0 : chi is Hurwitz for every gain in (0, G) },

``inf`` when no finite gain destabilises and ``0`` when the loop is unstable for every
small gain.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hydrohaptic.analysis.models import (
    closed_loop_poles,
    command_gain,
    loop_polys,
    padd,
    pmul,
    poly,
)
from hydrohaptic.onedim import OneDimParams

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


# -- Routh-Hurwitz --------------------------------------------------------------------------
def routh_first_column(coeffs: ArrayLike) -> FloatArray:
    """First column of the Routh array of batched polynomials (highest power first).

    Returns an array of shape ``(..., degree + 1)``. A zero pivot yields ``nan``/``inf``
    in the rows below it (the polynomial is then not Hurwitz). Internally the
    coefficient axis is put first so every row operation is one contiguous numpy op.
    """
    c = np.moveaxis(np.asarray(coeffs, dtype=float), -1, 0)
    n = c.shape[0]
    width = (n + 1) // 2
    a = np.zeros((width, *c.shape[1:]))
    b = np.zeros((width, *c.shape[1:]))
    a[: len(range(0, n, 2))] = c[0::2]
    b[: len(range(1, n, 2))] = c[1::2]
    col = np.empty((n, *c.shape[1:]))
    col[0] = a[0]
    with np.errstate(divide="ignore", invalid="ignore"):
        for i in range(1, n):
            col[i] = b[0]
            nxt = np.zeros_like(a)
            nxt[:-1] = a[1:] - (a[0] / b[0]) * b[1:]
            a, b = b, nxt
    return np.moveaxis(col, 0, -1)


def is_hurwitz(coeffs: ArrayLike) -> BoolArray:
    """True where every root of the (batched) polynomial has a negative real part.

    Routh's criterion: no sign change (and no zero) in the first column.

    Examples
    --------
    >>> is_hurwitz([[1.0, 3.0, 3.0, 1.0], [1.0, 0.0, 1.0, 1.0]]).tolist()
    [True, False]
    """
    col = routh_first_column(coeffs)
    sgn = np.sign(col[..., :1])
    return np.asarray(np.all(col * sgn > 0.0, axis=-1))


def stable(p: OneDimParams, scheme: str, G: ArrayLike,
           sweep: Mapping[str, ArrayLike] | None = None) -> BoolArray:
    """Vectorised verdict: is the loop stable at product gain ``G`` (broadcast with sweep)?"""
    D, N = loop_polys(p, scheme, sweep)
    G = np.asarray(G, dtype=float)[..., None]
    return is_hurwitz(padd(D, G * N))


# -- closed form ------------------------------------------------------------------------------
def _smallest_positive_root(c2: FloatArray, c1: FloatArray, c0: FloatArray) -> FloatArray:
    """Smallest positive real root of ``c2 G^2 + c1 G + c0`` (``inf`` if none), batched."""
    c2, c1, c0 = np.broadcast_arrays(*(np.asarray(c, dtype=float) for c in (c2, c1, c0)))
    out = np.full(c0.shape, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = c1 * c1 - 4.0 * c2 * c0
        sq = np.sqrt(np.where(disc >= 0, disc, 0.0))
        q = -0.5 * (c1 + np.where(c1 >= 0, sq, -sq))
        r1 = np.where(c2 != 0, q / c2, np.inf)
        r2 = np.where(q != 0, c0 / q, np.inf)
        lin = np.where(c1 != 0, -c0 / c1, np.inf)
    quad = c2 != 0
    cand = np.stack([np.where(quad, r1, lin), np.where(quad, r2, np.inf)])
    ok = (cand > 0) & np.isfinite(cand) & (disc >= 0)[None] | (~quad[None] & (cand > 0))
    cand = np.where(ok, cand, np.inf)
    out = np.minimum(out, cand.min(axis=0))
    return out


def routh_bound_from_polys(D: ArrayLike, N: ArrayLike) -> FloatArray:
    """Closed-form Routh bound for ``D + G N`` with ``deg D <= 4`` and ``deg N <= 2``.

    With ``a_k = d_k + G n_k`` (``n_4 = n_3 = 0``), Lienard-Chipart gives
    degree 2: all ``a_k > 0``;
    degree 3: ``a_k > 0`` and ``a_2 a_1 - a_3 a_0 > 0``;
    degree 4: ``a_k > 0`` and ``a_3 a_2 a_1 - a_4 a_1^2 - a_3^2 a_0 > 0``.
    The determinant is a quadratic ``c_2 G^2 + c_1 G + c_0``; the bound is the first
    positive gain where any condition fails.
    """
    D = np.asarray(D, dtype=float)
    N = np.asarray(N, dtype=float)
    deg = D.shape[-1] - 1
    if deg > 4 or N.shape[-1] > 3 or N.shape[-1] > D.shape[-1]:
        raise ValueError("closed form needs deg D <= 4 and deg N <= 2")
    d = D[..., ::-1]  # lowest power first: d[..., k] multiplies s^k
    n = np.zeros_like(d)
    n[..., : N.shape[-1]] = N[..., ::-1]
    d0, d1, d2 = d[..., 0], d[..., 1], d[..., 2]
    n0, n1, n2 = n[..., 0], n[..., 1], n[..., 2]
    # coefficient positivity: a_k(G) = d_k + G n_k fails at -d_k/n_k if n_k < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        g_pos = np.where(n < 0, -d / n, np.inf).min(axis=-1)
    zero = np.zeros_like(d0)
    if deg == 2:
        c2, c1, c0 = zero, zero, np.ones_like(d0)
    elif deg == 3:
        d3 = d[..., 3]
        c2 = n2 * n1
        c1 = d2 * n1 + d1 * n2 - d3 * n0
        c0 = d2 * d1 - d3 * d0
    else:
        d3, d4 = d[..., 3], d[..., 4]
        c2 = d3 * n2 * n1 - d4 * n1 * n1
        c1 = d3 * (d2 * n1 + d1 * n2) - 2.0 * d4 * d1 * n1 - d3 * d3 * n0
        c0 = d3 * d2 * d1 - d4 * d1 * d1 - d3 * d3 * d0
    g_det = _smallest_positive_root(c2, c1, c0)
    bound = np.minimum(g_pos, g_det)
    # unstable at G -> 0+ (determinant or a coefficient negative there): bound 0
    low_bad = (c0 < 0) | ((c0 == 0) & (c1 <= 0)) | np.any((d < 0) | ((d == 0) & (n <= 0)),
                                                            axis=-1)
    return np.asarray(np.where(low_bad, 0.0, bound))


def routh_bound(p: OneDimParams, scheme: str,
                sweep: Mapping[str, ArrayLike] | None = None) -> FloatArray:
    """Closed-form (Routh) bound on the product gain, without delay, machine ideal or first order.

    For rate + direct force with ``H = 1/(tau s + 1)`` the characteristic polynomial is
    ``tau m s^4 + (m + tau B) s^3 + (B + tau K + G m_l) s^2 + (K + G B_e) s + G K_e``
    (``m = m_m + m_h``, ``B = B_c + B_h``, ``K = K_c + K_h``), and the bound is the first
    positive root of ``a_3 a_2 a_1 - a_4 a_1^2 - a_3^2 a_0`` (a quadratic in ``G``).

    Raises
    ------
    ValueError
        With a delay or a second-order machine (no closed form: use :func:`max_gain`).
    """
    if p.delay != 0 or (sweep and np.any(np.asarray(sweep.get("delay", 0.0)) != 0)):
        raise ValueError("no closed-form bound with a delay; use max_gain")
    if p.machine == "second":
        raise ValueError("no closed-form bound for a second-order machine; use max_gain")
    D, N = loop_polys(p, scheme, sweep)
    return routh_bound_from_polys(D, N)


# -- numerical bound (any order, Pade delay): imaginary-axis crossings --------------------------
def _on_imaginary_axis(c: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Real and imaginary parts of ``c(j w)`` as real polynomials in ``w`` (highest first)."""
    deg = c.shape[-1] - 1
    powers = np.arange(deg, -1, -1)
    unit = np.array([1.0, 0.0, -1.0, 0.0])[powers % 4]   # Re j^k
    unit_i = np.array([0.0, 1.0, 0.0, -1.0])[powers % 4]  # Im j^k
    return c * unit, c * unit_i


def _batched_real_roots(q: FloatArray) -> tuple[FloatArray, BoolArray]:
    """Roots of batched real polynomials (companion eigenvalues); mask of real ones.

    The variable is rescaled, ``w = alpha u`` with ``alpha = |q_0/q_n|^(1/n)``, so the
    companion matrix is balanced even when the coefficients span many decades.
    """
    q = np.asarray(q, dtype=float)
    # drop structurally zero leading / trailing coefficients (same across the batch)
    while q.shape[-1] > 1 and np.all(q[..., 0] == 0.0):
        q = q[..., 1:]
    while q.shape[-1] > 1 and np.all(q[..., -1] == 0.0):
        q = q[..., :-1]
    deg = q.shape[-1] - 1
    if deg < 1:
        empty = np.zeros((*q.shape[:-1], 0))
        return empty, empty.astype(bool)
    lead = q[..., 0]
    last = q[..., -1]
    with np.errstate(divide="ignore", invalid="ignore"):
        alpha = np.abs(last / lead) ** (1.0 / deg)
    alpha = np.where(np.isfinite(alpha) & (alpha > 0), alpha, 1.0)
    k = np.arange(deg, -1, -1)
    qs = q * alpha[..., None] ** k
    lead_s = qs[..., :1]
    lead_s = np.where(lead_s != 0.0, lead_s, 1e-300)
    comp = np.zeros((*q.shape[:-1], deg, deg))
    comp[..., 0, :] = -qs[..., 1:] / lead_s
    if deg > 1:
        idx = np.arange(deg - 1)
        comp[..., idx + 1, idx] = 1.0
    r = np.linalg.eigvals(comp)
    real = np.abs(r.imag) <= 1e-6 * np.maximum(np.abs(r), 1e-12)
    return np.asarray(r.real * alpha[..., None]), np.asarray(real)


def crossing_gains(D: ArrayLike, N: ArrayLike) -> FloatArray:
    """Positive gains at which a root of ``D + G N`` lies on the imaginary axis (batched).

    At ``s = j w``: ``G = -D(jw)/N(jw)`` must be real, i.e.
    ``Im D(jw) Re N(jw) - Re D(jw) Im N(jw) = 0``, an odd polynomial ``w R(w^2)``; its
    roots ``w^2 > 0`` plus ``w = 0`` and ``w -> inf`` (degree drop) give the candidates.
    Returns shape ``(..., k)`` padded with ``inf``.
    """
    D = np.asarray(D, dtype=float)
    N = np.asarray(N, dtype=float)
    Dr, Di = _on_imaginary_axis(D)
    Nr, Ni = _on_imaginary_axis(N)
    Q = padd(pmul(Di, Nr), -pmul(Dr, Ni))   # odd in w
    # odd polynomial: Q(w) = w R(w^2); R's coefficients are Q's odd-power ones
    degQ = Q.shape[-1] - 1
    powers = np.arange(degQ, -1, -1)
    odd = powers % 2 == 1
    R = Q[..., odd]                          # highest first, in w^2
    wr, real = _batched_real_roots(R)
    w2 = np.where(real & (wr > 0), wr, np.nan)
    w = np.sqrt(w2)
    cands = []
    if w.shape[-1]:
        s = 1j * w
        Dv = _polyval(D, s)
        Nv = _polyval(N, s)
        with np.errstate(divide="ignore", invalid="ignore"):
            g = -(Dv * np.conj(Nv)).real / (np.abs(Nv) ** 2)
        cands.append(np.where(np.isfinite(g) & (g > 0), g, np.inf))
    with np.errstate(divide="ignore", invalid="ignore"):
        g0 = np.where(N[..., -1] != 0, -D[..., -1] / N[..., -1], np.inf)
    cands.append(np.where(g0 > 0, g0, np.inf)[..., None])
    if N.shape[-1] == D.shape[-1]:
        with np.errstate(divide="ignore", invalid="ignore"):
            ginf = np.where(N[..., 0] != 0, -D[..., 0] / N[..., 0], np.inf)
        cands.append(np.where(ginf > 0, ginf, np.inf)[..., None])
    return np.concatenate(cands, axis=-1)


def _polyval(c: FloatArray, s: NDArray[np.complex128]) -> NDArray[np.complex128]:
    """Evaluate batched polynomials ``c (..., n+1)`` at ``s (..., k)`` (Horner)."""
    out = np.zeros(s.shape, dtype=complex)
    for i in range(c.shape[-1]):
        out = out * s + c[..., i:i + 1]
    return out


def max_gain_from_polys(D: ArrayLike, N: ArrayLike) -> FloatArray:
    """Bound on ``G`` for ``D + G N`` (batched): first crossing, if stable at ``G -> 0+``."""
    D = np.asarray(D, dtype=float)
    N = np.asarray(N, dtype=float)
    cands = crossing_gains(D, N)
    g_first = cands.min(axis=-1)
    g_probe = np.where(np.isfinite(g_first), 1e-6 * g_first, 1e-6)
    # if the probe gain is itself beyond any structure, it is still a valid small gain
    ok0 = is_hurwitz(padd(D, g_probe[..., None] * N))
    return np.asarray(np.where(ok0, g_first, 0.0))


def max_gain(p: OneDimParams, scheme: str,
             sweep: Mapping[str, ArrayLike] | None = None) -> FloatArray:
    """Numerical bound on the product gain (any machine order, Pade delay), vectorised.

    Examples
    --------
    >>> p = OneDimParams()
    >>> g_num = float(max_gain(p, "rate-force"))
    >>> g_routh = float(routh_bound(p, "rate-force"))
    >>> abs(g_num / g_routh - 1.0) < 1e-9
    True
    """
    D, N = loop_polys(p, scheme, sweep)
    return max_gain_from_polys(D, N)


# -- python-control references (single points only) ---------------------------------------------
def pc_stable(p: OneDimParams, scheme: str, G: float) -> bool:
    """python-control verdict at product gain ``G``: all closed-loop poles in Re s < 0.

    ``K_for`` is set to ``G / K_pos`` or ``G / K_vel``.
    """
    k = command_gain(p, scheme)
    q = p.with_(K_for=G / k)
    return bool(np.max(closed_loop_poles(q, scheme).real) < 0.0)


def pc_boundary(p: OneDimParams, scheme: str, g_lo: float, g_hi: float,
                rtol: float = 1e-9) -> float:
    """Bisect python-control's pole verdict between a stable ``g_lo`` and an unstable ``g_hi``."""
    if not pc_stable(p, scheme, g_lo) or pc_stable(p, scheme, g_hi):
        raise ValueError("g_lo must be stable and g_hi unstable")
    while g_hi - g_lo > rtol * g_hi:
        mid = 0.5 * (g_lo + g_hi)
        if pc_stable(p, scheme, mid):
            g_lo = mid
        else:
            g_hi = mid
    return 0.5 * (g_lo + g_hi)


__all__ = [
    "crossing_gains",
    "is_hurwitz",
    "max_gain",
    "max_gain_from_polys",
    "pc_boundary",
    "pc_stable",
    "poly",
    "routh_bound",
    "routh_bound_from_polys",
    "routh_first_column",
    "stable",
]
