"""Linear 1-D models of seed 000 section 3: polynomials (vectorised) and python-control TFs.

Blocks (Laplace variable ``s``)::

    M(s) = (m_m + m_h) s^2 + (B_c + B_h) s + (K_c + K_h)   master + hand (force -> x_m)
    E(s) = m_l s^2 + B_e s + K_e                          environment (x_e -> f_e)
    E_s(s) = E(s) / (1 + C_s E(s))                        the same behind a compliant
                                                          machine (C_s > 0, m/N)
    H(s) = H_0(s) P_T(s)                                  machine: order + Pade(delay)
    C(s) = K_pos  or  K_vel / s                           position or rate command
    F(s) = K_for  or  K_for s / (tau_f s + 1)             direct force or force derivative

Loop: ``M x_m = (B_h s + K_h) x_des - F E H C x_m``, so the closed-loop characteristic
polynomial is affine in the product gain ``G`` (``K_pos K_for`` or ``K_vel K_for``)::

    position-force   D = M D_H D_T                  N = E N_H N_T
    rate-force       D = s M D_H D_T                N = E N_H N_T
    rate-derivative  D = (tau_f s + 1) M D_H D_T    N = E N_H N_T   (s/s cancelled)

and ``chi(s) = D(s) + G N(s)`` (design.md section 4 for ``H = 1``). With a compliant
machine, ``C_s > 0``, ``D`` has the further factor ``1 + C_s E(s)``.

Each scheme's part, its command ``C`` and the loop ``F C / G``, is its linear model,
:attr:`hydrohaptic.teleop.SchemeSpec.linear` (:class:`~hydrohaptic.teleop.LinearModel`):
``D = L_den M D_H D_T`` and ``N = L_num E N_H N_T``. A registered scheme with a linear
model is analysed here by name (:func:`linear_schemes`); one without (stiffness feedback,
nonlinear) raises a ValueError that says so (:func:`linear_model`).

Polynomials are numpy arrays, highest power first, with any leading batch shape
``(..., degree + 1)`` so grids of parameters are handled at once.
"""

from __future__ import annotations

from collections.abc import Mapping
from math import factorial
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hydrohaptic.onedim import PARAM_NAMES, OneDimParams
from hydrohaptic.teleop.registry import SchemeLoadError, scheme_spec, schemes
from hydrohaptic.teleop.spec import LinearModel

FloatArray = NDArray[np.float64]


def linear_schemes() -> tuple[str, ...]:
    """Names of the registered schemes that have a linear model (entry points included)."""
    return tuple(s.name for s in schemes() if s.linear is not None)


#: The built-in schemes with a linear model (every registered one: :func:`linear_schemes`).
LINEAR_SCHEMES: tuple[str, ...] = tuple(s.name for s in schemes(load=False)
                                        if s.linear is not None)


def linear_model(scheme: str) -> LinearModel:
    """The linear model of a registered scheme.

    Raises
    ------
    ValueError
        Unknown scheme, or one without a linear model (the message says so and lists the
        schemes that have one).
    """
    try:
        spec = scheme_spec(scheme)
    except SchemeLoadError:
        raise
    except ValueError:
        raise ValueError(f"unknown scheme {scheme!r}; schemes with a linear model: "
                         f"{', '.join(linear_schemes())}") from None
    if spec.linear is None:
        how = (" (its 1-D law is studied by simulation: hydrohaptic.analysis.stiffness)"
               if spec.oned is not None and spec.oned.gain_grid else "")
        raise ValueError(f"no linear model for scheme {scheme!r}{how}; schemes with one: "
                         f"{', '.join(linear_schemes())}")
    return spec.linear


def loop_shape(model: LinearModel, P: Mapping[str, Any]) -> tuple[FloatArray, FloatArray]:
    """``(L_num, L_den)``: the model's loop ``F C / G`` as batched polynomials."""
    num, den = model.loop(P)
    return poly(*num), poly(*den)


# -- batched polynomial algebra --------------------------------------------------------
def pmul(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """Product of batched polynomials (highest power first, last axis = coefficients)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    shape = np.broadcast_shapes(a.shape[:-1], b.shape[:-1])
    out = np.zeros((*shape, a.shape[-1] + b.shape[-1] - 1))
    for i in range(a.shape[-1]):
        out[..., i:i + b.shape[-1]] += a[..., i:i + 1] * b
    return out


def padd(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """Sum of batched polynomials of possibly different degrees."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    n = max(a.shape[-1], b.shape[-1])
    a = np.concatenate([np.zeros((*a.shape[:-1], n - a.shape[-1])), a], axis=-1)
    b = np.concatenate([np.zeros((*b.shape[:-1], n - b.shape[-1])), b], axis=-1)
    return np.asarray(a + b)


def poly(*coeffs: ArrayLike) -> FloatArray:
    """Stack scalar-or-array coefficients (highest first) into a batched polynomial."""
    arrs = np.broadcast_arrays(*(np.asarray(c, dtype=float) for c in coeffs))
    return np.stack(arrs, axis=-1)


def pade(T: ArrayLike, order: int) -> tuple[FloatArray, FloatArray]:
    """Pade approximant of ``exp(-T s)``: numerator and denominator, highest power first.

    ``den = sum_k c_k (T s)^k``, ``num = sum_k c_k (-T s)^k`` with
    ``c_k = (2n - k)! n! / ((2n)! k! (n - k)!)``. Normalised so the constant terms are 1.
    """
    T = np.asarray(T, dtype=float)
    n = int(order)
    if n < 1:
        raise ValueError("Pade order must be >= 1")
    c = np.array([factorial(2 * n - k) * factorial(n) / (factorial(2 * n) * factorial(k)
                                                        * factorial(n - k))
                  for k in range(n + 1)])
    k = np.arange(n + 1)
    den_low = c * T[..., None] ** k          # lowest power first
    num_low = c * (-T[..., None]) ** k
    num: FloatArray = np.asarray(num_low[..., ::-1], dtype=float).copy()
    den: FloatArray = np.asarray(den_low[..., ::-1], dtype=float).copy()
    return num, den


# -- parameter handling ------------------------------------------------------------------
def param_arrays(p: OneDimParams, sweep: Mapping[str, ArrayLike] | None = None
                 ) -> dict[str, FloatArray]:
    """Numeric parameters as arrays, with ``sweep`` overriding some of them.

    The arrays are not broadcast to one shape here; they must be mutually broadcastable.
    """
    sweep = dict(sweep or {})
    for name in sweep:
        if name not in PARAM_NAMES or name in ("machine", "hand", "pade_order"):
            raise ValueError(f"cannot sweep parameter {name!r}")
    out: dict[str, FloatArray] = {}
    for name in PARAM_NAMES:
        if name in ("machine", "hand", "pade_order"):
            continue
        out[name] = np.asarray(sweep.get(name, getattr(p, name)), dtype=float)
    if p.hand == "force-source":
        out["K_h"] = np.zeros_like(out["K_h"])
        out["B_h"] = np.zeros_like(out["B_h"])
    np.broadcast_shapes(*(a.shape for a in out.values()))  # raises if incompatible
    # arrays keep their own shapes (they broadcast against each other), so polynomial
    # products are formed at the smallest shape that holds them
    return out


def master_poly(P: Mapping[str, FloatArray]) -> FloatArray:
    """``M(s) = (m_m + m_h) s^2 + (B_c + B_h) s + (K_c + K_h)`` [N/m]."""
    return poly(P["m_m"] + P["m_h"], P["B_c"] + P["B_h"], P["K_c"] + P["K_h"])


def environment_poly(P: Mapping[str, FloatArray]) -> FloatArray:
    """``E(s) = m_l s^2 + B_e s + K_e`` [N/m]."""
    return poly(P["m_l"], P["B_e"], P["K_e"])


def compliance_poly(P: Mapping[str, FloatArray]) -> FloatArray | None:
    """``1 + C_s E(s)`` [-], the denominator of the environment seen through the machine's
    compliance ``C_s``; None where the machine is rigid (``C_s = 0``)."""
    C = P["C_s"]
    if np.all(C == 0.0):
        return None
    if np.any(C <= 0.0):
        raise ValueError("C_s must be all zero or all positive within one grid")
    return padd(C[..., None] * environment_poly(P), poly(np.ones_like(C)))


def machine_polys(P: Mapping[str, FloatArray], machine: str, pade_order: int
                  ) -> tuple[FloatArray, FloatArray]:
    """Numerator and denominator of ``H(s) = H_0(s) Pade_T(s)``.

    The delay must be all zero or all positive across a grid (a zero delay drops the
    Pade factor).
    """
    one = np.ones_like(P["tau"])
    if machine == "ideal":
        num, den = poly(one), poly(one)
    elif machine == "first":
        num, den = poly(one), poly(P["tau"], one)
    elif machine == "second":
        w = P["omega_n"]
        num, den = poly(w * w), poly(one, 2.0 * P["zeta"] * w, w * w)
    else:
        raise ValueError(f"unknown machine order {machine!r}")
    T = P["delay"]
    if np.all(T == 0.0):
        return num, den
    if np.any(T <= 0.0):
        raise ValueError("delay must be all zero or all positive within one grid")
    pn, pd = pade(T, pade_order)
    return pmul(num, pn), pmul(den, pd)


def loop_polys(p: OneDimParams, scheme: str, sweep: Mapping[str, ArrayLike] | None = None
               ) -> tuple[FloatArray, FloatArray]:
    """``(D, N)`` with closed-loop characteristic polynomial ``D(s) + G N(s)``.

    ``G`` is ``K_pos K_for`` (position) or ``K_vel K_for`` (rate). Batched over ``sweep``.

    Examples
    --------
    >>> D, N = loop_polys(OneDimParams(machine="ideal"), "rate-force")
    >>> D.round(3).tolist(), N.tolist()
    ([0.5, 15.0, 500.0, 0.0], [2000.0, 100000.0, 100000.0])
    """
    model = linear_model(scheme)
    P = param_arrays(p, sweep)
    M = master_poly(P)
    E = environment_poly(P)
    NH, DH = machine_polys(P, p.machine, p.pade_order)
    L_num, L_den = loop_shape(model, P)
    D = pmul(L_den, pmul(M, DH))
    Ec = compliance_poly(P)
    if Ec is not None:
        D = pmul(D, Ec)
    N = pmul(L_num, pmul(E, NH))
    batch = np.broadcast_shapes(D.shape[:-1], N.shape[:-1])
    return (np.broadcast_to(D, (*batch, D.shape[-1])),
            np.broadcast_to(N, (*batch, N.shape[-1])))


def command_gain(p: OneDimParams, scheme: str) -> float:
    """The command's gain: ``K_pos`` [-] (position) or ``K_vel`` [1/s] (rate)."""
    return float(linear_model(scheme).command_gain(p.as_dict()))


def product_gain(p: OneDimParams, scheme: str) -> float:
    """The loop's product gain: ``K_pos K_for`` (position) or ``K_vel K_for`` (rate)."""
    return command_gain(p, scheme) * p.K_for


def machine_response(p: OneDimParams, s: ArrayLike) -> NDArray[np.complex128]:
    """``H_0(s)`` at complex ``s`` (no delay)."""
    s = np.asarray(s, dtype=complex)
    if p.machine == "ideal":
        return np.ones_like(s)
    if p.machine == "first":
        return np.asarray(1.0 / (p.tau * s + 1.0))
    w = p.omega_n
    return np.asarray(w * w / (s * s + 2.0 * p.zeta * w * s + w * w))


# -- python-control objects ----------------------------------------------------------------
def _control() -> Any:
    import control

    return control


def machine_tf(p: OneDimParams) -> Any:
    """python-control TF of the machine ``H(s)`` (order, Pade of the delay)."""
    ct = _control()
    if p.machine == "ideal":
        H = ct.tf([1.0], [1.0])
    elif p.machine == "first":
        H = ct.tf([1.0], [p.tau, 1.0])
    else:
        w = p.omega_n
        H = ct.tf([w * w], [1.0, 2.0 * p.zeta * w, w * w])
    if p.delay > 0:
        num, den = ct.pade(p.delay, p.pade_order)
        H = H * ct.tf(num, den)
    return H


def feedback_path_tf(p: OneDimParams, scheme: str) -> Any:
    """python-control TF from master position x_m [m] to feedback force f_fb [N]:
    ``G L_num / L_den E H`` (the scheme's loop, its common factors cancelled)."""
    ct = _control()
    model = linear_model(scheme)
    num, den = loop_shape(model, p.as_dict())
    E = ct.tf([p.m_l, p.B_e, p.K_e],
              [1.0] if p.C_s == 0 else [p.C_s * p.m_l, p.C_s * p.B_e, 1.0 + p.C_s * p.K_e])
    H = machine_tf(p)
    return ct.tf((product_gain(p, scheme) * num).tolist(), den.tolist()) * E * H


def master_tf(p: OneDimParams) -> Any:
    """python-control TF from net force on the handle [N] to x_m [m] (hand included)."""
    ct = _control()
    kh, bh = p.hand_stiffness, p.hand_damping
    return ct.tf([1.0], [p.m_m + p.m_h, p.B_c + bh, p.K_c + kh])


def closed_loop_tf(p: OneDimParams, scheme: str) -> Any:
    """python-control TF ``x_e / x_des`` of the closed loop (seed 000 eq. 3.3 / 3.8).

    Examples
    --------
    >>> T = closed_loop_tf(OneDimParams(machine="ideal", K_pos=1.0, K_for=1e-3),
    ...                    "position-force")
    >>> bool(abs(T.dcgain() - 300.0 / (300.0 + 200.0 + 1e-3 * 1e5)) < 1e-12)
    True
    """
    ct = _control()
    hand = ct.tf([p.hand_damping, p.hand_stiffness], [1.0])
    xm_per_f = ct.feedback(master_tf(p), feedback_path_tf(p, scheme))
    if linear_model(scheme).command == "position":
        cmd = ct.tf([p.K_pos], [1.0])
    else:
        cmd = ct.tf([p.K_vel], [1.0, 0.0])
    return hand * xm_per_f * cmd * machine_tf(p)


def closed_loop_poles(p: OneDimParams, scheme: str) -> NDArray[np.complex128]:
    """Closed-loop poles of the master loop, from python-control (``feedback(...).poles()``)."""
    ct = _control()
    return np.asarray(ct.feedback(master_tf(p), feedback_path_tf(p, scheme)).poles())


def loop_tf(p: OneDimParams, scheme: str) -> Any:
    """Open-loop TF ``F E H C / M`` (for margins and Nyquist), python-control."""
    return master_tf(p) * feedback_path_tf(p, scheme)
