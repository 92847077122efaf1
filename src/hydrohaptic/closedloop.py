"""Closed-loop teleoperation in simulation: operator, hand, master, link, controller, plant.

The loop of design.md section 1, every box stepped on one base tick (the plant's 1 ms):

=======================  ==========  =====================================================
component                rate        what it does
=======================  ==========  =====================================================
operator + hand          1 kHz       a simulated operator (:mod:`hydrohaptic.operator`)
                                     sets the intended handle position; the passive hand
                                     pushes the handle towards it
master + scheme          1 kHz       :class:`~hydrohaptic.master.MaglevMaster` and the
                                     named :class:`~hydrohaptic.teleop.Scheme`: command
                                     (tip velocity or displacement reference, cabin
                                     frame), feedback force, rendered stiffness
uplink                   1 kHz       master -> machine, seeded delay, jitter and loss
machine controller       100 Hz      coordinated control
                                     (:class:`~hydrohaptic.teleop.CoordinatedController`,
                                     compiled: ~5 us a call) -> valve commands, held (zero-order
                                     hold) until the next call
force estimate           100 Hz      endpoint force from the cylinder pressures
                                     (:class:`QuasiStaticEstimator`); never the truth
downlink                 100 Hz      machine -> master, same link model
plant                    1 kHz       :class:`hydrohaptic.sim.Plant` (MuJoCo + hydraulics)
=======================  ==========  =====================================================

Every period must be an integer multiple of the base tick (dm_control's
``compute_n_steps`` rule); :func:`n_ticks` refuses anything else before the loop starts.
All randomness (sensor noise, operator, link) is seeded, so a run is a pure function of
its arguments.

Sign convention (as :mod:`hydrohaptic.teleop`): ``f_e`` is the force the machine applies
**on** the environment, in the cabin frame; the plant's truth channel ``F_end_B`` is the
force of the environment on the tool, so ``f_e = -F_end_B`` (rotated into the cabin).

Example
-------
>>> import hydrohaptic as hh
>>> from hydrohaptic.closedloop import run_closed_loop
>>> s = run_closed_loop(hh.load_machine("excavator-20t"), scheme="rate-stiffness",
...                     env="wall", duration=0.2)
>>> s["sim_time_s"], s["scheme"]
(0.2, 'rate-stiffness')
"""

from __future__ import annotations

import dataclasses
import gc
import math
import random
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from heapq import heappop, heappush
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from hydrohaptic.hydraulics import _jit
from hydrohaptic.kinematics import chain_arrays
from hydrohaptic.machine import Machine
from hydrohaptic.master import MaglevMaster
from hydrohaptic.operator import (
    ForceTargetOperator,
    Intent,
    Observation,
    PassiveHand,
    ReachOperator,
    subject,
)
from hydrohaptic.sim.environments import EnvironmentSpec
from hydrohaptic.sim.plant import Plant, working_pose
from hydrohaptic.teleop import (
    SCHEME_NAMES,
    CoordinatedController,
    default_valves,
    make_scheme,
    tip_servo,
)
from hydrohaptic.teleop.coordinated import FastCoordinated, interp, pose_jacobian
from hydrohaptic.teleop.registry import DEFAULTS as SCHEME_DEFAULTS

if TYPE_CHECKING:
    from hydrohaptic.estimation.identification import Identification


FloatArray = NDArray[np.float64]

#: Simulated operator tasks (``--operator``).
OPERATORS: tuple[str, ...] = ("force-target", "reach", "press", "hands-off")

#: Options :func:`run_closed_loop` accepts besides the scheme's own gains.
LOOP_OPTIONS: dict[str, Any] = {
    "subject": "nominal",          # operator.SUBJECTS name
    "target_force": -1.0e4,        # N, f_e convention along the task axis (-: press down)
    "task_axis": 2,                # master/cabin axis of force-target and press (2: z)
    "press": 2.0e-3,               # m, handle target of the "press" operator (along -z)
    "reach_offset": (1.0, 0.0, 0.5),  # m, cabin frame, target of "reach" from the start
    "master_rate": 1000.0,         # Hz
    "controller_rate": 100.0,      # Hz (coordinated control + estimate + downlink)
    "uplink_rate": 1000.0,         # Hz, master -> machine messages
    "trace_rate": 100.0,           # Hz, samples kept for the summary's task metrics
    "jitter": 0.0,                 # s, extra delay uniform in [0, jitter], each message
    "loss": 0.0,                   # probability a message is lost
    "watchdog": 0.25,              # s without a command arriving -> valves neutral
    "K_servo": 1.5,                # 1/s, tip servo gain of position schemes
    "v_tip_max": 1.0,              # m/s
    "rows": None,                  # cabin rows commanded; default the scheme's axes
    "master_damping": 5.0,         # N s/m rendered by the maglev (all schemes)
    "master_stiffness": None,      # N/m; default the scheme's K_nom
    "estimator_cutoff": 20.0,      # Hz, low-pass of the force estimate
    "params": None,                # PARAMS.toml (hydrohaptic identify) or Identification:
                                   # the identified model's estimate (IdentifiedEstimator)
                                   # instead of the quasi-static one
    "tare": True,                  # zero the force estimate at the start (free air)
    "env_params": None,            # dict of EnvironmentSpec fields (K_e, B_e, m_l, ...)
    "q0": None,                    # initial joint angles, rad (default working pose)
    "window": 3.0,                 # s, windows of the oscillation metric
    "fast_kinematics": True,       # pinocchio backend for coordinated control (else numpy)
    "compiled": True,              # compiled machine side + cheap truth probe (else the
                                   # pinocchio/numpy path above and Plant.truth)
    "freeze_gc": True,             # gc.freeze() before the run: the collector skips the
                                   # objects that exist at the start (p99 of the 1 kHz step)
}


# ---------------------------------------------------------------------------------------
# rates
# ---------------------------------------------------------------------------------------


def n_ticks(period: float, base: float, name: str = "period") -> int:
    """Number of base ticks in ``period`` (s); refuses a period that is not an integer
    multiple of the base tick (relative tolerance 1e-6), as dm_control's
    ``compute_n_steps`` does.

    Raises
    ------
    ValueError
        Non-positive, non-finite, or not an integer multiple of ``base``.

    Examples
    --------
    >>> n_ticks(0.01, 0.001)
    10
    """
    if not (math.isfinite(period) and period > 0.0):
        raise ValueError(f"{name} must be a positive number of seconds, got {period!r}")
    ratio = period / base
    n = int(round(ratio))
    if n < 1 or abs(ratio - n) > 1e-6 * max(1.0, ratio):
        raise ValueError(f"{name} {period!r} s is not an integer multiple of the base tick "
                         f"{base!r} s (ratio {ratio:.6g}); refusing to start")
    return n


# ---------------------------------------------------------------------------------------
# link
# ---------------------------------------------------------------------------------------


@dataclass
class LinkStats:
    """Counts of one link direction."""

    sent: int = 0
    lost: int = 0
    delivered: int = 0
    stale: int = 0


class Link:
    """One direction of a network link, in simulated time (base ticks).

    A message sent at tick ``k`` arrives at ``k + delay + U(0, jitter)`` (rounded to
    ticks) unless lost (probability ``loss``). The receiver keeps only the newest message
    by send order: one overtaken by a later message (jitter reorders) is dropped as stale,
    as a UDP receiver with sequence numbers would do.

    Parameters
    ----------
    delay, jitter : float
        One-way delay and jitter bound, s.
    loss : float
        Loss probability, 0 <= loss < 1.
    dt : float
        Base tick, s.
    rng : random.Random
        Seeded source of jitter and loss.
    """

    def __init__(self, delay: float, jitter: float, loss: float, dt: float,
                 rng: random.Random) -> None:
        for name, v in (("delay", delay), ("jitter", jitter)):
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"link {name} must be finite and >= 0 s, got {v!r}")
        if not (0.0 <= loss < 1.0):
            raise ValueError(f"link loss must be in [0, 1), got {loss!r}")
        self.d_ticks = int(round(delay / dt))
        self.j_ticks = jitter / dt
        self.loss = float(loss)
        self.rng = rng
        self._heap: list[tuple[int, int, Any]] = []
        self._seq = 0
        self._last_seq = -1
        self.stats = LinkStats()

    def send(self, tick: int, payload: Any) -> None:
        """Send ``payload`` at base tick ``tick``."""
        self.stats.sent += 1
        seq = self._seq + 1
        self._seq = seq
        if self.loss > 0.0 and self.rng.random() < self.loss:
            self.stats.lost += 1
            return
        arrive = tick + self.d_ticks
        if self.j_ticks > 0.0:
            arrive += int(round(self.rng.random() * self.j_ticks))
        heappush(self._heap, (arrive, seq, payload))

    def receive(self, tick: int) -> Any | None:
        """The newest payload arrived by ``tick`` and not delivered before, else None."""
        heap = self._heap
        if not heap or heap[0][0] > tick:
            return None
        out = None
        while heap and heap[0][0] <= tick:
            _, seq, payload = heappop(heap)
            if seq > self._last_seq:
                if out is not None:
                    self.stats.stale += 1
                self._last_seq = seq
                out = payload
            else:
                self.stats.stale += 1
        if out is not None:
            self.stats.delivered += 1
        return out


# ---------------------------------------------------------------------------------------
# endpoint force from pressures (interim estimator)
# ---------------------------------------------------------------------------------------


class FastKinematics:
    """Tool point, tool Jacobian and gravity torque through pinocchio (about 1-3 us a call
    against 50-1200 us for the numpy reference in :mod:`hydrohaptic.kinematics` and
    :mod:`hydrohaptic.dynamics`), built from the machine's own URDF export.

    At construction it is checked against :meth:`Machine.forward_kinematics`,
    :meth:`Machine.jacobian` and :meth:`Machine.gravity_torque` at ``q_check`` (and at
    the zero pose); a mismatch above 1e-6 relative raises ``ValueError``.
    """

    def __init__(self, machine: Machine, q_check: FloatArray | None = None) -> None:
        import pinocchio as pin

        self._pin = pin
        self.machine = machine
        model = pin.buildModelFromXML(machine.to_urdf())
        model.gravity.linear = np.array([0.0, 0.0, -G_EARTH])
        tool = machine.spec.tool.link
        jid = model.getJointId(machine.joint_names[-1])
        for name in machine.joint_names:
            if name == tool:
                jid = model.getJointId(name)
        # tool placement in its parent joint frame, from the machine's own kinematics
        q0 = np.zeros(machine.n)
        data = model.createData()
        pin.forwardKinematics(model, data, q0)
        R_t, p_t = machine.link_frames(q0)["tool"]
        oMt = pin.SE3(np.asarray(R_t, dtype=float), np.asarray(p_t, dtype=float))
        placement = data.oMi[jid].inverse() * oMt
        self.fid = model.addFrame(pin.Frame("hh_tool_point", jid, 0, placement,
                                            pin.FrameType.OP_FRAME))
        self.model = model
        self.data = model.createData()
        self.first_jid = 1
        for q in (q0, q0 if q_check is None else np.asarray(q_check, dtype=float)):
            self._check(q)

    def _check(self, q: FloatArray) -> None:
        m = self.machine
        from hydrohaptic.kinematics import joint_poses

        tip = self.tip(q)
        pairs = ((tip, m.forward_kinematics(q), "tool position"),
                 (self.cabin_rotation(q), joint_poses(m.chain, q)[0][0], "cabin frame"),
                 (self.jacobian(q), m.jacobian(q), "tool Jacobian"),
                 (self.gravity(q), m.gravity_torque(q), "gravity torque"))
        for a, b, what in pairs:
            scale = max(1.0, float(np.max(np.abs(b))))
            if float(np.max(np.abs(a - b))) > 1e-6 * scale:
                raise ValueError(f"pinocchio {what} of {m.name} disagrees with the machine "
                                 f"model: {a.tolist()} vs {b.tolist()}")

    def tip(self, q: FloatArray) -> FloatArray:
        """Tool point, base frame, m."""
        pin = self._pin
        pin.framesForwardKinematics(self.model, self.data, q)
        return np.array(self.data.oMf[self.fid].translation)

    def jacobian(self, q: FloatArray) -> FloatArray:
        """Linear tool-point Jacobian, base frame, (3, n)."""
        pin = self._pin
        J = pin.computeFrameJacobian(self.model, self.data, q, self.fid,
                                     pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        return np.array(J[:3])

    def gravity(self, q: FloatArray) -> FloatArray:
        """g(q), N m."""
        return np.array(self._pin.computeGeneralizedGravity(self.model, self.data, q))

    def cabin_rotation(self, q: FloatArray) -> FloatArray:
        """Rotation of the cabin frame C in the base frame: the first joint's frame (the
        swing), as :func:`hydrohaptic.kinematics.tip_velocity_to_joint_rates` takes it.
        Valid after :meth:`tip` at the same ``q``."""
        return np.array(self.data.oMi[self.first_jid].rotation)

    def tip_cabin(self, q: FloatArray) -> list[float]:
        """Tool point in the cabin frame, m."""
        p = self.tip(q)
        pc = self.cabin_rotation(q).T @ p
        return [float(pc[0]), float(pc[1]), float(pc[2])]

    def tip_velocity_to_joint_rates(
        self, q: FloatArray, v_tip: FloatArray, *, frame: str = "cabin",
        rows: tuple[int, ...] | None = None, w_threshold: float = 0.5,
        lambda_max: float = 0.5, limit_margin: float = 0.0,
    ) -> Any:
        """:func:`hydrohaptic.kinematics.tip_velocity_to_joint_rates` (same arguments, same
        :class:`~hydrohaptic.kinematics.RateMapping`) on the pinocchio Jacobian: the damped
        inverse of the commanded rows, joints driven into a limit held and the rest
        re-solved. ``tests/test_closedloop.py`` checks it against the reference."""
        from hydrohaptic.kinematics import RateMapping, damped_pseudo_inverse, manipulability

        chain = self.machine.chain
        rows = rows if rows is not None else (0, 1, 2)
        v = np.asarray(v_tip, dtype=float)
        if v.shape != (len(rows),) or not np.all(np.isfinite(v)):
            raise ValueError(f"v_tip must be {len(rows)} finite values, got {v.tolist()}")
        J = self.jacobian(q)
        if frame == "cabin":
            self.tip(q)
            J = self.cabin_rotation(q).T @ J
        elif frame != "base":
            raise ValueError(f"frame must be 'cabin' or 'base', got {frame!r}")
        J_rows = J[list(rows)]
        w = manipulability(J_rows)
        lam = lambda_max * (1.0 - w / w_threshold) ** 2 if w < w_threshold else 0.0
        n = self.machine.n
        active = np.ones(n, dtype=bool)
        limited: list[str] = []
        qd = np.zeros(n)
        for _ in range(n):
            qd = np.zeros(n)
            qd[active] = damped_pseudo_inverse(J_rows[:, active], lam) @ v
            bad = ((q <= chain.lower + limit_margin) & (qd < 0.0)) | (
                (q >= chain.upper - limit_margin) & (qd > 0.0))
            if not bad.any():
                break
            active &= ~bad
            limited.extend(chain.joint_names[i] for i in np.flatnonzero(bad))
            if not active.any():
                qd = np.zeros(n)
                break
        return RateMapping(qd=qd, manipulability=w, damping=lam, limited=tuple(limited))

    def cylinder_rates(self, q: FloatArray, qd: FloatArray) -> dict[str, float]:
        """dl/dt of every cylinder (m/s), as :meth:`Machine.cylinder_rates`, with the
        tabulated moment arms of :func:`actuators`."""
        act = actuators(self.machine)
        arms = act.moment_arms(np.asarray(q, dtype=float))
        return {name: float(arms[i]) * float(qd[int(act.joint_index[i])])
                for i, name in enumerate(act.names) if not act.is_motor[i]}


#: Standard gravity, m/s^2 (the machine model's).
G_EARTH = 9.80665


_ACTUATORS: dict[str, Any] = {}


def actuators(machine: Machine) -> Any:
    """:class:`hydrohaptic.estimation.endpoint.Actuators` of ``machine``, cached by name
    (building the moment-arm tables takes about half a second)."""
    from hydrohaptic.estimation.endpoint import Actuators

    act = _ACTUATORS.get(machine.name)
    if act is None:
        act = Actuators.from_machine(machine)
        _ACTUATORS[machine.name] = act
    return act


def _gravity_into(pi: FloatArray, gravity_B: FloatArray, R_B: FloatArray, p_B: FloatArray,
                  axis: FloatArray, g: FloatArray) -> None:
    """g(q) (N m) of a serial chain from the joint frames of
    :func:`~hydrohaptic.kinematics.pose_jacobian_into`: ``g_j = -z_j . ((sum_{i>=j} m_i
    c_i - m_{>=j} p_j) x g_B)``, with ``m_i c_i = m_i p_i + R_i h_i`` (``pi[i, 0]`` the mass,
    ``pi[i, 1:4]`` the first moment in the joint frame)."""
    n = g.shape[0]
    M = 0.0
    hx = hy = hz = 0.0
    for j in range(n - 1, -1, -1):
        m = pi[j, 0]
        R = R_B[j]
        M += m
        hx += m * p_B[j, 0] + R[0, 0] * pi[j, 1] + R[0, 1] * pi[j, 2] + R[0, 2] * pi[j, 3]
        hy += m * p_B[j, 1] + R[1, 0] * pi[j, 1] + R[1, 1] * pi[j, 2] + R[1, 2] * pi[j, 3]
        hz += m * p_B[j, 2] + R[2, 0] * pi[j, 1] + R[2, 1] * pi[j, 2] + R[2, 2] * pi[j, 3]
        rx = hx - M * p_B[j, 0]
        ry = hy - M * p_B[j, 1]
        rz = hz - M * p_B[j, 2]
        mx = ry * gravity_B[2] - rz * gravity_B[1]
        my = rz * gravity_B[0] - rx * gravity_B[2]
        mz = rx * gravity_B[1] - ry * gravity_B[0]
        ax = axis[j]
        zx = R[0, 0] * ax[0] + R[0, 1] * ax[1] + R[0, 2] * ax[2]
        zy = R[1, 0] * ax[0] + R[1, 1] * ax[1] + R[1, 2] * ax[2]
        zz = R[2, 0] * ax[0] + R[2, 1] * ax[1] + R[2, 2] * ax[2]
        g[j] = -(zx * mx + zy * my + zz * mz)


_gravity = _jit(_gravity_into)


def _estimate_into(R_origin: FloatArray, p_origin: FloatArray, axis: FloatArray,
                   tool_index: int, p_tool: FloatArray, pi: FloatArray, gravity_B: FloatArray,
                   q: FloatArray, p_head: FloatArray, p_rod: FloatArray,
                   order: NDArray[np.int64], joint_index: NDArray[np.int64],
                   area_head: FloatArray, area_rod: FloatArray, q_grid: FloatArray,
                   arm_grid: FloatArray, R_B: FloatArray, p_B: FloatArray, tip: FloatArray,
                   J: FloatArray, g: FloatArray, tau: FloatArray, A: FloatArray,
                   f: FloatArray, tip_C: FloatArray) -> int:
    """:meth:`QuasiStaticEstimator.raw_reference` in one pass: joint torques from the
    pressures through the tabulated arms, ``tau_ext = g(q) - tau_act``, ``J^T F = tau_ext``
    by least squares (Householder QR of the (n, 3) system), ``f = -R_C^T F`` (cabin, N);
    also the tool point in the cabin frame (``tip_C``, m). Returns 0, or -1 where the
    system is rank deficient (the caller falls back to the SVD solve)."""
    n = q.shape[0]
    pose_jacobian(R_origin, p_origin, axis, tool_index, p_tool, q, R_B, p_B, tip, J)
    _gravity(pi, gravity_B, R_B, p_B, axis, g)
    for j in range(n):
        tau[j] = 0.0
    for i in range(order.shape[0]):
        o = order[i]
        F = p_head[o] * area_head[i] - p_rod[o] * area_rod[i]
        j = joint_index[i]
        tau[j] += F * interp(q[j], q_grid[i], arm_grid[i])
    for j in range(n):
        A[j, 0] = J[0, j]
        A[j, 1] = J[1, j]
        A[j, 2] = J[2, j]
        A[j, 3] = g[j] - tau[j]
    for c in range(3):
        nrm = 0.0
        for r in range(c, n):
            nrm += A[r, c] * A[r, c]
        nrm = math.sqrt(nrm)
        if nrm == 0.0:
            return -1
        alpha = -nrm if A[c, c] > 0.0 else nrm
        # Householder vector v = A[c:, c] - alpha e_1, kept in place of A[c:, c]
        A[c, c] -= alpha
        vv = 0.0
        for r in range(c, n):
            vv += A[r, c] * A[r, c]
        for cc in range(c + 1, 4):
            dot = 0.0
            for r in range(c, n):
                dot += A[r, c] * A[r, cc]
            fac = 2.0 * dot / vv
            for r in range(c, n):
                A[r, cc] -= fac * A[r, c]
        A[c, c] = alpha
    if abs(A[2, 2]) <= 1e-10 * max(abs(A[0, 0]), abs(A[1, 1]), abs(A[2, 2])):
        return -1
    F2 = A[2, 3] / A[2, 2]
    F1 = (A[1, 3] - A[1, 2] * F2) / A[1, 1]
    F0 = (A[0, 3] - A[0, 1] * F1 - A[0, 2] * F2) / A[0, 0]
    R = R_B[0]
    for r in range(3):
        f[r] = -(R[0, r] * F0 + R[1, r] * F1 + R[2, r] * F2)
        tip_C[r] = R[0, r] * tip[0] + R[1, r] * tip[1] + R[2, r] * tip[2]
    return 0


_estimate = _jit(_estimate_into)


class FastPose:
    """Compiled pose of a machine (:func:`hydrohaptic.kinematics.pose_jacobian_into`):
    tool point and cabin frame without allocation, for the loop's 100 Hz bookkeeping.

    Equal to :meth:`FastKinematics.tip_cabin` and the cabin rotation of the pinocchio
    model to rounding (tested).
    """

    def __init__(self, machine: Machine) -> None:
        self.R_origin, self.p_origin, self.axis, self.p_tool = chain_arrays(machine.chain)
        self.tool_index = int(machine.chain.tool_index)
        n = machine.n
        self.R_B = np.zeros((n, 3, 3))
        self.p_B = np.zeros((n, 3))
        self.tip = np.zeros(3)
        self.J = np.zeros((3, n))

    def update(self, q: FloatArray) -> None:
        """Compute the frames at ``q`` (rad)."""
        pose_jacobian(self.R_origin, self.p_origin, self.axis, self.tool_index, self.p_tool,
                      q, self.R_B, self.p_B, self.tip, self.J)

    def tip_cabin(self, q: FloatArray) -> list[float]:
        """Tool point in the cabin frame, m."""
        self.update(q)
        return self._rotate_T(self.tip.tolist(), 1.0)

    def to_cabin(self, v_B: FloatArray, q: FloatArray, sign: float = 1.0) -> list[float]:
        """``sign R_C^T v_B``: a base-frame vector in the cabin frame at ``q``."""
        self.update(q)
        return self._rotate_T([float(v_B[0]), float(v_B[1]), float(v_B[2])], sign)

    def _rotate_T(self, v: list[float], sign: float) -> list[float]:
        """``sign R_C^T v`` with the cabin rotation of the last :meth:`update`, in Python
        floats (the same operations, in the same order, as on numpy scalars)."""
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self.R_B[0].tolist()
        v0, v1, v2 = v
        return [sign * (r00 * v0 + r10 * v1 + r20 * v2),
                sign * (r01 * v0 + r11 * v1 + r21 * v2),
                sign * (r02 * v0 + r12 * v1 + r22 * v2)]


class TruthProbe:
    """The truth channel's endpoint force for the trace (simulated runs only), cheaply:
    :meth:`Plant.endpoint_truth` (no joint torques, no net cylinder forces), which gives
    what :meth:`Plant.truth` gives for ``F_end_B``, ``q`` and ``in_contact`` (tested equal).
    """

    def __init__(self, plant: Plant) -> None:
        self.plant = plant

    def endpoint(self) -> tuple[FloatArray, FloatArray, bool]:
        """``(F_end_B, q, in_contact)`` as :meth:`Plant.truth` gives them (N, rad)."""
        return self.plant.endpoint_truth()


class QuasiStaticEstimator:
    """Endpoint force from cylinder pressures, quasi-static (seed 000 section 4.1.1).

    The chain of :mod:`hydrohaptic.estimation.endpoint` with the paper's quasi-static model
    (``dynamics = g(q)``, friction and inertia neglected), sample by sample:

    1. actuator forces and joint torques from the *measured* pressures and angles
       (:func:`~hydrohaptic.estimation.endpoint.joint_torque_from_pressures`, tabulated
       moment arms);
    2. ``tau_ext = g(q) - tau_act`` (:func:`~hydrohaptic.estimation.endpoint.external_torque`)
       with ``g`` the rigid-body model's gravity torque (never the simulator's);
    3. ``F_end_B`` by least squares at the tool point, ``J^T F = tau_ext`` (what
       :func:`~hydrohaptic.estimation.endpoint.endpoint_force` does with
       ``method="point"``, here on the pinocchio Jacobian);
    4. ``f_e = -F_end_B`` turned into the cabin frame (the force the machine applies on
       the environment), a first-order low-pass of cut-off ``f_c`` (Hz) and an optional
       tare (the offset at :meth:`tare`, taken in free air at rest).

    It is wrong while the arm accelerates and by the seal friction in motion (seed 000
    found 1-2 kN on its loader); the truth channel is never read.

    Parameters
    ----------
    machine : Machine
    valve_names : sequence of str
        The plant's valve order (pressure vectors are in this order).
    dt : float
        Sample period, s.
    f_c : float
        Low-pass cut-off, Hz (``inf``: none).
    kin : FastKinematics, optional
    compiled : bool
        :meth:`raw` by the compiled one-pass kernel (``_estimate_into``: the same
        equations, QR instead of SVD for the least squares; equal to
        :meth:`raw_reference` to 1e-9, tested) instead of :meth:`raw_reference`.
    """

    def __init__(self, machine: Machine, valve_names: Sequence[str], dt: float,
                 f_c: float = 20.0, kin: FastKinematics | None = None,
                 compiled: bool = True) -> None:
        from hydrohaptic.estimation import endpoint

        self._ep = endpoint
        self.machine = machine
        self.kin = FastKinematics(machine) if kin is None else kin
        self.act = actuators(machine)
        names = tuple(valve_names)
        if set(names) != set(self.act.names):
            raise ValueError(f"valves {names} do not match the actuators {self.act.names}")
        self._order = [names.index(a) for a in self.act.names]
        self.alpha = 1.0 if math.isinf(f_c) else 1.0 - math.exp(-2.0 * math.pi * f_c * dt)
        self.offset = [0.0, 0.0, 0.0]
        self.f = [0.0, 0.0, 0.0]
        self._started = False
        self.compiled = bool(compiled)
        act = self.act
        ch = machine.chain
        self._k_chain = (*chain_arrays(ch)[:3], int(ch.tool_index), chain_arrays(ch)[3],
                         np.ascontiguousarray(ch.pi, dtype=float),
                         np.ascontiguousarray(ch.gravity_B, dtype=float))
        self._k_act = (np.array(self._order, dtype=np.int64),
                       np.asarray(act.joint_index, dtype=np.int64),
                       np.ascontiguousarray(act.area_head, dtype=float),
                       np.ascontiguousarray(act.area_rod, dtype=float),
                       np.ascontiguousarray(act.q_grid, dtype=float),
                       np.ascontiguousarray(act.arm_grid, dtype=float))
        n = machine.n
        self._k_work = (np.zeros((n, 3, 3)), np.zeros((n, 3)), np.zeros(3), np.zeros((3, n)),
                        np.zeros(n), np.zeros(n), np.zeros((max(n, 3), 4)))
        self._f_raw = np.zeros(3)
        #: Tool point in the cabin frame at the last compiled :meth:`raw`, m.
        self.tip_C = np.zeros(3)
        #: Calls of :meth:`raw` answered by :meth:`raw_reference` (rank-deficient system).
        self.fallbacks = 0

    def raw(self, q: FloatArray, p_head: FloatArray, p_rod: FloatArray) -> list[float]:
        """Unfiltered, untared f_e (cabin x, y, z; N)."""
        if not self.compiled or q.shape[0] < 3:
            return self.raw_reference(q, p_head, p_rod)
        f = self._f_raw
        if _estimate(*self._k_chain, q, p_head, p_rod, *self._k_act, *self._k_work, f,
                     self.tip_C) != 0:
            self.fallbacks += 1
            return self.raw_reference(q, p_head, p_rod)
        return [float(f[0]), float(f[1]), float(f[2])]

    def raw_reference(self, q: FloatArray, p_head: FloatArray, p_rod: FloatArray
                      ) -> list[float]:
        """Unfiltered, untared f_e (cabin x, y, z; N) through
        :mod:`hydrohaptic.estimation.endpoint` and the pinocchio model."""
        ep, kin, order = self._ep, self.kin, self._order
        tau_act = ep.joint_torque_from_pressures(self.act, q, p_head[order], p_rod[order],
                                                 self.machine.n)
        tau_ext = ep.external_torque(kin.gravity(q), tau_act)
        # endpoint_force(machine, q, tau_ext, method="point") solves J^T F = tau_ext by
        # least squares on the numpy Jacobian (~150 us); the same solve on the pinocchio
        # Jacobian costs ~10 us (tests check they agree)
        F_B = np.linalg.lstsq(kin.jacobian(q).T, np.ravel(tau_ext), rcond=1e-10)[0]
        kin.tip(q)
        f = -(kin.cabin_rotation(q).T @ F_B)
        return [float(f[0]), float(f[1]), float(f[2])]

    def tare(self, q: FloatArray, p_head: FloatArray, p_rod: FloatArray) -> None:
        """Take the current raw estimate as zero (the arm in free air, at rest)."""
        self.offset = self.raw(q, p_head, p_rod)
        self.f = [0.0, 0.0, 0.0]
        self._started = True

    def update(self, q: FloatArray, p_head: FloatArray, p_rod: FloatArray) -> list[float]:
        """New sample; returns the filtered estimate (cabin frame, N)."""
        r = self.raw(q, p_head, p_rod)
        off, f, a = self.offset, self.f, self.alpha
        if not self._started:
            for k in range(3):
                f[k] = r[k] - off[k]
            self._started = True
        else:
            for k in range(3):
                f[k] += a * (r[k] - off[k] - f[k])
        return f


class IdentifiedEstimator:
    """The closed loop's endpoint-force estimate from an identified model: the machine
    station's :class:`~hydrohaptic.runtime.force_source.IdentifiedForce` (causal rates,
    actuator forces low-passed like the angles, friction-weighted point solve, zeros at an
    end stop) behind :class:`QuasiStaticEstimator`'s interface (``update``, ``tare``,
    ``act``), answering f_e in the cabin frame. The quasi-static options
    ``estimator_cutoff`` and ``compiled`` do not apply to it.

    Parameters
    ----------
    machine : Machine
    valve_names : sequence of str
        The plant's valve order.
    dt : float
        Sample period, s (the controller's).
    ident : Identification
        Checked against the machine and valves (ValueError naming what does not fit).
    kin : FastKinematics
        For the cabin rotation.
    tare : bool
        Tare at :meth:`tare` (else the identified offsets ``F_0`` are used).
    on_event : callable(kind, detail), optional
        The source's events (``force_tare``, ``tare_failed``, ``end_stop``, ...).
    """

    #: Calls of the same sample that make the tare at :meth:`tare` (the arm at rest).
    TARE_CALLS = 21

    def __init__(self, machine: Machine, valve_names: Sequence[str], dt: float,
                 ident: Identification, kin: FastKinematics, tare: bool = True,
                 on_event: Callable[[str, str], None] | None = None) -> None:
        from hydrohaptic.runtime.force_source import IdentifiedForce

        self.act = actuators(machine)
        self.kin = kin
        tare_s = (self.TARE_CALLS - 1) * dt if tare else 0.0
        self.source = IdentifiedForce(machine, valve_names, ident, tare_s, dt=dt,
                                      on_event=on_event)
        self.f = [0.0, 0.0, 0.0]

    def tare(self, q: FloatArray, p_head: FloatArray, p_rod: FloatArray) -> None:
        """Tare on the current sample (the arm in free air, at rest): the source's tare
        window filled with it, which also settles the rate filter at rest. Only the
        first call tares (the source's window is once a session).

        Parameters
        ----------
        q : (n,) array
            Joint angles, rad.
        p_head, p_rod : (n_valves,) arrays
            Chamber pressures in valve order, Pa.
        """
        src = self.source
        while not src.tare_done and src.calls < self.TARE_CALLS + 1:
            src.update(q, p_head, p_rod)

    def update(self, q: FloatArray, p_head: FloatArray, p_rod: FloatArray) -> list[float]:
        """New sample; returns f_e = ``-F_end_B`` in the cabin frame, N (the estimator's
        own list, valid until the next call: copy it to keep it).

        Parameters
        ----------
        q : (n,) array
            Joint angles, rad.
        p_head, p_rod : (n_valves,) arrays
            Chamber pressures in valve order, Pa.
        """
        F = self.source.update(q, p_head, p_rod)
        kin = self.kin
        kin.tip(q)  # the cabin rotation is the one of the last forward kinematics
        R = kin.cabin_rotation(q)
        f = self.f
        for k in range(3):
            f[k] = -(R[0, k] * F[0] + R[1, k] * F[1] + R[2, k] * F[2])
        return f


# ---------------------------------------------------------------------------------------
# operators
# ---------------------------------------------------------------------------------------


class HeldOperator:
    """A passive hand held at a constant intended handle position (seed 000's 1-D model:
    ``x_des`` a step at t = 0). ``press`` and ``hands-off`` are this with x_des != 0 / 0.
    """

    def __init__(self, hand: PassiveHand, x_des: Sequence[float]) -> None:
        self.hand = hand
        self.x_des = [float(v) for v in x_des]
        self._intent = Intent(list(self.x_des), [0.0] * len(self.x_des), None, True, False)
        self.done = False
        self.rejected = 0

    def step(self, obs: Observation) -> Intent:
        """Always the same intent."""
        return self._intent

    def update(self, obs: Observation) -> Intent:
        """As :meth:`step` (the intent is the operator's own already)."""
        return self._intent


def _channel(scheme_name: str, p: dict[str, Any]) -> tuple[str, float, float]:
    """Force-target channel, true cue-to-force gain and cue at zero force for a scheme."""
    fb = scheme_name.split("-", 1)[1]
    if fb == "stiffness":
        return "stiffness", 1.0 / p["K_r"], p["K_nom"]
    if fb in ("force", "impedance"):
        return "force", 1.0 / p["K_for"], 0.0
    if fb == "derivative":
        # the filter's high-frequency gain: it conveys force *changes* only
        return "force", p["tau_d"] / p["K_for_d"], 0.0
    return "display", 1.0, 0.0


# ---------------------------------------------------------------------------------------
# the loop
# ---------------------------------------------------------------------------------------


@dataclass
class Trace:
    """Samples kept at ``trace_rate`` (lists of floats; vectors are cabin x/y/z or master
    axes). ``f_true`` is the truth f_e (simulated runs only, never fed back)."""

    t: list[float] = field(default_factory=list)
    x_m: list[list[float]] = field(default_factory=list)
    x_des: list[list[float]] = field(default_factory=list)
    f_fb: list[list[float]] = field(default_factory=list)
    stiffness: list[list[float]] = field(default_factory=list)
    f_est: list[list[float]] = field(default_factory=list)
    f_true: list[list[float]] = field(default_factory=list)
    p_tip: list[list[float]] = field(default_factory=list)
    u: list[list[float]] = field(default_factory=list)
    in_contact: list[bool] = field(default_factory=list)

    def array(self, name: str) -> FloatArray:
        """A field as a numpy array."""
        return np.asarray(getattr(self, name), dtype=float)


class ClosedLoop:
    """The assembled loop; :meth:`run` steps it, :meth:`summary` reports.

    Parameters are those of :func:`run_closed_loop`.
    """

    def __init__(
        self,
        machine: Machine,
        *,
        scheme: str,
        operator: str = "force-target",
        env: str | EnvironmentSpec = "none",
        delay: float = 0.0,
        seed: int = 0,
        **options: Any,
    ) -> None:
        if scheme not in SCHEME_NAMES:
            # make_scheme accepts any COMMAND-FEEDBACK pair; insist on a valid one
            try:
                make_scheme(scheme)
            except ValueError as exc:
                raise ValueError(f"unknown scheme {scheme!r}; named schemes: "
                                 f"{', '.join(SCHEME_NAMES)}") from exc
        if operator not in OPERATORS:
            raise ValueError(f"unknown operator {operator!r}; known: {', '.join(OPERATORS)}")
        if not (math.isfinite(delay) and delay >= 0.0):
            raise ValueError(f"delay must be finite and >= 0 s, got {delay!r}")
        loop_opts = {k: options.pop(k) for k in list(options) if k in LOOP_OPTIONS}
        unknown = set(options) - set(SCHEME_DEFAULTS)
        if unknown:
            raise ValueError(f"unknown option(s) {sorted(unknown)}; loop options: "
                             f"{sorted(LOOP_OPTIONS)}; scheme gains: {sorted(SCHEME_DEFAULTS)}")
        o = {**LOOP_OPTIONS, **loop_opts}
        self.options = o
        self.scheme_params = {**SCHEME_DEFAULTS, **options}
        self.scheme_name = scheme
        self.operator_name = operator
        self.delay = float(delay)
        self.seed = int(seed)
        self.machine = machine

        if isinstance(env, str) and o["env_params"]:
            env = EnvironmentSpec(name=env, **o["env_params"])
        self.plant = Plant(machine, env=env)
        dt = self.plant.dt
        self.dt = dt
        self.n_master = n_ticks(1.0 / o["master_rate"], dt, "master period")
        if self.n_master != 1:
            raise ValueError("the master, hand and operator run on every base tick "
                             f"(master_rate = 1/dt = {1.0 / dt:g} Hz), got "
                             f"{o['master_rate']!r} Hz")
        self.n_ctrl = n_ticks(1.0 / o["controller_rate"], dt, "controller period")
        self.n_up = n_ticks(1.0 / o["uplink_rate"], dt, "uplink period")
        self.n_trace = n_ticks(1.0 / o["trace_rate"], dt, "trace period")
        if not (math.isfinite(o["watchdog"]) and o["watchdog"] > 0.0):
            raise ValueError(f"watchdog must be > 0 s, got {o['watchdog']!r}")

        # master side
        self.scheme = make_scheme(scheme, rate_hz=1.0 / dt, **options)
        p = self.scheme_params
        k_master = o["master_stiffness"] if o["master_stiffness"] is not None else p["K_nom"]
        self.master = MaglevMaster(dof=3, damping=o["master_damping"], stiffness=k_master,
                                   rate_hz=1.0 / dt)
        if self.scheme.feedback.sets_impedance:
            out = self.scheme.neutral()
            self.master.set_impedance(
                mass=max(out.mass or 0.0, self.master.mass_min[0]),
                damping=out.damping, stiffness=out.stiffness)
        self.state = self.master.initial_state()
        rows = tuple(o["rows"]) if o["rows"] is not None else self.scheme.axes.rows
        self.rows = rows
        # the inverse flow model knows the valves' spool overlap (the plant's figure)
        overlap = float(machine.spec.hydraulics.spool_overlap)
        valves = {k: dataclasses.replace(v, u_deadband=overlap)
                  for k, v in default_valves(machine).items()}
        self.kin = FastKinematics(machine, working_pose(machine))
        self.controller = CoordinatedController(
            machine, valves, rows=rows, v_tip_max=o["v_tip_max"],
            kinematics=self.kin if o["fast_kinematics"] else None)
        self.loop_events: list[tuple[float, str, str]] = []
        self.estimator: QuasiStaticEstimator | IdentifiedEstimator
        if o["params"] is not None:
            from hydrohaptic.estimation.cli import read_params

            ident = (read_params(Path(o["params"])) if isinstance(o["params"], str | Path)
                     else o["params"])
            self.estimator = IdentifiedEstimator(
                machine, self.plant.valve_names, dt * self.n_ctrl, ident, self.kin,
                tare=bool(o["tare"]),
                on_event=lambda kind, detail: self.loop_events.append((0.0, kind, detail)))
        else:
            self.estimator = QuasiStaticEstimator(machine, self.plant.valve_names,
                                                  dt * self.n_ctrl, o["estimator_cutoff"],
                                                  self.kin, compiled=bool(o["compiled"]))
        self.compiled = bool(o["compiled"])
        self.fast_controller = FastCoordinated(self.controller, self.plant.valve_names,
                                               self.estimator.act)
        self.pose = FastPose(machine)
        self.truth_probe = TruthProbe(self.plant)
        rng = random.Random(f"link:{seed}")
        self.uplink = Link(delay, o["jitter"], o["loss"], dt, rng)
        self.downlink = Link(delay, o["jitter"], o["loss"], dt, rng)
        self.meas = self.plant.reset(seed=seed, q=None if o["q0"] is None
                                     else np.asarray(o["q0"], dtype=float))
        self.p0_C = self._tip_cabin(self.meas.q)
        if o["tare"]:
            self.estimator.tare(self.meas.q, self.meas.p_head, self.meas.p_rod)
        self._make_operator()
        self.trace = Trace()
        self.done_at: float | None = None
        self.f_true_at_stop: list[float] | None = None
        self.f_est_at_stop: list[float] | None = None
        self.tick = 0
        self.wall_time = 0.0
        self.master_ns: list[int] = []
        self.controller_ns: list[int] = []

    # ---------------------------------------------------------------- construction

    @property
    def estimator_name(self) -> str:
        """What feeds the endpoint force back (logs and summaries)."""
        if isinstance(self.estimator, IdentifiedEstimator):
            return (f"identified {self.estimator.source.ident.model} model "
                    "(IdentifiedEstimator)")
        return "interim quasi-static from pressures (QuasiStaticEstimator)"

    def _options_json(self) -> dict[str, Any]:
        """The options for a log's metadata: ``params`` as the PARAMS.toml text (a path
        or an Identification alike), so that the log reproduces the run."""
        o = dict(self.options)
        if o.get("params") is not None and isinstance(self.estimator, IdentifiedEstimator):
            from hydrohaptic.estimation.cli import params_toml

            o["params"] = params_toml(self.estimator.source.ident)
        return o

    def _make_operator(self) -> None:
        o, p = self.options, self.scheme_params
        subj = subject(o["subject"])
        axis = int(o["task_axis"])
        if axis not in (0, 1, 2):
            raise ValueError(f"task_axis must be 0, 1 or 2, got {axis!r}")
        x_max = 0.8 * self.master.limits[0].upper
        self.op: ForceTargetOperator | ReachOperator | HeldOperator
        name = self.operator_name
        if name == "force-target":
            channel, gain, cue0 = _channel(self.scheme_name, p)
            op = ForceTargetOperator(subj, channel, gain, cue_zero=cue0, axis=axis, n_axes=3,
                                     x_max=x_max, integrate=self.scheme.mode == "position",
                                     timeout=math.inf, seed=self.seed, dt=self.dt)
            op.begin_trial(float(o["target_force"]))
            self.op = op
        elif name == "reach":
            off = [float(v) for v in o["reach_offset"]]
            target = [a + b for a, b in zip(self.p0_C, off, strict=True)]
            self.op = ReachOperator(subj, target, self.scheme.axes.axes,
                                    mode=self.scheme.mode, K_pos=p["K_pos"], x_max=x_max,
                                    seed=self.seed, dt=self.dt)
        else:
            x_des = [0.0, 0.0, 0.0]
            if name == "press":
                x_des[axis] = -float(o["press"])
            self.op = HeldOperator(subj.hand, x_des)
        self.hand = self.op.hand

    def _tip_cabin(self, q: FloatArray) -> list[float]:
        """Tool point in the cabin frame (turned with the swing joint), m."""
        if self.compiled:
            return self.pose.tip_cabin(q)
        return self.kin.tip_cabin(q)

    def _f_true_C(self, F_end_B: FloatArray, q: FloatArray) -> list[float]:
        """Truth f_e (the machine's force on the environment) in the cabin frame, N."""
        if self.compiled:
            return self.pose.to_cabin(F_end_B, q, -1.0)
        self.kin.tip(q)
        f = -(self.kin.cabin_rotation(q).T @ F_end_B)
        return [float(f[0]), float(f[1]), float(f[2])]

    # ---------------------------------------------------------------- run

    def run(self, duration: float, *, log_path: str | Path | None = None,
            log_rate: float = 200.0,
            progress: Callable[[float], None] | None = None,
            timing: bool = False) -> ClosedLoop:
        """Step the loop for ``duration`` s (simulated); returns self.

        With ``timing`` the wall time of every master-side step (link receive, operator,
        scheme, hand, master, link send) is appended to :attr:`master_ns` and that of every
        machine-side controller call (estimate + coordinated control) to
        :attr:`controller_ns` (ns), for ``bench/loop.py``.
        """
        if not (math.isfinite(duration) and duration > 0.0):
            raise ValueError(f"duration must be a positive number of seconds, got "
                             f"{duration!r}")
        if not (math.isfinite(log_rate) and log_rate > 0.0):
            raise ValueError(f"log_rate must be > 0 Hz, got {log_rate!r}")
        n_log = n_ticks(1.0 / log_rate, self.dt, "log period")
        steps = int(round(duration / self.dt))
        from hydrohaptic.sim.run import RateEstimator, log_plant_sample

        log = None
        if log_path is not None:
            from hydrohaptic.datalog import LogWriter
            from hydrohaptic.sim.run import run_metadata

            log = LogWriter(log_path, run_metadata(
                self.plant, scheme=self.scheme_name, operator=self.operator_name,
                delay=self.delay, seed=self.seed, duration=duration, log_rate=log_rate,
                scheme_params={k: (v if not hasattr(v, "__dataclass_fields__") else vars(v))
                               for k, v in self.scheme_params.items()},
                options=self._options_json(), estimator=self.estimator_name))
        rate_est = RateEstimator(self.machine.n, self.dt * self.n_ctrl)

        plant, scheme, master, state, op, hand = (self.plant, self.scheme, self.master,
                                                  self.state, self.op, self.hand)
        uplink, downlink, ctl, est = self.uplink, self.downlink, self.controller, self.estimator
        n_ctrl, n_up, n_trace = self.n_ctrl, self.n_up, self.n_trace
        names = plant.valve_names
        u = np.zeros(plant.n_valves)
        m_h = hand.m_h
        axes = scheme.axes
        rate_mode = scheme.mode == "rate"
        watchdog_ticks = int(round(self.options["watchdog"] / self.dt))
        K_servo, v_max = float(self.options["K_servo"]), float(self.options["v_tip_max"])
        p0 = self.p0_C
        f_e_C = [0.0, 0.0, 0.0]        # latest estimate received on the master side
        f_e_m = axes.to_master(f_e_C)
        cmd: list[float] | None = None  # latest command received on the machine side
        last_rx = self.tick
        timed_out = False
        qd_hat = np.zeros(self.machine.n)
        obs = Observation(state.x, state.xd, None, master.stiffness, f_e_m, None)
        p_tip = list(p0)
        is_force_target = isinstance(op, ForceTargetOperator)
        reach = isinstance(op, ReachOperator)
        if reach:
            obs.p_tip = p_tip
        meas = self.meas
        tr = self.trace
        compiled, fast_ctl, probe = self.compiled, self.fast_controller, self.truth_probe
        # hoisted out of the 1 kHz loop (the same objects; Link.receive returns None
        # without touching its state when nothing has arrived)
        down_heap, up_heap = downlink._heap, uplink._heap
        command_law = scheme.command_law
        render_k = not scheme.feedback.sets_impedance
        m_stiff = master.stiffness
        op_update = op.update
        scheme_update = scheme.update
        hand_into = hand.force_into
        master_step = master.step
        x_m, xd_m = state.x, state.xd  # updated in place by master.step
        f_hand = [0.0] * len(x_m)
        n_events = len(plant.events)
        perf_ns = time.perf_counter_ns
        master_ns, ctrl_ns = self.master_ns, self.controller_ns
        t_a = t_b = 0
        frozen = bool(self.options["freeze_gc"]) and gc.isenabled()
        if frozen:
            gc.freeze()
        t0 = time.perf_counter()
        try:
            for _ in range(steps):
                k = self.tick
                if timing:
                    t_a = perf_ns()
                # ---------------- master side (1 kHz) ----------------
                if down_heap and down_heap[0][0] <= k:
                    msg = downlink.receive(k)
                    if msg is not None:
                        f_e_C = msg
                        f_e_m = axes.to_master(f_e_C)
                        obs.display_force = f_e_m
                # the operator's and the scheme's own output objects, updated in place
                intent = op_update(obs)
                if not intent.clutch or not command_law.engaged:
                    scheme.set_clutch(intent.clutch)
                out = scheme_update(x_m, xd_m, f_e_C)
                K = out.stiffness
                if K is not None and render_k:
                    # master.set_stiffness_axis inlined: finite, >= 0, else keep
                    for i in range(3):
                        k_i = K[i]
                        if k_i - k_i == 0.0 and k_i >= 0.0:
                            m_stiff[i] = k_i
                f_fb = out.f_fb
                obs.f_felt = f_fb
                hand_into(intent.x_des, intent.xd_des, x_m, xd_m, f_hand)
                master_step(state, f_hand, f_fb, m_h)
                if k % n_up == 0:
                    # the scheme reuses its command list: the message gets a copy
                    uplink.send(k, out.command[:])
                if timing:
                    t_b = perf_ns()
                    master_ns.append(t_b - t_a)
                # ---------------- machine side ----------------
                if up_heap and up_heap[0][0] <= k:
                    rx = uplink.receive(k)
                    if rx is not None:
                        cmd = rx
                        last_rx = k
                if k % n_ctrl == 0:
                    q = meas.q
                    f_hat = est.update(q, meas.p_head, meas.p_rod)
                    downlink.send(k, f_hat[:])
                    if log is not None:  # the rate estimate is only logged
                        qd_hat = rate_est.update(q)
                    if reach or not rate_mode:
                        p_tip[:] = self._tip_cabin(q)
                    if k - last_rx > watchdog_ticks:
                        if not timed_out:
                            timed_out = True
                            gap = (k - last_rx) * self.dt
                            self.loop_events.append((meas.t, "link_timeout",
                                                     f"no command for {gap:.3f} s"))
                        u[:] = 0.0
                    elif cmd is not None:
                        timed_out = False
                        if rate_mode:
                            v = cmd
                        else:
                            v = tip_servo([a + b for a, b in zip(p0, cmd, strict=True)],
                                          p_tip, K_servo, v_max)
                        if compiled:
                            fast_ctl.step_into(q, v, u)
                        else:
                            co = ctl.step(q, v)  # type: ignore[arg-type]
                            for i, name in enumerate(names):
                                u[i] = co.u.get(name, 0.0)
                    if timing:
                        ctrl_ns.append(perf_ns() - t_b)
                # ---------------- plant ----------------
                meas = plant.step(u)
                self.tick = k + 1
                if is_force_target and intent.done and self.done_at is None:
                    self.done_at = meas.t
                    truth = plant.truth()
                    self.f_true_at_stop = self._f_true_C(truth.F_end_B, truth.q)
                    self.f_est_at_stop = list(f_e_C)
                if k % n_trace == 0:
                    if compiled:
                        F_end_B, q_true, in_contact = probe.endpoint()
                    else:
                        truth = plant.truth()
                        F_end_B, q_true, in_contact = truth.F_end_B, truth.q, truth.in_contact
                    tr.t.append(meas.t)
                    tr.x_m.append(list(state.x))
                    tr.x_des.append(list(intent.x_des))
                    tr.f_fb.append(list(out.f_fb))
                    tr.stiffness.append(list(master.stiffness))
                    tr.f_est.append(list(f_e_C))
                    tr.f_true.append(self._f_true_C(F_end_B, q_true))
                    tr.p_tip.append(list(p_tip) if (reach or not rate_mode)
                                    else self._tip_cabin(meas.q))
                    tr.u.append(u.tolist())
                    tr.in_contact.append(in_contact)
                    if progress is not None:
                        progress(meas.t)
                if log is not None:
                    if k % n_log == 0:
                        t = meas.t
                        log_plant_sample(log, meas, qd_hat, plant.truth())
                        log.write("/estimate/endpoint_force", t, f=f_e_C)
                        log.write("/master/state", t, x=state.x, xd=state.xd,
                                  f_cmd=state.f_cmd, stiffness=master.stiffness)
                        log.write("/operator/intent", t, x_des=intent.x_des,
                                  target_force=intent.target_force)
                    if len(plant.events) > n_events:
                        for e in plant.events[n_events:]:
                            log.write("/runtime/events", e.t, kind=e.kind, detail=e.detail)
                        n_events = len(plant.events)
                    while self._logged_loop_events < len(self.loop_events):
                        t_e, kind, detail = self.loop_events[self._logged_loop_events]
                        log.write("/runtime/events", t_e, kind=kind, detail=detail)
                        self._logged_loop_events += 1
        finally:
            self.wall_time += time.perf_counter() - t0
            if frozen:
                gc.unfreeze()
            if log is not None:
                log.close()
        self.meas = meas
        self.log_path = None if log_path is None else str(log_path)
        return self

    _logged_loop_events = 0
    log_path: str | None = None

    # ---------------------------------------------------------------- report

    def events(self) -> dict[str, int]:
        """Plant and loop events by kind."""
        out = dict(self.plant.event_counts)
        for _, kind, _ in self.loop_events:
            out[kind] = out.get(kind, 0) + 1
        return out

    def oscillation(self, axis: int | None = None, window: float | None = None
                    ) -> dict[str, float]:
        """Peak-to-peak of the true endpoint force along ``axis`` (cabin; default the task
        axis) over the last ``window`` s and the window before, and their ratio
        (``growth`` > 1: growing)."""
        a = int(self.options["task_axis"]) if axis is None else axis
        w = float(self.options["window"]) if window is None else window
        t = self.trace.array("t")
        if t.size < 4:
            return {"window_s": w, "p2p_last_N": math.nan, "p2p_prev_N": math.nan,
                    "growth": math.nan, "mean_last_N": math.nan}
        f = self.trace.array("f_true")[:, a]
        last = t > t[-1] - w
        prev = (t > t[-1] - 2 * w) & ~last
        p_last = float(np.ptp(f[last])) if last.any() else math.nan
        p_prev = float(np.ptp(f[prev])) if prev.any() else math.nan
        return {"window_s": w, "p2p_last_N": p_last, "p2p_prev_N": p_prev,
                "growth": p_last / p_prev if p_prev > 0 else math.nan,
                "mean_last_N": float(np.mean(f[last])) if last.any() else math.nan}

    def summary(self) -> dict[str, Any]:
        """JSON-ready summary (see :func:`run_closed_loop`)."""
        sim_time = self.tick * self.dt
        wall = self.wall_time
        a = int(self.options["task_axis"])
        tr = self.trace
        f_true = tr.array("f_true")
        f_est = tr.array("f_est")
        est_err = (float(np.sqrt(np.mean((f_est[:, a] - f_true[:, a]) ** 2)))
                   if f_true.size else math.nan)
        contact = [t for t, c in zip(tr.t, tr.in_contact, strict=True) if c]
        task: dict[str, Any] = {"axis": a}
        if isinstance(self.op, ForceTargetOperator):
            target = float(self.options["target_force"])
            task.update(target_force_N=target, done=self.done_at is not None,
                        t_stop_s=self.done_at, channel=self.op.channel)
            if self.f_true_at_stop is not None and self.f_est_at_stop is not None:
                achieved = self.f_true_at_stop[a]
                task.update(achieved_force_N=achieved, estimated_force_N=self.f_est_at_stop[a],
                            force_error_N=achieved - target,
                            relative_error=(achieved - target) / abs(target))
        elif isinstance(self.op, ReachOperator):
            tgt = self.op.target
            p = tr.p_tip[-1] if tr.p_tip else self.p0_C
            task.update(target_C_m=tgt, final_tip_C_m=p, done=self.op.done,
                        distance_m=math.dist(tgt, p))
        else:
            task.update(x_des_m=list(self.op.x_des))
        x_m = tr.array("x_m")
        return {
            "machine": self.machine.name,
            "environment": self.plant.env.name,  # type: ignore[union-attr]
            "scheme": self.scheme_name,
            "operator": self.operator_name,
            "subject": self.options["subject"],
            "seed": self.seed,
            "delay_s": self.delay,
            "sim_time_s": round(sim_time, 9),
            "wall_time_s": wall,
            "real_time_factor": sim_time / wall if wall > 0 else math.inf,
            "events": self.events(),
            "rates_hz": {"base": 1.0 / self.dt, "master": 1.0 / self.dt,
                         "controller": 1.0 / (self.n_ctrl * self.dt),
                         "uplink": 1.0 / (self.n_up * self.dt)},
            "link": {"uplink": vars(self.uplink.stats).copy(),
                     "downlink": vars(self.downlink.stats).copy(),
                     "jitter_s": self.options["jitter"], "loss": self.options["loss"]},
            "estimator": self.estimator_name,
            "task": task,
            "first_contact_s": contact[0] if contact else None,
            "max_endpoint_force_N": float(np.max(np.linalg.norm(f_true, axis=1)))
            if f_true.size else 0.0,
            "final_endpoint_force_N": f_true[-1].tolist() if f_true.size else None,
            "estimate_rms_error_N": est_err,
            "force_oscillation": self.oscillation(),
            "max_handle_excursion_m": float(np.max(np.abs(x_m))) if x_m.size else 0.0,
            "rejected": {"plant": self.plant.rejected_commands, "scheme": self.scheme.rejected,
                         "controller": self.controller.rejected,
                         "master": self.state.rejected, "operator": self.op.rejected},
            "log": self.log_path,
        }


def run_closed_loop(
    machine: Machine,
    *,
    scheme: str,
    operator: str = "force-target",
    env: str | EnvironmentSpec = "none",
    duration: float = 10.0,
    delay: float = 0.0,
    seed: int = 0,
    log_path: str | Path | None = None,
    log_rate: float = 200.0,
    progress: Callable[[float], None] | None = None,
    **options: Any,
) -> dict[str, Any]:
    """Run the teleoperation loop in simulated time and summarise it.

    Parameters
    ----------
    machine : Machine
    scheme : str
        A named scheme (:data:`hydrohaptic.teleop.SCHEME_NAMES`).
    operator : str
        :data:`OPERATORS`: ``force-target`` (apply ``target_force`` using only what the
        scheme's feedback conveys), ``reach`` (move the tip by ``reach_offset``), ``press``
        (a passive hand held at ``press`` m down, seed 000's 1-D experiment) or
        ``hands-off``.
    env : str or EnvironmentSpec
        Plant environment (``none``, ``block``, ``wall``, ``log``, ``soil``).
    duration : float
        Simulated time, s.
    delay : float
        One-way link delay, s, both directions (rounded to base ticks).
    seed : int
        Seeds sensors, operator and link.
    log_path : str or Path, optional
        MCAP log: the plant's topics (as :func:`hydrohaptic.sim.run.run_open_loop`) plus
        ``/master/state``, ``/operator/intent``, ``/estimate/endpoint_force``.
    log_rate : float
        Logged samples per second (period a multiple of the tick).
    progress : callable, optional
        Called with the simulated time now and then.
    **options
        :data:`LOOP_OPTIONS` (rates, link jitter/loss, subject, task ...) and scheme gains
        (:data:`hydrohaptic.teleop.registry.DEFAULTS`: ``K_for``, ``K_r``, ...).

    Returns
    -------
    dict
        ``sim_time_s``, ``wall_time_s``, ``real_time_factor``, ``events`` (by kind),
        ``task`` (force-target: ``target_force_N``, ``achieved_force_N`` (truth at the
        operator's stop), ``estimated_force_N``, ``force_error_N``, ``t_stop_s``; reach:
        ``distance_m``), ``force_oscillation``, ``link`` statistics, ``rejected`` counts
        and the log path.

    Raises
    ------
    ValueError
        Unknown scheme, operator or option; a period that is not an integer multiple of
        the base tick; bad duration or delay.
    """
    loop = ClosedLoop(machine, scheme=scheme, operator=operator, env=env, delay=delay,
                      seed=seed, **options)
    loop.run(duration, log_path=log_path, log_rate=log_rate, progress=progress)
    return loop.summary()


def deadband_entry(loop: ClosedLoop, axis: int | None = None, tol: float = 0.02
                   ) -> float | None:
    """Time (s) from which the handle stays inside the rate deadband (``|x_m| <= x_db (1 +
    tol)`` on ``axis``, default the task axis) to the end of the run; None if it is outside
    at the end. Seed 000 section 3.2.2: stiffness feedback is stable if the handle enters
    the deadband in finite time."""
    a = int(loop.options["task_axis"]) if axis is None else axis
    x_db = float(loop.scheme_params["x_db"])
    t = loop.trace.array("t")
    x = np.abs(loop.trace.array("x_m")[:, a])
    outside = x > x_db * (1.0 + tol)
    if t.size == 0 or outside[-1]:
        return None
    if not outside.any():
        return float(t[0])
    last = int(np.flatnonzero(outside)[-1])
    return float(t[last + 1])


def impedance_matching_response(
    params: Any, *, f_max: float = 2.0, duration: float = 20.0, dt: float = 1e-3,
    x_des: float = 2.0e-3,
) -> dict[str, Any]:
    """Force response of position control with impedance matching in the 1-D model of
    seed 000, measured in the time domain (issue 4: flat within 5 % up to 2 Hz).

    The master is set by eq. 3.6 (:func:`hydrohaptic.analysis.transparency.impedance_matched`)
    and :func:`hydrohaptic.onedim.simulate` (scheme ``position-force``, exact delay) is run
    from a step of the hand target; the frequency response from the hand force to the
    feedback force is the ratio of the spectra of their increments (both decay to zero,
    so the ratio is the transfer function of the loop at rest), read at the FFT bins up to
    ``f_max``.

    Parameters
    ----------
    params : OneDimParams
        Unmatched parameters (``K_pos``, ``K_for``, environment, machine order, delay).
    f_max : float
        Highest frequency, Hz.
    duration, dt : float
        Run length and step, s.
    x_des : float
        Hand target step, m.

    Returns
    -------
    dict
        ``f_Hz`` (bins), ``ratio`` (|f_fb / f_hand| per bin), ``ratio_0`` (the lowest
        bin's), ``max_deviation`` (max |ratio/ratio_0 - 1|), ``flat_5pct`` (bool).
    """
    from hydrohaptic.analysis.transparency import impedance_matched
    from hydrohaptic.onedim import simulate

    p = impedance_matched(params)
    r = simulate(p, "position-force", duration=duration, dt=dt, x_des=x_des)
    d_fb = np.diff(r.f_fb)
    d_h = np.diff(r.f_hand)
    F_fb = np.fft.rfft(d_fb)
    F_h = np.fft.rfft(d_h)
    f = np.fft.rfftfreq(d_fb.size, dt)
    keep = (f > 0.0) & (f <= f_max)
    ratio = np.abs(F_fb[keep] / F_h[keep])
    dev = float(np.max(np.abs(ratio / ratio[0] - 1.0)))
    return {"f_Hz": f[keep].tolist(), "ratio": ratio.tolist(), "ratio_0": float(ratio[0]),
            "max_deviation": dev, "flat_5pct": dev <= 0.05}
