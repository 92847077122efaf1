"""Identification of the arm's model from joint angles and actuator torques.

Models (``MODELS``), each linear in its parameters, ``tau_act = Y(q, qd, qdd) theta``:

- ``gravity``: seed 001 eq. 14-15, ``tau_planar = Y_G(q) rho_G`` (2 per planar link, kg m),
  fitted on static samples only.
- ``seed000``: seed 000 eq. 4.22, ``[tau_2, tau_3] = [[s23, c23, s2, c2], [s23, c23, 0, 0]]
  [a b c d]`` (N m), two planar links, static samples.
- ``dynamic``: the planar rigid-body model on its base parameters (3 per planar link:
  ``ZZ_R = I_yy + l^2 M_out`` kg m^2, ``MX_R = m c_x + l M_out``, ``MZ_R = m c_z`` kg m,
  ``M_out`` the mass outboard of the link), :func:`planar_dynamic_regressor`. The cabin /
  swing is taken at rest. :func:`data_base_columns` finds the identifiable columns of any
  stacked regressor by pivoted QR (used for the general chain too).
- ``dynamic+friction``: ``dynamic`` plus, per actuator, Coulomb ``F_c`` (N) and viscous ``b``
  (N s/m) seal friction in cylinder coordinates, ``F_f = F_c tanh(v / v_eps) + b v`` with
  ``v = (dl/dq) qd``, mapped to the joint by the moment arm.

Any model may add a constant force ``F_0`` per actuator (``offsets=True``): it absorbs the
transducers' offsets so they do not bias the inertial parameters; the estimator replaces
it by a tare of the run it is applied to.

Least squares: rows of all modelled joints are stacked; a first ordinary fit gives the
residual variance of each joint, a second one weights each joint's rows by its inverse
(weighted least squares). Reported: parameters, standard errors (``std``: the
bias-reduced cluster-robust sandwich, CR2, over the given clusters, e.g. one per hold
(:func:`hold_clusters`), or over time blocks of the automatic length of
:func:`andrews_block_length`, so that time-correlated residuals count, plus the propagated
transducer calibration uncertainty when given), the condition number of the column-scaled
weighted regressor and the residual RMS per joint.

Example
-------
>>> import numpy as np, hydrohaptic as hh
>>> from hydrohaptic.estimation.identification import identify_torques, model_parameters
>>> m = hh.load_machine("excavator-20t")
>>> rng = np.random.default_rng(0)
>>> q = rng.uniform(m.lower, m.upper, size=(200, 4)); q[:, 0] = 0.0
>>> z = np.zeros_like(q)
>>> res = identify_torques(m, "gravity", q, z, z, m.gravity_torque(q))
>>> bool(np.allclose(res.params, model_parameters(m, "gravity"), rtol=1e-9))
True
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg

from hydrohaptic.chain import FloatArray
from hydrohaptic.dynamics import (
    gravity_regressor_planar,
    rho_G,
    seed000_gravity_parameters,
    seed000_gravity_regressor,
)
from hydrohaptic.estimation.endpoint import Actuators, actuator_names
from hydrohaptic.machine import Machine

MODELS = ("gravity", "seed000", "dynamic", "dynamic+friction")
STATIC_MODELS = ("gravity", "seed000")
#: Smoothing velocity of the Coulomb term, m/s (cylinder) or rad/s (motor).
V_EPS = 2.0e-3


# --------------------------------------------------------------------------- regressors


def planar_dynamic_regressor(q: FloatArray, qd: FloatArray, qdd: FloatArray, l: FloatArray,
                             g: float) -> FloatArray:
    """Base-parameter regressor of a planar serial arm with parallel joint axes.

    Parameters
    ----------
    q, qd, qdd : (N, k) arrays
        Planar joint angles (first absolute elevation, the rest relative), rad, rates
        rad/s, accelerations rad/s^2.
    l : (k,) array
        Distance from each joint to the next along the link's x axis, m.
    g : float
        Gravity, m/s^2 (acting along -z of the plane).

    Returns
    -------
    (N, k, 3k) array
        Columns per link i: ``ZZ_R`` (rad/s^2), ``MX_R``, ``MZ_R`` (m/s^2); ``tau = Y beta``.

    Notes
    -----
    In plane coordinates (x, z) with ``theta_i = q_1 + ... + q_i``, ``e_x = (c, s)``,
    ``e_z = (-s, c)``, ``perp(v) = (-v_z, v_x)`` and ``a x b = a_x b_z - a_z b_x``: the
    joint origin accelerates by ``a_i = sum_{k<i} l_k (theta''_k perp(e_x,k) -
    theta'_k^2 e_x,k)``; a first moment along a unit vector u of link i needs the force
    ``theta''_i perp(u) - theta'_i^2 u`` and the moment ``u x (a_i + g e_z0)`` about its
    joint, whose moment about joint j <= i adds ``(O_i - O_j) x force``. Masses regroup
    onto the inboard link's ``MX_R`` and ``ZZ_R``.
    """
    Y = _planar_dynamic_T(q, qd, qdd, l, g).transpose(2, 0, 1)
    return Y[0] if np.ndim(q) == 1 else Y


def _planar_dynamic_T(q: FloatArray, qd: FloatArray, qdd: FloatArray, l: FloatArray,
                      g: float) -> FloatArray:
    """:func:`planar_dynamic_regressor` laid out (k, 3k, N): every entry a contiguous row."""
    Q = np.atleast_2d(np.asarray(q, dtype=float)).T
    N = Q.shape[1]
    k = Q.shape[0]
    th = np.cumsum(Q, axis=0)
    w = np.cumsum(np.atleast_2d(np.asarray(qd, dtype=float)).T, axis=0)
    al = np.cumsum(np.atleast_2d(np.asarray(qdd, dtype=float)).T, axis=0)
    c, s = np.cos(th), np.sin(th)
    w2 = w * w
    # joint origins and their accelerations (plus gravity), plane coordinates
    Ox = np.zeros((k, N))
    Oz = np.zeros((k, N))
    ax = np.zeros((k, N))
    az = np.full((k, N), float(g))
    for i in range(1, k):
        L = float(l[i - 1])
        Ox[i] = Ox[i - 1] + L * c[i - 1]
        Oz[i] = Oz[i - 1] + L * s[i - 1]
        ax[i] = ax[i - 1] + L * (-al[i - 1] * s[i - 1] - w2[i - 1] * c[i - 1])
        az[i] = az[i - 1] + L * (al[i - 1] * c[i - 1] - w2[i - 1] * s[i - 1])
    Y = np.zeros((k, 3 * k, N))
    for i in range(k):
        Y[: i + 1, 3 * i] = al[i]
        for col, (ux, uz) in ((1, (c[i], s[i])), (2, (-s[i], c[i]))):
            fx = -al[i] * uz - w2[i] * ux
            fz = al[i] * ux - w2[i] * uz
            base = Ox[i] * fz - Oz[i] * fx + (ux * az[i] - uz * ax[i])  # about the origin
            for j in range(i + 1):
                if j == 0:
                    Y[j, 3 * i + col] = base
                else:
                    Y[j, 3 * i + col] = base - (Ox[j] * fz - Oz[j] * fx)
    return Y


def planar_base_parameters(machine: Machine) -> FloatArray:
    """Base parameters of :func:`planar_dynamic_regressor` for the machine's planar joints
    (kg m^2, kg m, kg m per link), from its standard inertial parameters."""
    arm = machine.planar_arm
    pi = np.asarray(machine.chain.pi, dtype=float).reshape(machine.n, 10)
    k = len(arm.index)
    beta = np.zeros(3 * k)
    for i, j in enumerate(arm.index):
        m_out = float(arm.m[i + 1 :].sum())
        L = float(arm.l[i])
        beta[3 * i] = pi[j, 6] + L**2 * m_out
        beta[3 * i + 1] = pi[j, 1] + L * m_out
        beta[3 * i + 2] = pi[j, 3]
    return beta


def data_base_columns(A: FloatArray, rtol: float = 1e-8) -> np.ndarray:
    """Indices of an identifiable (independent) set of columns of a stacked regressor,
    by QR with column pivoting of the column-normalised matrix; sorted."""
    A = np.asarray(A, dtype=float)
    scale = np.linalg.norm(A, axis=0)
    scale[scale == 0.0] = 1.0
    As = A / scale
    if As.shape[0] > 4 * As.shape[1]:
        # same column dependencies, p x p: S V^T of As = U S V^T, from the Gram matrix
        lam, V = np.linalg.eigh(As.T @ As)
        As = np.sqrt(np.clip(lam, 0.0, None))[:, None] * V.T
    _, R, piv = scipy.linalg.qr(As, mode="economic", pivoting=True)
    d = np.abs(np.diag(R))
    rank = int(np.sum(d > rtol * d[0])) if d.size else 0
    return np.sort(piv[:rank])


def _planar_q(machine: Machine, q: FloatArray) -> FloatArray:
    idx = machine.planar_index
    if not idx:
        raise ValueError(f"machine {machine.name!r} has no planar joints to identify")
    return np.asarray(q, dtype=float)[:, list(idx)]


def parameter_names(machine: Machine, model: str, actuators: Actuators | None = None,
                    offsets: bool = False) -> tuple[str, ...]:
    """Names of the parameters of ``model`` (``"<link>.<name>"``, friction per actuator)."""
    _check_model(model)
    joints = [machine.joint_names[j] for j in machine.planar_index]
    if model == "gravity":
        names = [f"{j}.rho_{a}" for j in joints for a in ("x", "z")]
    elif model == "seed000":
        names = ["a", "b", "c", "d"]
    else:
        names = [f"{j}.{a}" for j in joints for a in ("ZZ_R", "MX_R", "MZ_R")]
    act_names = actuators.names if actuators is not None else actuator_names(machine)
    if model == "dynamic+friction":
        names += [f"{a}.F_c" for a in act_names] + [f"{a}.b" for a in act_names]
    if offsets:
        names += [f"{a}.F_0" for a in act_names]
    return tuple(names)


def model_parameters(machine: Machine, model: str) -> FloatArray:
    """The machine description's own values of the rigid-body parameters of ``model``
    (``rho_G`` kg m, seed 000 ``a..d`` N m, or the planar base parameters)."""
    _check_model(model)
    if model == "gravity":
        return rho_G(machine.planar_arm)
    if model == "seed000":
        _check_seed000(machine)
        return seed000_gravity_parameters(machine.planar_arm)
    return planar_base_parameters(machine)


def _check_model(model: str) -> None:
    if model not in MODELS:
        raise ValueError(f"model must be one of {', '.join(MODELS)}; got {model!r}")


def _check_seed000(machine: Machine) -> None:
    k = len(machine.planar_index)
    if k != 2:
        names = ", ".join(machine.joint_names[j] for j in machine.planar_index)
        raise ValueError(f"model 'seed000' needs exactly two planar joints (boom, stick); "
                         f"machine {machine.name!r} has {k} ({names})")


def model_regressor(machine: Machine, model: str, q: FloatArray, qd: FloatArray,
                    qdd: FloatArray, actuators: Actuators | None = None,
                    offsets: bool = False, v_eps: float = V_EPS) -> FloatArray:
    """Regressor (N, n, p) of ``model``: joint torques (N m) = Y theta, all joints of the
    machine (rows of joints the model does not cover are zero).

    ``q``, ``qd``, ``qdd``: (N, n) joint angles (rad), rates (rad/s), accelerations (rad/s^2).
    """
    _check_model(model)
    Q = np.atleast_2d(np.asarray(q, dtype=float))
    N, n = Q.shape
    idx = list(machine.planar_index)
    g = float(machine.spec.gravity)
    if model == "gravity":
        Yp = gravity_regressor_planar(_planar_q(machine, Q), g)
        Yp = Yp.reshape(N, len(idx), -1)
    elif model == "seed000":
        _check_seed000(machine)
        Yp = seed000_gravity_regressor(_planar_q(machine, Q)).reshape(N, 2, 4)
    else:
        Yp = planar_dynamic_regressor(_planar_q(machine, Q), _planar_q(machine, qd),
                                      _planar_q(machine, qdd), machine.planar_arm.l, g)
    blocks = [np.zeros((N, n, Yp.shape[2]))]
    blocks[0][:, idx, :] = Yp
    need_act = model == "dynamic+friction" or offsets
    if need_act:
        act = actuators or Actuators.from_machine(machine)
        arm = np.atleast_2d(act.moment_arms(Q))
        rows = np.arange(act.n)
        if model == "dynamic+friction":
            v = arm * np.atleast_2d(np.asarray(qd, dtype=float))[:, act.joint_index]
            Fc = np.zeros((N, n, act.n))
            Fb = np.zeros((N, n, act.n))
            Fc[:, act.joint_index, rows] = arm * np.tanh(v / v_eps)
            Fb[:, act.joint_index, rows] = arm * v
            blocks += [Fc, Fb]
        if offsets:
            F0 = np.zeros((N, n, act.n))
            F0[:, act.joint_index, rows] = arm
            blocks.append(F0)
    return np.concatenate(blocks, axis=2)


@dataclass
class JointBlock:
    """The nonzero part of one joint's regressor row: ``tau_j = A @ theta[cols]``.

    Attributes
    ----------
    joint : int
        Chain index of the joint.
    cols : (p_j,) int array
        Parameter indices of the columns of ``A``.
    A : (N, p_j) array
        Regressor entries (may be a view of a shared array).
    """

    joint: int
    cols: np.ndarray
    A: FloatArray


def model_blocks(machine: Machine, model: str, q: FloatArray, qd: FloatArray,
                 qdd: FloatArray, actuators: Actuators | None = None,
                 offsets: bool = False, v_eps: float = V_EPS) -> tuple[list[JointBlock], int]:
    """The regressor of ``model`` in reduced form: one dense block per joint it covers.

    Equal to :func:`model_regressor` (``Y[:, b.joint, b.cols] == b.A``, all other entries
    zero) without its zero rows and columns: the gravity block of planar joint r holds the
    ``[g cos theta_i, -g sin theta_i]`` of links i >= r (seed 001 eq. 14, a view of one
    (N, 2k) array), the dynamic one the base-parameter columns of links i >= r; friction and
    offset columns go to the block of the actuator's joint.

    Returns
    -------
    blocks : list of JointBlock
        Joint order.
    p : int
        Number of parameters.
    """
    _check_model(model)
    Q = np.atleast_2d(np.asarray(q, dtype=float))
    N = Q.shape[0]
    idx = list(machine.planar_index)
    k = len(idx)
    g = float(machine.spec.gravity)
    parts: dict[int, list[tuple[np.ndarray, FloatArray]]] = {}
    if model == "gravity":
        th = np.cumsum(_planar_q(machine, Q), axis=1)
        Z = np.empty((N, 2 * k))
        np.multiply(np.cos(th), g, out=Z[:, 0::2])
        np.multiply(np.sin(th), -g, out=Z[:, 1::2])
        for r, j in enumerate(idx):
            parts[j] = [(np.arange(2 * r, 2 * k), Z[:, 2 * r:])]
        p = 2 * k
    elif model == "seed000":
        _check_seed000(machine)
        Yp = seed000_gravity_regressor(_planar_q(machine, Q)).reshape(N, 2, 4)
        parts[idx[0]] = [(np.arange(4), Yp[:, 0])]
        parts[idx[1]] = [(np.arange(2), Yp[:, 1, :2])]
        p = 4
    else:
        YT = _planar_dynamic_T(_planar_q(machine, Q), _planar_q(machine, qd),
                               _planar_q(machine, qdd), machine.planar_arm.l, g)
        for r, j in enumerate(idx):
            parts[j] = [(np.arange(3 * r, 3 * k), YT[r, 3 * r:].T)]
        p = 3 * k
    if model == "dynamic+friction" or offsets:
        act = actuators or Actuators.from_machine(machine)
        arm = np.atleast_2d(act.moment_arms(Q))
        QD = np.atleast_2d(np.asarray(qd, dtype=float))
        for i in range(act.n):
            j = int(act.joint_index[i])
            cols: list[int] = []
            cols_a: list[FloatArray] = []
            if model == "dynamic+friction":
                v = arm[:, i] * QD[:, j]
                cols += [p + i, p + act.n + i]
                cols_a += [arm[:, i] * np.tanh(v / v_eps), arm[:, i] * v]
            if offsets:
                cols.append(p + (2 * act.n if model == "dynamic+friction" else 0) + i)
                cols_a.append(arm[:, i])
            parts.setdefault(j, []).append((np.array(cols), np.stack(cols_a, axis=1)))
        p += (2 * act.n if model == "dynamic+friction" else 0) + (act.n if offsets else 0)
    blocks = []
    for j in sorted(parts):
        pl = parts[j]
        if len(pl) == 1:
            blocks.append(JointBlock(j, pl[0][0], pl[0][1]))
        else:
            blocks.append(JointBlock(j, np.concatenate([c for c, _ in pl]),
                                     np.concatenate([a for _, a in pl], axis=1)))
    return blocks, p


def model_torque(machine: Machine, model: str, theta: FloatArray, q: FloatArray,
                 qd: FloatArray, qdd: FloatArray, actuators: Actuators | None = None,
                 offsets: bool = False, v_eps: float = V_EPS) -> FloatArray:
    """``Y(q, qd, qdd) theta`` (N, n), N m, from the reduced blocks (:func:`model_blocks`)."""
    blocks, _ = model_blocks(machine, model, q, qd, qdd, actuators, offsets, v_eps)
    Q = np.atleast_2d(np.asarray(q, dtype=float))
    th = np.asarray(theta, dtype=float)
    tau = np.zeros(Q.shape)
    for b in blocks:
        tau[:, b.joint] += b.A @ th[b.cols]
    return tau


# --------------------------------------------------------------------------- least squares


@dataclass
class WLSResult:
    """Weighted least-squares solution with its statistics.

    Attributes
    ----------
    theta : (p,) array
    cov : (p, p) array
        Parameter covariance (cluster-robust, plus calibration if given).
    cov_white : (p, p) array
        Classic ``(A^T W A)^-1`` with ``W = 1 / sigma_j^2`` (white residuals).
    cond : float
        Condition number of the weighted regressor with unit-norm columns.
    sigma : (n_groups,) array
        Residual RMS per row group (joint), N m.
    """

    theta: FloatArray
    cov: FloatArray
    cov_white: FloatArray
    cond: float
    sigma: FloatArray


def wls(A: FloatArray, b: FloatArray, group: np.ndarray, cluster: np.ndarray | None = None,
        calibration: FloatArray | None = None, calibration_var: FloatArray | None = None
        ) -> WLSResult:
    """Two-step weighted least squares ``min sum_r w_g(r) (A_r theta - b_r)^2``.

    Parameters
    ----------
    A : (R, p) array
        Stacked regressor rows.
    b : (R,) array
        Measured torques.
    group : (R,) int array
        Row group (joint) of each row; each group gets weight ``1 / sigma_g^2`` from the
        residuals of an unweighted first fit.
    cluster : (R,) int array, optional
        Block of each row for the cluster-robust covariance, bias-reduced (CR2,
        :func:`_cr2_cov`); default: every row its own (HC0).
    calibration : (R, c) array, optional
        Sensitivity of ``b`` to each of c calibration errors (e.g. transducer offsets and
        gains), with variances ``calibration_var`` (c,): propagated into ``cov``.

    The normal equations are solved on unit-norm columns by Cholesky (the condition number
    of the scaled normal matrix is ``cond**2``; a warning-free fallback to lstsq is used
    when Cholesky fails).
    """
    A = np.asarray(A, dtype=float)
    b = np.asarray(b, dtype=float)
    scale = np.sqrt(np.einsum("ij,ij->j", A, A))
    scale[scale == 0.0] = 1.0
    As = A / scale

    def solve(w: FloatArray) -> tuple[FloatArray, FloatArray]:
        Aw = As * w[:, None]
        Nm = Aw.T @ As
        rhs = Aw.T @ b
        try:
            cf = scipy.linalg.cho_factor(Nm)
            x = scipy.linalg.cho_solve(cf, rhs)
        except np.linalg.LinAlgError:
            x = np.linalg.lstsq(As * np.sqrt(w)[:, None], b * np.sqrt(w), rcond=None)[0]
        return x, Nm

    groups = np.unique(group)
    w = np.ones(len(b))
    x, _ = solve(w)
    e = b - As @ x
    sigma = np.zeros(int(groups.max()) + 1 if groups.size else 0)
    for gi in groups:
        sel = group == gi
        sigma[gi] = max(float(np.sqrt(np.mean(e[sel] ** 2))), 1e-300)
    w = 1.0 / sigma[group] ** 2
    x, Nm = solve(w)
    e = b - As @ x
    for gi in groups:
        sel = group == gi
        sigma[gi] = float(np.sqrt(np.mean(e[sel] ** 2)))
    Ninv = np.linalg.pinv(Nm)
    # scaled weighted regressor's singular values -> condition number
    sv = np.sqrt(np.clip(np.linalg.eigvalsh(Nm / np.mean(w)), 0.0, None))
    cond = float(sv[-1] / sv[0]) if sv[0] > 0 else float("inf")
    # white-residual covariance with the refit variances
    cov_white = Ninv * float(np.sum(w * e**2) / max(len(b) - len(x), 1))
    # robust sandwich: per row (HC0), or bias-reduced cluster-robust (CR2)
    score = As * (w * e)[:, None]
    if cluster is None:
        cov = Ninv @ (score.T @ score) @ Ninv
    else:
        perm, starts = _cluster_order(np.asarray(cluster))
        Aw_all = As * w[:, None]
        if perm is not None:
            score, Aw_all, As_c = score[perm], Aw_all[perm], As[perm]
        else:
            As_c = As
        Sg = np.add.reduceat(score, starts, axis=0)
        ends = np.r_[starts[1:], len(score)]
        grams = [Aw_all[a:z].T @ As_c[a:z] for a, z in zip(starts, ends, strict=True)]
        cov = _cr2_cov(Nm, Sg, grams)
    if calibration is not None and calibration_var is not None:
        L = Ninv @ ((As * w[:, None]).T @ np.asarray(calibration, dtype=float))
        cov = cov + (L * np.asarray(calibration_var)[None, :]) @ L.T
    D = np.diag(1.0 / scale)
    return WLSResult(theta=x / scale, cov=D @ cov @ D, cov_white=D @ cov_white @ D,
                     cond=cond, sigma=sigma)


# --------------------------------------------------------------------------- robust covariance


def andrews_block_length(S: FloatArray, max_rho: float = 0.995) -> int:
    """Automatic block length (samples) for the cluster-robust covariance of time-series
    scores: Andrews' (1991) AR(1) plug-in bandwidth of the Bartlett (Newey-West) kernel.

    Each score column a gets its lag-one coefficient ``rho_a`` and innovation variance
    ``s_a^2``; ``alpha = sum 4 rho^2 s^4 / ((1 - rho)^6 (1 + rho)^2) / sum s^4 / (1 -
    rho)^4`` and ``L = 1.1447 (alpha N)^(1/3)``, the mean-squared-error-optimal bandwidth.
    Non-overlapping blocks of length L (batch means) are asymptotically equivalent to the
    Bartlett estimator of that bandwidth.

    Parameters
    ----------
    S : (N, p) array
        Score rows ``x_t w e_t`` in time order (equal sample spacing).
    max_rho : float
        Upper clip of the lag-one coefficients (a unit root has no finite bandwidth).

    Returns
    -------
    int
        Block length in samples, 1..N.
    """
    S = np.asarray(S, dtype=float)
    N = S.shape[0]
    if N < 3:
        return max(N, 1)
    x0, x1 = S[:-1], S[1:]
    den = np.einsum("ij,ij->j", x0, x0)
    ok = den > 0.0
    rho = np.zeros(S.shape[1])
    rho[ok] = np.einsum("ij,ij->j", x0[:, ok], x1[:, ok]) / den[ok]
    rho = np.clip(rho, -max_rho, max_rho)
    s2 = np.mean((x1 - x0 * rho) ** 2, axis=0)
    num = np.sum(4.0 * rho**2 * s2**2 / ((1.0 - rho) ** 6 * (1.0 + rho) ** 2))
    dnm = np.sum(s2**2 / (1.0 - rho) ** 4)
    if not dnm > 0.0:
        return 1
    L = 1.1447 * (num / dnm * N) ** (1.0 / 3.0)
    return int(min(max(math.ceil(L), 1), N))


def hold_clusters(t: FloatArray, q: FloatArray, gap_s: float = 0.25,
                  q_tol: float = 5e-3) -> np.ndarray:
    """Cluster ids (N,) of static samples by hold: a new hold starts where consecutive
    samples are more than ``gap_s`` (s) apart or the pose jumped by more than ``q_tol``
    (rad, any joint). At rest a seal holds a force anywhere within its static band, the
    same for the whole hold and new at the next one: samples of one hold share that error,
    so a hold is one cluster of the robust covariance."""
    tt = np.asarray(t, dtype=float)
    Q = np.asarray(q, dtype=float)
    if tt.size == 0:
        return np.zeros(0, dtype=np.int64)
    new = np.r_[False, (np.diff(tt) > gap_s) | (np.max(np.abs(np.diff(Q, axis=0)), axis=1)
                                                 > q_tol)]
    return np.cumsum(new).astype(np.int64)


def cycle_clusters(t: FloatArray, hold_t0: FloatArray) -> np.ndarray:
    """Cluster ids (N,) of move-hold cycles: a cycle starts at each hold's first sample
    (``hold_t0``, s) and runs to the next hold's; samples before the first hold are cycle 0.

    In a stop-and-go excitation every hold resets the seal friction's state (a new draw
    from the static band) and the move that follows is a new sub-experiment: the residual
    errors of a whole cycle are correlated with each other (the friction pattern of that
    move) and, to first order, independent of the other cycles'. The cycle is therefore
    the independent unit of the dynamic fits' robust covariance.
    """
    starts = np.sort(np.asarray(hold_t0, dtype=float))
    return np.searchsorted(starts, np.asarray(t, dtype=float), side="right").astype(np.int64)


def _cr2_cov(Nl: FloatArray, S: FloatArray, grams: list[FloatArray]) -> FloatArray:
    """Bias-reduced cluster-robust covariance (CR2, Bell & McCaffrey 2002) in the fit's
    scaled coordinates.

    ``Nl`` = X'WX, ``S`` (G, p) the cluster score sums ``X_g' W e_g``, ``grams`` the
    cluster Gram matrices ``B_g = X_g' W X_g``. Each cluster's residuals are
    shrunk by its leverage, ``e_g -> (I - H_gg)^(-1/2) e_g``, which in parameter space is
    ``X_g' (I - H_gg)^(-1/2) e_g = (I - B_g N^-1)^(-1/2) s_g``; with ``R = N^(1/2)``,
    ``C_g = R^-1 B_g R^-1 = Q L Q'`` the adjusted, whitened score is ``v_g = Q (1 - L)^(-1/2)
    Q' R^-1 s_g`` and ``cov = R^-1 (sum v_g v_g') R^-1``. Unbiased for independent
    clusters with equal-variance errors (CR0 underestimates by about the leverage; with
    few clusters per parameter, badly).
    """
    lam, V = np.linalg.eigh(Nl)
    lam = np.clip(lam, lam.max() * 1e-14, None)
    Rinv = (V / np.sqrt(lam)) @ V.T
    U = S @ Rinv  # rows R^-1 s_g (Rinv symmetric)
    out = np.zeros_like(Nl)
    for g, Bg in enumerate(grams):
        C = Rinv @ Bg @ Rinv
        lg, Qg = np.linalg.eigh(0.5 * (C + C.T))
        f = 1.0 / np.sqrt(np.clip(1.0 - lg, 1e-6, None))
        v = Qg @ (f * (Qg.T @ U[g]))
        out += np.outer(v, v)
    return Rinv @ out @ Rinv


def gram_base_columns(G: FloatArray, rtol: float = 1e-8) -> np.ndarray:
    """:func:`data_base_columns` from the Gram matrix ``A^T A`` of the stacked regressor."""
    G = np.asarray(G, dtype=float)
    scale = np.sqrt(np.clip(np.diag(G), 0.0, None))
    scale[scale == 0.0] = 1.0
    lam, V = np.linalg.eigh(G / np.outer(scale, scale))
    As = np.sqrt(np.clip(lam, 0.0, None))[:, None] * V.T
    _, R, piv = scipy.linalg.qr(As, mode="economic", pivoting=True)
    d = np.abs(np.diag(R))
    rank = int(np.sum(d > rtol * d[0])) if d.size else 0
    return np.sort(piv[:rank])


def _solve_normal(Nm: FloatArray, rhs: FloatArray) -> FloatArray:
    try:
        cf = scipy.linalg.cho_factor(Nm)
        return np.asarray(scipy.linalg.cho_solve(cf, rhs))
    except np.linalg.LinAlgError:
        return np.asarray(np.linalg.lstsq(Nm, rhs, rcond=None)[0])


def _cluster_sums(S: FloatArray, cluster: np.ndarray) -> FloatArray:
    """Row sums of S per cluster id (any order of ids)."""
    c = np.asarray(cluster)
    if c.size > 1 and np.all(c[1:] >= c[:-1]):
        starts = np.flatnonzero(np.r_[True, c[1:] != c[:-1]])
        return np.add.reduceat(S, starts, axis=0)
    _, inv = np.unique(c, return_inverse=True)
    return np.stack([np.bincount(inv, weights=S[:, a]) for a in range(S.shape[1])], axis=1)


def _cluster_order(cluster: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
    """(permutation or None, start index of each cluster) to visit clusters as slices."""
    c = np.asarray(cluster)
    perm = None
    if c.size > 1 and not np.all(c[1:] >= c[:-1]):
        perm = np.argsort(c, kind="stable")
        c = c[perm]
    starts = np.flatnonzero(np.r_[True, c[1:] != c[:-1]]) if c.size else np.zeros(0, int)
    return perm, starts


@dataclass
class BlockNormals:
    """Per-block normal-equation pieces of the stacked rows of :class:`JointBlock` s.

    Attributes
    ----------
    grams : list of (p_j, p_j) arrays
        ``A_j^T K_j A_j`` (``K_j``: the kept rows).
    rhs : list of (p_j,) arrays
        ``A_j^T K_j tau_j``.
    btb : list of float
        ``tau_j^T K_j tau_j``.
    counts : list of float
        Kept rows per block.
    G : (p, p) array
        Sum of the grams: the Gram matrix of the stacked (unweighted, unscaled) regressor.
    """

    grams: list[FloatArray]
    rhs: list[FloatArray]
    btb: list[float]
    counts: list[float]
    G: FloatArray


def _cols_index(cols: np.ndarray) -> slice | np.ndarray:
    """A slice where the columns are a contiguous range (no fancy-index copies)."""
    c = np.asarray(cols)
    if c.size and np.all(np.diff(c) == 1):
        return slice(int(c[0]), int(c[-1]) + 1)
    return c


def block_normals(blocks: list[JointBlock], p: int, tau: FloatArray,
                  keep: np.ndarray | None = None) -> BlockNormals:
    """One pass over the data: each block's Gram matrix, right-hand side and ``tau^T tau``."""
    out = BlockNormals([], [], [], [], np.zeros((p, p)))
    for b in blocks:
        bj = tau[:, b.joint]
        if keep is None:
            Aw, bw, n = b.A, bj, float(len(bj))
        else:
            kj = keep[:, b.joint]
            Aw, bw, n = b.A * kj[:, None], bj * kj, float(np.count_nonzero(kj))
        Gj = Aw.T @ b.A
        out.grams.append(Gj)
        out.rhs.append(Aw.T @ bj)
        out.btb.append(float(bw @ bj))
        out.counts.append(n)
        out.G[np.ix_(b.cols, b.cols)] += Gj
    return out


def wls_blocks(blocks: list[JointBlock], p: int, tau: FloatArray,
               keep: np.ndarray | None = None, live: np.ndarray | None = None,
               cluster: np.ndarray | Callable[[FloatArray], np.ndarray] | None = None,
               calibration: FloatArray | None = None,
               calibration_var: FloatArray | None = None,
               normals: BlockNormals | None = None) -> WLSResult:
    """:func:`wls` on the stacked rows of reduced joint blocks, from normal equations.

    Each joint's rows form one weight group. The blocks' Gram matrices are formed once
    (:func:`block_normals`; both solves reuse them, the first fit's residual variances come
    from them too), and the residuals and robust scores of the final fit are computed block
    by block, so no (N, n, p) or stacked (R, p) array is made.

    Parameters
    ----------
    blocks : list of JointBlock
    p : int
        Number of parameters.
    tau : (N, n) array
        Joint torques, N m.
    keep : (N, n) bool array, optional
        Joint equations to use.
    live : (p,) bool array, optional
        Parameters to fit (the others are fixed at 0).
    cluster : (N,) int array or callable, optional
        Cluster of each sample for the robust covariance, bias-reduced (CR2,
        :func:`_cr2_cov`); default: each sample its own (HC0). A callable gets the score
        rows ``x_t w e_t`` (N, p_live) of the final fit, in scaled coordinates, and returns
        the ids (e.g. blocks of :func:`andrews_block_length`).
    calibration : (N, n, c) array, optional
        Torque sensitivities to calibration errors of variances ``calibration_var`` (c,).
    normals : BlockNormals, optional
        Precomputed :func:`block_normals` of these arguments.

    Returns
    -------
    WLSResult
        On the live parameters (``sigma`` per block, block order).
    """
    tau = np.asarray(tau, dtype=float)
    nm = normals if normals is not None else block_normals(blocks, p, tau, keep)
    live = np.ones(p, dtype=bool) if live is None else np.asarray(live, dtype=bool)
    L = np.flatnonzero(live)
    scale = np.sqrt(np.clip(np.diag(nm.G), 0.0, None))
    scale[scale == 0.0] = 1.0
    counts = np.array(nm.counts)
    R = float(counts.sum())
    kk = [None if keep is None else keep[:, b.joint] for b in blocks]
    ix = [_cols_index(b.cols) for b in blocks]

    def solve(w: FloatArray) -> tuple[FloatArray, FloatArray]:
        Nm = np.zeros((p, p))
        rhs = np.zeros(p)
        for b, Gj, rj, wj in zip(blocks, nm.grams, nm.rhs, w, strict=True):
            Nm[np.ix_(b.cols, b.cols)] += wj * Gj
            rhs[b.cols] += wj * rj
        Nm = Nm / np.outer(scale, scale)
        rhs = rhs / scale
        Nl = Nm[np.ix_(L, L)]
        x = np.zeros(p)
        x[L] = _solve_normal(Nl, rhs[L])
        return x / scale, Nl

    def residual(k: int, theta: FloatArray) -> FloatArray:
        b = blocks[k]
        return np.asarray(tau[:, b.joint] - b.A @ theta[b.cols])

    def sse(k: int, e: FloatArray) -> float:
        return float(e @ e if kk[k] is None else e[kk[k]] @ e[kk[k]])

    theta, _ = solve(np.ones(len(blocks)))
    sigma = np.zeros(len(blocks))
    for k, b in enumerate(blocks):
        x = theta[b.cols]
        s2 = nm.btb[k] - 2.0 * float(x @ nm.rhs[k]) + float(x @ nm.grams[k] @ x)
        if s2 < 1e-6 * nm.btb[k]:  # cancellation: form the residuals
            s2 = sse(k, residual(k, theta))
        sigma[k] = max(np.sqrt(max(s2, 0.0) / max(counts[k], 1.0)), 1e-300)
    w = 1.0 / sigma**2
    theta, Nl = solve(w)
    es = [residual(k, theta) for k in range(len(blocks))]
    sigma = np.array([np.sqrt(sse(k, e) / max(counts[k], 1.0)) for k, e in enumerate(es)])
    Ninv = np.linalg.pinv(Nl)
    w_mean = float(np.dot(w, counts) / R)
    sv = np.sqrt(np.clip(np.linalg.eigvalsh(Nl / w_mean), 0.0, None))
    cond = float(sv[-1] / sv[0]) if sv[0] > 0 else float("inf")
    sse_w = float(np.dot(w, sigma**2 * counts))
    cov_white = Ninv * sse_w / max(R - len(L), 1.0)
    S = np.zeros((tau.shape[0], p))
    for k, (b, e) in enumerate(zip(blocks, es, strict=True)):
        f = w[k] * e if kk[k] is None else w[k] * kk[k] * e
        S[:, ix[k]] += b.A * f[:, None]
    S = S[:, L] if len(L) < p else S
    sl = scale[L]
    if callable(cluster):
        cluster = np.asarray(cluster(S / sl))
    if cluster is None:
        cov = Ninv @ ((S.T @ S) / np.outer(sl, sl)) @ Ninv
    else:
        perm, starts = _cluster_order(np.asarray(cluster))
        ends = np.r_[starts[1:], S.shape[0]]
        Sg = np.add.reduceat(S if perm is None else S[perm], starts, axis=0) / sl
        grams = [np.zeros((len(L), len(L))) for _ in starts]
        pos = {int(c): r for r, c in enumerate(L)}
        for k, b in enumerate(blocks):
            f = np.full(tau.shape[0], w[k]) if kk[k] is None else w[k] * kk[k]
            A = b.A if perm is None else b.A[perm]
            f = f if perm is None else f[perm]
            at = [r for r, c in enumerate(b.cols) if int(c) in pos]
            dst = np.array([pos[int(b.cols[r])] for r in at], dtype=int)
            Ak = A[:, at] / scale[b.cols[at]]
            Awk = Ak * f[:, None]
            for g, (a0, z0) in enumerate(zip(starts, ends, strict=True)):
                grams[g][np.ix_(dst, dst)] += Awk[a0:z0].T @ Ak[a0:z0]
        cov = _cr2_cov(Nl, Sg, grams)
    if calibration is not None and calibration_var is not None:
        cal = np.asarray(calibration, dtype=float)
        M = np.zeros((p, cal.shape[2]))
        for k, b in enumerate(blocks):
            Aw = b.A * w[k] if kk[k] is None else b.A * (w[k] * kk[k])[:, None]
            M[b.cols] += Aw.T @ cal[:, b.joint, :]
        Lc = Ninv @ (M[L] / sl[:, None])
        cov = cov + (Lc * np.asarray(calibration_var)[None, :]) @ Lc.T
    D = np.diag(1.0 / sl)
    return WLSResult(theta=theta[L], cov=D @ cov @ D, cov_white=D @ cov_white @ D,
                     cond=cond, sigma=sigma)


# --------------------------------------------------------------------------- samples


def static_mask(qd: FloatArray, qdd: FloatArray, qd_max: float = 0.01,
                qdd_max: float = 0.05) -> np.ndarray:
    """Seed 000's "sorted to obtain static values only": samples whose every joint rate is
    below ``qd_max`` (rad/s) and every acceleration below ``qdd_max`` (rad/s^2)."""
    return np.asarray((np.max(np.abs(qd), axis=1) < qd_max)
                      & (np.max(np.abs(qdd), axis=1) < qdd_max))


@dataclass
class Identification:
    """An identified model: what :func:`identify_torques` returns and PARAMS.toml stores.

    Attributes
    ----------
    machine : str
    model : str
        One of ``MODELS``.
    names : tuple of str
    params, std : (p,) arrays
        Estimates and standard errors (units per parameter, see the module docstring).
    cond : float
        Condition number of the (column-scaled, weighted) regressor.
    residual_rms : dict
        Joint name -> residual RMS of the fit, N m.
    n_samples : int
        Samples used.
    offsets : bool
        Whether the last ``n_actuators`` parameters are per-actuator force offsets.
    actuator_names : tuple of str
    extra : dict
        Anything else worth recording (selection thresholds, filter cutoff, ...).
    """

    machine: str
    model: str
    names: tuple[str, ...]
    params: FloatArray
    std: FloatArray
    cond: float
    residual_rms: dict[str, float]
    n_samples: int
    offsets: bool = False
    actuator_names: tuple[str, ...] = ()
    std_white: FloatArray | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready summary: ``params`` and ``std`` by name, ``cond``, residuals."""
        return {
            "machine": self.machine,
            "model": self.model,
            "params": dict(zip(self.names, map(float, self.params), strict=True)),
            "std": dict(zip(self.names, map(float, self.std), strict=True)),
            "cond": self.cond,
            "residual_rms_Nm": self.residual_rms,
            "n_samples": self.n_samples,
            **self.extra,
        }

    def rigid_count(self) -> int:
        """Number of rigid-body parameters (the leading ones)."""
        n_act = len(self.actuator_names)
        extra = (2 * n_act if self.model == "dynamic+friction" else 0)
        extra += n_act if self.offsets else 0
        return len(self.params) - extra

    def torque(self, machine: Machine, q: FloatArray, qd: FloatArray, qdd: FloatArray,
               actuators: Actuators | None = None, with_offsets: bool = True) -> FloatArray:
        """Model joint torques (N, n), N m: what the actuators must supply in free motion."""
        theta = np.array(self.params, dtype=float)
        if self.offsets and not with_offsets:
            theta[-len(self.actuator_names):] = 0.0
        return model_torque(machine, self.model, theta, q, qd, qdd, actuators, self.offsets)


def identify_torques(machine: Machine, model: str, q: FloatArray, qd: FloatArray,
                     qdd: FloatArray, tau: FloatArray, actuators: Actuators | None = None,
                     offsets: bool = False, t: FloatArray | None = None,
                     block_s: float | None = None,
                     calibration: FloatArray | None = None,
                     calibration_var: FloatArray | None = None,
                     rows: np.ndarray | None = None,
                     cluster: np.ndarray | None = None,
                     holds: np.ndarray | None = None) -> Identification:
    """Fit ``model`` to joint torques ``tau`` (N, n), N m, at states (q, qd, qdd).

    Samples are used as given (select static ones beforehand for the static models, see
    :func:`static_mask`). ``rows`` (N, n) bool optionally drops single joint equations
    (e.g. where friction is undetermined). Robust standard errors (bias-reduced CR2):
    ``cluster`` (N,) int gives the clusters (e.g. :func:`hold_clusters`); else ``t`` (s,
    equally spaced samples in time order) groups samples into blocks of ``block_s`` s,
    by default of the automatic length of :func:`andrews_block_length` for this fit's
    scores; ``holds`` (N,) int (hold id, -1 for motion) makes each hold one cluster of
    its own within that; neither: per sample. ``calibration`` (N, n, c) / ``calibration_var`` (c,):
    see :func:`wls`. ``extra`` records ``se_clusters`` and ``se_block_s``.
    """
    act = actuators
    if act is None and (model == "dynamic+friction" or offsets):
        act = Actuators.from_machine(machine)
    act_names = act.names if act is not None else actuator_names(machine)
    n_act = len(act_names)
    blocks, p = model_blocks(machine, model, q, qd, qdd, act, offsets)
    TAU = np.asarray(tau, dtype=float)
    N, n = TAU.shape
    keep = None if rows is None else np.asarray(rows, dtype=bool)
    info: dict[str, Any] = {}
    clus: np.ndarray | Callable[[FloatArray], np.ndarray] | None = None
    if cluster is not None:
        clus = np.asarray(cluster)
        if clus.shape != (N,):
            raise ValueError(f"cluster must hold one id per sample ({N}), got shape "
                             f"{clus.shape}")
    elif t is not None:
        tt = np.asarray(t, dtype=float)
        hid = None if holds is None else np.asarray(holds, dtype=np.int64)

        def with_holds(ids: np.ndarray) -> np.ndarray:
            # a hold is one cluster, whatever the block boundaries
            if hid is None or not np.any(hid >= 0):
                return ids
            out = ids.copy()
            out[hid >= 0] = int(ids.max()) + 1 + hid[hid >= 0]
            return np.unique(out, return_inverse=True)[1].astype(np.int64)

        if block_s is not None:
            clus = with_holds(np.floor((tt - tt[0]) / block_s).astype(np.int64))
            info["se_block_s"] = float(block_s)
        else:
            dt = float(np.median(np.diff(tt))) if len(tt) > 1 else 1.0

            def auto_blocks(S: FloatArray) -> np.ndarray:
                L = andrews_block_length(S)
                info["se_block_s"] = L * dt
                ids = with_holds(np.asarray(np.arange(len(tt)) // L, dtype=np.int64))
                info["se_clusters"] = int(np.unique(ids).size)
                return ids

            clus = auto_blocks
    names = parameter_names(machine, model, act, offsets)
    n_rigid = p - (2 * n_act if model == "dynamic+friction" else 0) - (n_act if offsets else 0)
    nm = block_normals(blocks, p, TAU, keep)
    # joints without a nonzero (kept) entry, e.g. an actuator the data never move, carry
    # no rows
    used = [k for k, Gj in enumerate(nm.grams) if np.trace(Gj) > 0.0]
    if len(used) < len(blocks):
        blocks = [blocks[k] for k in used]
        nm = BlockNormals([nm.grams[k] for k in used], [nm.rhs[k] for k in used],
                          [nm.btb[k] for k in used], [nm.counts[k] for k in used], nm.G)
    # actuator terms (friction, offsets) of an actuator the data never move are fixed at 0
    live = np.ones(p, dtype=bool)
    live[n_rigid:] = np.diag(nm.G)[n_rigid:] > 0.0
    cols = gram_base_columns(nm.G[np.ix_(live, live)])
    if len(cols) < int(live.sum()):
        idx = np.flatnonzero(live)
        missing = [names[c] for c in idx if c not in set(idx[cols].tolist())]
        raise ValueError(f"the data do not excite all parameters of model {model!r}: "
                         f"not identifiable: {', '.join(missing)}")
    res = wls_blocks(blocks, p, TAU, keep, live, clus, calibration, calibration_var,
                     normals=nm)
    theta = np.zeros(p)
    std = np.zeros(p)
    std_white = np.zeros(p)
    theta[live] = res.theta
    std[live] = np.sqrt(np.clip(np.diag(res.cov), 0.0, None))
    std_white[live] = np.sqrt(np.clip(np.diag(res.cov_white), 0.0, None))
    resid = {machine.joint_names[b.joint]: float(sg) for b, sg in zip(blocks, res.sigma,
                                                                         strict=True)}
    ident = Identification(
        machine=machine.name, model=model, names=names, params=theta, std=std, cond=res.cond,
        residual_rms=resid, n_samples=int(N), offsets=offsets, actuator_names=act_names,
        std_white=std_white)
    if not live.all():
        ident.extra["fixed_zero"] = [names[c] for c in np.flatnonzero(~live)]
    if isinstance(clus, np.ndarray):
        info["se_clusters"] = int(np.unique(clus).size)
    ident.extra.update(info)
    return ident
