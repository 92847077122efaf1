"""Regressors of the arm's models: joint torques linear in the parameters.

Models (``MODELS``, :data:`MODEL_SPECS`), each linear in its parameters,
``tau_act = Y(q, qd, qdd) theta``; their rigid-body part is a planar model of
:data:`hydrohaptic.dynamics.PLANAR_MODELS`, where each is defined once:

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
it by a tare of the run it is applied to. The actuator columns are defined once too
(:func:`_actuator_columns`).

One generic function (:func:`_joint_rows`) gives a model's rows on the machine's joints in
whatever scalars it is handed: (N,) arrays make the batched regressor, dense
(:func:`model_regressor`, (N, n, p)) or reduced to one block per joint
(:func:`model_blocks`, :class:`JointBlock`, which the least squares of
:mod:`hydrohaptic.estimation.least_squares` take); traced symbols make the per-sample
evaluator in Python floats (:func:`sample_model_torque`, the live estimator's).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg

from hydrohaptic.chain import FloatArray
from hydrohaptic.dynamics import (
    PLANAR_MODELS,
    PlanarState,
    Scalar,
    planar_columns,
    planar_layout,
    planar_regressor,
    planar_rows,
)
from hydrohaptic.estimation.endpoint import Actuators, actuator_names
from hydrohaptic.machine import Machine

#: Smoothing velocity of the Coulomb term, m/s (cylinder) or rad/s (motor).
V_EPS = 2.0e-3


@dataclass(frozen=True)
class ModelSpec:
    """An identification model: a planar model of
    :data:`~hydrohaptic.dynamics.PLANAR_MODELS`, with or without the actuators' seal
    friction; ``static``: fitted on static samples only."""

    planar: str
    friction: bool = False
    static: bool = False


#: The identification models by name.
MODEL_SPECS: dict[str, ModelSpec] = {
    "gravity": ModelSpec("gravity", static=True),
    "seed000": ModelSpec("seed000", static=True),
    "dynamic": ModelSpec("dynamic"),
    "dynamic+friction": ModelSpec("dynamic", friction=True),
}
MODELS = tuple(MODEL_SPECS)
STATIC_MODELS = tuple(name for name, spec in MODEL_SPECS.items() if spec.static)


def _actuator_columns(friction: bool, offsets: bool, a: Scalar, qd: Scalar, v_eps: float,
                      tanh: Callable[[Scalar], Scalar]) -> list[tuple[str, Scalar]]:
    """An actuator's parameters and their joint-torque entries, in any scalars: ``a`` the
    moment arm (m/rad), ``qd`` its joint's rate; seal friction ``F_c``: ``a tanh(v /
    v_eps)``, ``b``: ``a v`` with ``v = a qd`` the cylinder velocity; offset ``F_0``: ``a``."""
    cols: list[tuple[str, Scalar]] = []
    if friction:
        v = a * qd
        cols += [("F_c", a * tanh(v / v_eps)), ("b", a * v)]
    if offsets:
        cols.append(("F_0", a))
    return cols


def actuator_parameter_groups(model: str, offsets: bool = False) -> tuple[str, ...]:
    """The per-actuator parameters of ``model`` (``"F_c"``, ``"b"``, ``"F_0"``), in the
    order of their groups after the rigid-body ones (each group: one per actuator)."""
    spec = _spec(model)
    return tuple(n for n, _ in _actuator_columns(spec.friction, offsets, 0.0, 0.0, 1.0,
                                                 math.tanh))


def _joint_rows(machine: Machine, model: str, q: Sequence[Scalar], qd: Sequence[Scalar],
                qdd: Sequence[Scalar], arms: Sequence[Scalar], act_joints: Sequence[int],
                offsets: bool, v_eps: float, cos: Callable[[Scalar], Scalar],
                sin: Callable[[Scalar], Scalar], tanh: Callable[[Scalar], Scalar]
                ) -> tuple[dict[int, list[tuple[int, Scalar]]], int]:
    """The rows of ``model`` on the machine's joints, in any scalars: ``q``, ``qd``, ``qdd``
    one per joint, ``arms`` one per actuator (on joints ``act_joints``).

    Returns ``{joint: [(column, entry), ...]}`` for the joints with a nonzero entry (joint
    order; the planar model's columns first, then the actuators') and the number of
    parameters p.
    """
    spec = _spec(model)
    idx = list(machine.planar_index)
    if not idx:
        raise ValueError(f"machine {machine.name!r} has no planar joints to identify")
    _check_links(machine, model)
    x = PlanarState([q[j] for j in idx], [qd[j] for j in idx], [qdd[j] for j in idx],
                    machine.planar_arm.l, float(machine.spec.gravity), cos, sin)
    cols = planar_columns(spec.planar, x)
    rows = {idx[r]: row for r, row in enumerate(planar_rows(cols, x))}
    p = len(cols)
    groups = actuator_parameter_groups(model, offsets)
    n_a = len(act_joints)
    for i, j in enumerate(act_joints):
        terms = _actuator_columns(spec.friction, offsets, arms[i], qd[j], v_eps, tanh)
        rows.setdefault(int(j), []).extend((p + g * n_a + i, y)
                                           for g, (_, y) in enumerate(terms))
    return dict(sorted(rows.items())), p + len(groups) * n_a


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
    The ``dynamic`` entry of :data:`~hydrohaptic.dynamics.PLANAR_MODELS`: in plane
    coordinates (x, z) with ``theta_i = q_1 + ... + q_i``, ``e_x = (c, s)``,
    ``e_z = (-s, c)``, ``perp(v) = (-v_z, v_x)`` and ``a x b = a_x b_z - a_z b_x``: the
    joint origin accelerates by ``a_i = sum_{k<i} l_k (theta''_k perp(e_x,k) -
    theta'_k^2 e_x,k)``; a first moment along a unit vector u of link i needs the force
    ``theta''_i perp(u) - theta'_i^2 u`` and the moment ``u x (a_i + g e_z0)`` about its
    joint, whose moment about joint j <= i adds ``(O_i - O_j) x force``. Masses regroup
    onto the inboard link's ``MX_R`` and ``ZZ_R``.
    """
    return planar_regressor("dynamic", q, qd, qdd, np.asarray(l, dtype=float), g)


def planar_base_parameters(machine: Machine) -> FloatArray:
    """Base parameters of :func:`planar_dynamic_regressor` for the machine's planar joints
    (kg m^2, kg m, kg m per link), from its standard inertial parameters."""
    return PLANAR_MODELS["dynamic"].values(machine.planar_arm)


def parameter_names(machine: Machine, model: str, actuators: Actuators | None = None,
                    offsets: bool = False) -> tuple[str, ...]:
    """Names of the parameters of ``model`` (``"<link>.<name>"``, friction per actuator)."""
    spec = _spec(model)
    joints = [machine.joint_names[j] for j in machine.planar_index]
    names = [name.format(joint=joints[link])
             for link, name in planar_layout(spec.planar, len(joints))]
    act_names = actuators.names if actuators is not None else actuator_names(machine)
    names += [f"{a}.{g}" for g in actuator_parameter_groups(model, offsets) for a in act_names]
    return tuple(names)


def model_parameters(machine: Machine, model: str) -> FloatArray:
    """The machine description's own values of the rigid-body parameters of ``model``
    (``rho_G`` kg m, seed 000 ``a..d`` N m, or the planar base parameters)."""
    spec = _spec(model)
    _check_links(machine, model)
    return PLANAR_MODELS[spec.planar].values(machine.planar_arm)


def _spec(model: str) -> ModelSpec:
    if model not in MODEL_SPECS:
        raise ValueError(f"model must be one of {', '.join(MODEL_SPECS)}; got {model!r}")
    return MODEL_SPECS[model]


def _check_links(machine: Machine, model: str) -> None:
    need = PLANAR_MODELS[_spec(model).planar].links
    k = len(machine.planar_index)
    if need is not None and k != need:
        names = ", ".join(machine.joint_names[j] for j in machine.planar_index)
        count = {1: "one", 2: "two", 3: "three"}.get(need, str(need))
        raise ValueError(f"model {model!r} needs exactly {count} planar joints; machine "
                         f"{machine.name!r} has {k} ({names})")


# --------------------------------------------------------------------------- batched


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
    zero) without its zero rows and columns: the block of planar joint r holds the
    columns of the links i >= r (gravity: the ``[g cos theta_i, -g sin theta_i]`` of seed
    001 eq. 14; dynamic: the base-parameter columns); friction and offset columns go to
    the block of the actuator's joint. :func:`_joint_rows` on (N,) arrays.

    Returns
    -------
    blocks : list of JointBlock
        Joint order.
    p : int
        Number of parameters.
    """
    _spec(model)
    Q = np.atleast_2d(np.asarray(q, dtype=float))
    N = Q.shape[0]

    def per_joint(a: FloatArray) -> list[FloatArray]:
        return list(np.ascontiguousarray(np.atleast_2d(np.asarray(a, dtype=float)).T))

    act_joints: list[int] = []
    arms: list[FloatArray] = []
    if MODEL_SPECS[model].friction or offsets:
        act = actuators or Actuators.from_machine(machine)
        act_joints = [int(j) for j in act.joint_index]
        arms = per_joint(act.moment_arms(Q))
    rows, p = _joint_rows(machine, model, per_joint(Q), per_joint(qd), per_joint(qdd), arms,
                          act_joints, offsets, v_eps, np.cos, np.sin, np.tanh)
    blocks = []
    for j, row in rows.items():
        A = np.empty((len(row), N))
        for r, (_, y) in enumerate(row):
            A[r] = y
        blocks.append(JointBlock(j, np.array([c for c, _ in row]), A.T))
    return blocks, p


def model_regressor(machine: Machine, model: str, q: FloatArray, qd: FloatArray,
                    qdd: FloatArray, actuators: Actuators | None = None,
                    offsets: bool = False, v_eps: float = V_EPS) -> FloatArray:
    """Regressor (N, n, p) of ``model``: joint torques (N m) = Y theta, all joints of the
    machine (rows of joints the model does not cover are zero); :func:`model_blocks`
    written out.

    ``q``, ``qd``, ``qdd``: (N, n) joint angles (rad), rates (rad/s), accelerations (rad/s^2).
    """
    blocks, p = model_blocks(machine, model, q, qd, qdd, actuators, offsets, v_eps)
    N, n = np.atleast_2d(np.asarray(q, dtype=float)).shape
    Y = np.zeros((N, n, p))
    for b in blocks:
        Y[:, b.joint, b.cols] = b.A
    return Y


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


# --------------------------------------------------------------------------- per sample

#: ``f(q, qd, qdd, arms, theta)`` -> joint torques (n,), N m: :func:`sample_model_torque`.
SampleTorque = Callable[[Sequence[float], Sequence[float], Sequence[float], Sequence[float],
                         Sequence[float]], list[float]]


class _Sym:
    """A quantity of a per-sample function being written: arithmetic writes a line."""

    __slots__ = ("prog", "ref")

    def __init__(self, prog: _Program, ref: str) -> None:
        self.prog = prog
        self.ref = ref

    def __add__(self, o: Any) -> Any:
        return self.prog.op("+", self, o)

    def __radd__(self, o: Any) -> Any:
        return self.prog.op("+", o, self)

    def __sub__(self, o: Any) -> Any:
        return self.prog.op("-", self, o)

    def __rsub__(self, o: Any) -> Any:
        return self.prog.op("-", o, self)

    def __mul__(self, o: Any) -> Any:
        return self.prog.op("*", self, o)

    def __rmul__(self, o: Any) -> Any:
        return self.prog.op("*", o, self)

    def __truediv__(self, o: Any) -> Any:
        return self.prog.op("/", self, o)

    def __rtruediv__(self, o: Any) -> Any:
        return self.prog.op("/", o, self)

    def __neg__(self) -> Any:
        return self.prog.line(f"-{self.ref}", (self,))


_FOLD: dict[str, Callable[[float, float], float]] = {
    "+": lambda a, b: a + b, "-": lambda a, b: a - b, "*": lambda a, b: a * b,
    "/": lambda a, b: a / b,
}


class _Program:
    """Straight-line Python traced from the definitions: one assignment per operation on a
    symbol (an operation already written is reused), operations on numbers done at once,
    a zero or unit operand dropped."""

    def __init__(self) -> None:
        self.lines: list[tuple[str, str, tuple[str, ...]]] = []  # target, expression, uses
        self.seen: dict[str, _Sym] = {}
        self.groups: list[tuple[str, list[_Sym]]] = []

    def inputs(self, name: str, count: int) -> list[_Sym]:
        """``count`` symbols unpacked from the argument ``name``."""
        syms = [_Sym(self, f"_{name}{i}") for i in range(count)]
        self.groups.append((name, syms))
        return syms

    def line(self, expr: str, uses: tuple[Any, ...]) -> _Sym:
        if expr in self.seen:
            return self.seen[expr]
        ref = f"_{len(self.lines)}"
        self.lines.append((ref, expr, tuple(u.ref for u in uses if isinstance(u, _Sym))))
        self.seen[expr] = sym = _Sym(self, ref)
        return sym

    def call(self, fn: str, a: Any) -> Any:
        if isinstance(a, _Sym):
            return self.line(f"{fn}({a.ref})", (a,))
        return float(getattr(math, fn)(a))

    def op(self, o: str, a: Any, b: Any) -> Any:
        num_a, num_b = not isinstance(a, _Sym), not isinstance(b, _Sym)
        if num_a and num_b:
            return _FOLD[o](float(a), float(b))
        if o == "+" and (num_a and a == 0.0 or num_b and b == 0.0):
            return b if num_a else a
        if o == "-" and num_b and b == 0.0:
            return a
        if o == "-" and num_a and a == 0.0:
            return -b
        if o in "*/" and num_a and a == 0.0 or o == "*" and num_b and b == 0.0:
            return 0.0
        if (o == "*" and num_a and a == 1.0) or (o in "*/" and num_b and b == 1.0):
            return b if o == "*" and num_a else a
        return self.line(f"{_atom(a)} {o} {_atom(b)}", (a, b))

    def function(self, name: str, out: Sequence[Any]) -> str:
        """The source of ``def name(<inputs>): ... return [out]``, unused lines left out."""
        need = {o.ref for o in out if isinstance(o, _Sym)}
        keep = []
        for ref, expr, uses in reversed(self.lines):
            if ref in need:
                keep.append(f"    {ref} = {expr}")
                need.update(uses)
        head = [f"    {', '.join(x.ref for x in syms)}{',' if len(syms) == 1 else ''} = {arg}"
                for arg, syms in self.groups if any(x.ref in need for x in syms)]
        args = ", ".join(arg for arg, _ in self.groups)
        ret = ", ".join(_atom(o) for o in out)
        return (f"def {name}({args}):\n" + "\n".join(head + keep[::-1])
                + f"\n    return [{ret}]\n")


def _atom(a: Any) -> str:
    if isinstance(a, _Sym):
        return a.ref
    v = float(a)
    if not math.isfinite(v):
        raise ValueError(f"a constant of the model is not finite: {v!r}")
    return repr(v) if v >= 0.0 else f"({v!r})"


def sample_model_torque(machine: Machine, model: str, actuators: Actuators | None = None,
                        offsets: bool = False, v_eps: float = V_EPS) -> SampleTorque:
    """The per-sample evaluator of :func:`model_torque`, in Python floats.

    Returns ``f(q, qd, qdd, arms, theta)``: joint torques (a list of n floats, N m) at one
    sample, ``q``, ``qd``, ``qdd`` n joint angles (rad), rates (rad/s) and accelerations
    (rad/s^2), ``arms`` the actuators' moment arms at ``q`` (m/rad; any values when the
    model has no actuator terms), ``theta`` the p parameters. It is straight-line Python
    written by running :func:`_joint_rows` (the definitions that :func:`model_blocks` runs
    on arrays) on traced symbols, with the machine's lengths and gravity as constants and
    ``tau_j = sum_c theta_c Y[j, c]``: equal to :func:`model_torque` to rounding.
    """
    _spec(model)
    n = machine.n
    act_joints: list[int] = []
    if MODEL_SPECS[model].friction or offsets:
        act = actuators or Actuators.from_machine(machine)
        act_joints = [int(j) for j in act.joint_index]
    prog = _Program()

    rows, p = _joint_rows(
        machine, model, prog.inputs("q", n), prog.inputs("qd", n), prog.inputs("qdd", n),
        prog.inputs("arms", len(act_joints)), act_joints, offsets, v_eps,
        lambda a: prog.call("cos", a), lambda a: prog.call("sin", a),
        lambda a: prog.call("tanh", a))
    theta = prog.inputs("theta", p)
    out: list[Any] = [0.0] * n
    for j, row in rows.items():
        acc: Any = 0.0
        for c, y in row:
            acc = acc + theta[c] * y
        out[j] = acc
    src = prog.function("model_torque", out)
    ns: dict[str, Any] = {"cos": math.cos, "sin": math.sin, "tanh": math.tanh}
    exec(compile(src, f"<model_torque {model} {machine.name}>", "exec"), ns)
    fn: SampleTorque = ns["model_torque"]
    fn.__doc__ = f"Model {model!r} joint torques of {machine.name!r}, one sample:\n\n{src}"
    return fn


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
