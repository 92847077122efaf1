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
cluster-robust sandwich over blocks of ``block_s`` seconds, so that time-correlated
residuals count, plus the propagated transducer calibration uncertainty when given),
the condition number of the column-scaled weighted regressor and the residual RMS per joint.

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
from hydrohaptic.estimation.endpoint import Actuators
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
    Q = np.atleast_2d(np.asarray(q, dtype=float))
    QD = np.atleast_2d(np.asarray(qd, dtype=float))
    QDD = np.atleast_2d(np.asarray(qdd, dtype=float))
    N, k = Q.shape
    th = np.cumsum(Q, axis=1)
    w = np.cumsum(QD, axis=1)
    al = np.cumsum(QDD, axis=1)
    c, s = np.cos(th), np.sin(th)
    # joint origins and their accelerations (plus gravity), plane coordinates
    Ox = np.zeros((N, k))
    Oz = np.zeros((N, k))
    ax = np.zeros((N, k))
    az = np.full((N, k), float(g))
    for i in range(1, k):
        L = float(l[i - 1])
        Ox[:, i] = Ox[:, i - 1] + L * c[:, i - 1]
        Oz[:, i] = Oz[:, i - 1] + L * s[:, i - 1]
        ax[:, i] = ax[:, i - 1] + L * (-al[:, i - 1] * s[:, i - 1] - w[:, i - 1] ** 2 * c[:, i - 1])
        az[:, i] = az[:, i - 1] + L * (al[:, i - 1] * c[:, i - 1] - w[:, i - 1] ** 2 * s[:, i - 1])
    Y = np.zeros((N, k, 3 * k))
    for i in range(k):
        Y[:, : i + 1, 3 * i] = al[:, i : i + 1]
        for col, (ux, uz) in ((1, (c[:, i], s[:, i])), (2, (-s[:, i], c[:, i]))):
            fx = al[:, i] * (-uz) - w[:, i] ** 2 * ux
            fz = al[:, i] * ux - w[:, i] ** 2 * uz
            n_i = ux * az[:, i] - uz * ax[:, i]
            for j in range(i + 1):
                dx = Ox[:, i] - Ox[:, j]
                dz = Oz[:, i] - Oz[:, j]
                Y[:, j, 3 * i + col] = dx * fz - dz * fx + n_i
    return Y[0] if np.ndim(q) == 1 else Y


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
    act = actuators or Actuators.from_machine(machine)
    if model == "dynamic+friction":
        names += [f"{a}.F_c" for a in act.names] + [f"{a}.b" for a in act.names]
    if offsets:
        names += [f"{a}.F_0" for a in act.names]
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
        Block of each row for the cluster-robust covariance (default: every row its own).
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
    # cluster-robust sandwich
    score = As * (w * e)[:, None]
    if cluster is None:
        meat = score.T @ score
    else:
        _, inv = np.unique(cluster, return_inverse=True)
        S = np.zeros((int(inv.max()) + 1, As.shape[1]))
        np.add.at(S, inv, score)
        meat = S.T @ S
    cov = Ninv @ meat @ Ninv
    if calibration is not None and calibration_var is not None:
        L = Ninv @ ((As * w[:, None]).T @ np.asarray(calibration, dtype=float))
        cov = cov + (L * np.asarray(calibration_var)[None, :]) @ L.T
    D = np.diag(1.0 / scale)
    return WLSResult(theta=x / scale, cov=D @ cov @ D, cov_white=D @ cov_white @ D,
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
        Y = model_regressor(machine, self.model, q, qd, qdd, actuators, self.offsets)
        theta = np.array(self.params, dtype=float)
        if self.offsets and not with_offsets:
            theta[-len(self.actuator_names):] = 0.0
        return np.asarray(Y @ theta)


def identify_torques(machine: Machine, model: str, q: FloatArray, qd: FloatArray,
                     qdd: FloatArray, tau: FloatArray, actuators: Actuators | None = None,
                     offsets: bool = False, t: FloatArray | None = None, block_s: float = 1.0,
                     calibration: FloatArray | None = None,
                     calibration_var: FloatArray | None = None,
                     rows: np.ndarray | None = None) -> Identification:
    """Fit ``model`` to joint torques ``tau`` (N, n), N m, at states (q, qd, qdd).

    Samples are used as given (select static ones beforehand for the static models, see
    :func:`static_mask`). ``rows`` (N, n) bool optionally drops single joint equations
    (e.g. where friction is undetermined). ``t`` (s) groups rows into ``block_s`` blocks
    for the robust standard errors. ``calibration`` (N, n, c) / ``calibration_var`` (c,):
    see :func:`wls`.
    """
    act = actuators or Actuators.from_machine(machine)
    Y = model_regressor(machine, model, q, qd, qdd, act, offsets)
    N, n, p = Y.shape
    used = np.any(Y != 0.0, axis=(0, 2))
    keep = np.broadcast_to(used[None, :], (N, n)).copy()
    if rows is not None:
        keep &= rows
    joint = np.broadcast_to(np.arange(n)[None, :], (N, n))
    sample = np.broadcast_to(np.arange(N)[:, None], (N, n))
    A = Y[keep]
    b = np.asarray(tau, dtype=float)[keep]
    if t is None:
        cluster = sample[keep]
    else:
        tt = np.asarray(t, dtype=float)
        cluster = np.floor((tt - tt[0]) / block_s).astype(np.int64)[sample[keep]]
    cal = None if calibration is None else np.asarray(calibration)[keep]
    names = parameter_names(machine, model, act, offsets)
    # actuator terms (friction, offsets) of an actuator the data never move are fixed at 0
    n_rigid = p - (2 * act.n if model == "dynamic+friction" else 0) - (act.n if offsets else 0)
    live = np.ones(p, dtype=bool)
    live[n_rigid:] = np.linalg.norm(A[:, n_rigid:], axis=0) > 0.0
    cols = data_base_columns(A[:, live])
    if len(cols) < int(live.sum()):
        idx = np.flatnonzero(live)
        missing = [names[c] for c in idx if c not in set(idx[cols].tolist())]
        raise ValueError(f"the data do not excite all parameters of model {model!r}: "
                         f"not identifiable: {', '.join(missing)}")
    res = wls(A[:, live], b, joint[keep], cluster, cal, calibration_var)
    theta = np.zeros(p)
    std = np.zeros(p)
    std_white = np.zeros(p)
    theta[live] = res.theta
    std[live] = np.sqrt(np.clip(np.diag(res.cov), 0.0, None))
    std_white[live] = np.sqrt(np.clip(np.diag(res.cov_white), 0.0, None))
    resid = {machine.joint_names[j]: float(res.sigma[j]) for j in range(n) if used[j]}
    ident = Identification(
        machine=machine.name, model=model, names=names, params=theta, std=std, cond=res.cond,
        residual_rms=resid, n_samples=int(N), offsets=offsets, actuator_names=act.names,
        std_white=std_white)
    if not live.all():
        ident.extra["fixed_zero"] = [names[c] for c in np.flatnonzero(~live)]
    return ident
