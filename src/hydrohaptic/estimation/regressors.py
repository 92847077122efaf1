"""Regressors of the arm's models: joint torques linear in the parameters.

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

The regressor comes dense (:func:`model_regressor`, (N, n, p)) or reduced to one block per
joint (:func:`model_blocks`, :class:`JointBlock`), which the least squares of
:mod:`hydrohaptic.estimation.least_squares` take.
"""

from __future__ import annotations

from dataclasses import dataclass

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


# --------------------------------------------------------------------------- identifiability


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
