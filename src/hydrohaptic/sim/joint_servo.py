"""Compiled twins of the joint-servo inputs: the inverse flow model and the excitation.

:func:`hydrohaptic.sim.inputs.joint_rate_to_valve` (valve commands for desired joint rates
through each cylinder's moment arm and the valve's flow model) and the ``excite`` input
(:func:`hydrohaptic.sim.inputs.excitation_trajectory` tracked through it) ran as plain
Python at every 1 ms plant step: 100-140 us a step against the plant's 8 us (a 10 s
``excite`` run 1.06-1.47 s of CPU against 0.08 s with a constant input, load 5). Here the
same floating-point operations in the same order run in numba kernels (plain Python
without numba):

- :data:`length_arm_kernel`: a cylinder's pin-to-pin length and moment arm, the closed
  form of :func:`hydrohaptic.cylinder_geometry._length_arm_terms` on its packed terms;
- :data:`servo_into_kernel`: :func:`~hydrohaptic.sim.inputs.joint_rate_to_valve` over the
  plant's valves (:class:`ServoTables`);
- :data:`excite_into_kernel`: one step of the ``excite`` input (its path and the
  smooth start, then the load-aware feed-forward and the position correction, clipped).

A status other than 0 (a four-bar that cannot close, degenerate, at a dead point) leaves
the caller to run the Python reference, which raises the geometry's own error.
``tests/sim/test_joint_servo.py`` checks every command against the references to the bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hydrohaptic import valve_flow
from hydrohaptic.hydraulics import A_A, A_B, K_V, KIND, KIND_MOTOR, _jit, flush_if_callees_changed
from hydrohaptic.valve_flow import valve_command_at_load_kernel, valve_command_kernel

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Length of a cylinder's packed geometry terms
#: (:func:`hydrohaptic.cylinder_geometry._geometry_terms`).
N_TERMS = 21

#: Status of a kernel call: every command computed.
OK = 0
#: Status: a four-bar degenerate, unable to close, or at a dead point at some valve's
#: joint angle (the Python reference raises the error).
GEOMETRY = 1
#: Status: an array shorter than the valves' joints or valves, or the path's joints (the
#: kernels do not check their indices: they would read and write past it; the Python
#: reference raises IndexError, or its own error).
SHAPE = 2


def _length_arm_py(t: Any, q: float) -> tuple[float, float, int]:
    """Pin-to-pin length (m), moment arm dl/dq (m/rad) and a status (0, or 1 where the
    reference raises :class:`~hydrohaptic.cylinder_geometry.LinkageError`) at joint angle
    ``q`` (rad) from the packed terms ``t``: :func:`_length_arm_terms`'s operations in its
    order."""
    cq, sq = math.cos(q), math.sin(q)
    dx = t[1] + cq * t[4] + sq * t[7]
    dy = t[2] + cq * t[5] + sq * t[8]
    dz = t[3] + cq * t[6] + sq * t[9]
    gx = cq * t[7] - sq * t[4]
    gy = cq * t[8] - sq * t[5]
    gz = cq * t[9] - sq * t[6]
    if t[0] == 0.0:
        length = math.sqrt(dx * dx + dy * dy + dz * dz)
        return length, (dx * gx + dy * gy + dz * gz) / length, 0
    nx, ny, nz = t[10], t[11], t[12]
    nd = nx * dx + ny * dy + nz * dz
    dx = dx - nx * nd
    dy = dy - ny * nd
    dz = dz - nz * nd
    dist2 = dx * dx + dy * dy + dz * dz
    dist = math.sqrt(dist2)
    if dist < 1e-12:
        return math.nan, math.nan, 1
    a = (t[16] + dist2) / (2.0 * dist)
    h2 = t[17] - a * a
    if h2 < 0.0:
        return math.nan, math.nan, 1
    ex, ey, ez = dx / dist, dy / dist, dz / dist
    px = ny * ez - nz * ey
    py = nz * ex - nx * ez
    pz = nx * ey - ny * ex
    s = t[18] * math.sqrt(h2)
    det = s * dist
    if abs(det) < 1e-14:
        return math.nan, math.nan, 1
    r = (a - dist) * (gx * ex + gy * ey + gz * ez) + s * (gx * px + gy * py + gz * pz)
    x0 = -r / dist
    x1 = a * r / det
    vx = t[13] + a * ex + s * px
    vy = t[14] + a * ey + s * py
    vz = t[15] + a * ez + s * pz
    wx = x0 * ex + x1 * px
    wy = x0 * ey + x1 * py
    wz = x0 * ez + x1 * pz
    length = math.sqrt(vx * vx + vy * vy + vz * vz)
    return length, (vx * wx + vy * wy + vz * wz) / length, 0


length_arm_kernel = _jit(_length_arm_py)


def _servo_into_py(q: Any, qd_des: Any, p_head: Any, p_rod: Any, at_load: bool,
                   joint_index: Any, motor: Any, k_v: Any, a_a: Any, a_b: Any, terms: Any,
                   q_rated: Any, p_s: float, p_t: float, u_db: float, smooth: float,
                   u: Any) -> int:
    """:func:`~hydrohaptic.sim.inputs.joint_rate_to_valve` into ``u`` (valve commands,
    -1..1) for joint rates ``qd_des`` (rad/s) at joint angles ``q`` (rad): a cylinder's
    actuator speed through its moment arm, a motor's the joint rate; with ``at_load`` the
    chamber pressures ``p_head``, ``p_rod`` (Pa) enter the cylinders' inversion. Returns
    :data:`OK`, :data:`GEOMETRY` or :data:`SHAPE` (``u`` then incomplete)."""
    nv = u.shape[0]
    if at_load and (p_head.shape[0] < nv or p_rod.shape[0] < nv):
        return 2
    for i in range(nv):
        j = joint_index[i]
        if j >= q.shape[0] or j >= qd_des.shape[0]:
            return 2
        if motor[i]:
            v = qd_des[j]
        else:
            arm = length_arm_kernel(terms[i], q[j])
            if arm[2] != 0:
                return 1
            v = arm[1] * qd_des[j]
        if at_load and not motor[i]:
            u[i] = valve_command_at_load_kernel(v, a_a[i], a_b[i], k_v[i], p_head[i],
                                                p_rod[i], p_s, p_t, u_db, smooth)
        else:
            u[i] = valve_command_kernel(v, a_a[i], a_b[i], q_rated[i], u_db, smooth)
    return 0


servo_into_kernel = _jit(_servo_into_py)


def _smootherstep(x: float, two: float, four: float) -> tuple[float, float, float]:
    """:func:`hydrohaptic.sim.inputs._smootherstep`, its powers by the C library's ``pow``
    as Python's float power computes them; ``two`` and ``four`` (2.0, 4.0) come in as
    values, not constants: compiled, ``pow(y, 2.0)`` becomes ``y * y``, which differs from
    the library's in the last bit of 42 of 50 000 random y (LLVM's simplification)."""
    v = x * x * x * (x * (6.0 * x - 15.0) + 10.0)
    d = 30.0 * x * x * math.pow(1.0 - x, two)
    integ = math.pow(x, four) * (x * (x - 3.0) + 2.5)
    return v, d, integ


_smootherstep_kernel = _jit(_smootherstep)


def _warp_py(t: float, hold_s: float, ramp_s: float, move_s: float, two: float,
             four: float) -> tuple[float, float]:
    """:func:`hydrohaptic.sim.inputs._warp`: path parameter s (s) and ds/dt at time t
    (``two``, ``four``: :func:`_smootherstep`'s)."""
    cycle = hold_s + 2.0 * ramp_s + move_s
    advance = ramp_s + move_s
    c, tau = divmod(t, cycle)
    s = c * advance
    if tau < hold_s:
        return s, 0.0
    tau -= hold_s
    if tau < ramp_s:
        v, _, integ = _smootherstep_kernel(tau / ramp_s, two, four)
        return s + ramp_s * integ, v
    s += 0.5 * ramp_s
    tau -= ramp_s
    if tau < move_s:
        return s + tau, 1.0
    s += move_s
    tau -= move_s
    v, _, integ = _smootherstep_kernel(tau / ramp_s, two, four)
    return s + tau - ramp_s * integ, 1.0 - v


_warp_kernel = _jit(_warp_py)


def _traj_into_py(t: float, a: Any, b: Any, pose: Any, kf: Any, w0: float, timing: Any,
                  q_out: Any, dq_out: Any, sn: Any, cs: Any) -> None:
    """The ``excite`` path with holds (:func:`~hydrohaptic.sim.inputs.
    excitation_trajectory`) at time t: q (rad) and qd (rad/s) into ``q_out``, ``dq_out``.
    ``a``, ``b``: the Fourier coefficients (n x h); ``pose`` rows: centre, scale and start
    (rad, -, rad); ``kf`` the harmonics' numbers as floats; ``w0`` the base frequency
    (rad/s of path time); ``timing`` = (blend, hold, ramp, move) s, then 2.0 and 4.0
    (:func:`_smootherstep`)."""
    n = q_out.shape[0]
    h = kf.shape[0]
    blend = timing[0]
    centre = pose[0]
    scale = pose[1]
    start = pose[2]
    if t >= blend:
        s, ds = _warp_kernel(t - blend, timing[1], timing[2], timing[3], timing[4],
                             timing[5])
        for m in range(h):
            sn[m] = math.sin(kf[m] * w0 * s)
            cs[m] = math.cos(kf[m] * w0 * s)
        for j in range(n):
            sa = a[j, 0] * sn[0]
            sb = b[j, 0] * (cs[0] - 1.0)
            da = a[j, 0] * kf[0] * w0 * cs[0]
            db = b[j, 0] * kf[0] * w0 * sn[0]
            for m in range(1, h):
                sa += a[j, m] * sn[m]
                sb += b[j, m] * (cs[m] - 1.0)
                da += a[j, m] * kf[m] * w0 * cs[m]
                db += b[j, m] * kf[m] * w0 * sn[m]
            q_out[j] = centre[j] + scale[j] * (sa + sb)
            dq_out[j] = scale[j] * (da - db) * ds
        return
    x = t / blend
    w, dw, _ = _smootherstep_kernel(x, timing[4], timing[5])
    dw = dw / blend
    for j in range(n):
        q_out[j] = start[j] + w * (centre[j] - start[j])
        dq_out[j] = w * 0.0 + dw * (centre[j] - start[j])


_traj_into_kernel = _jit(_traj_into_py)


def _excite_into_py(t: float, lead: float, k_p: float, q: Any, p_head: Any, p_rod: Any,
                    a: Any, b: Any, pose: Any, kf: Any, w0: float, timing: Any,
                    joint_index: Any,
                    motor: Any, k_v: Any, a_a: Any, a_b: Any, terms: Any, q_rated: Any,
                    p_s: float, p_t: float, u_db: float, smooth: float, work: Any,
                    u: Any) -> int:
    """One step of the ``excite`` input into ``u``: the path at t and its rate ``lead`` s
    ahead; the rate through the load-aware inverse with the spool overlap ``u_db``
    compensated (``smooth``); plus ``k_p`` (1/s) times the position error through the
    inverse without it; clipped to -1..1 (the path's arrays as :func:`_traj_into_py`'s,
    the valves' as :class:`ServoTables`). ``work``: (5, max(n, h, n_valves)) scratch.
    Returns :data:`OK`, :data:`GEOMETRY` or :data:`SHAPE`."""
    n = q.shape[0]
    nv = u.shape[0]
    h = kf.shape[0]
    if n != a.shape[0] or n > work.shape[1] or nv > work.shape[1]:
        return 2  # another machine's joint angles
    q_des = work[0, :n]
    dq = work[1, :n]
    qd = work[2, :n]
    sn = work[3, :h]
    cs = work[4, :h]
    _traj_into_kernel(t, a, b, pose, kf, w0, timing, q_des, dq, sn, cs)
    _traj_into_kernel(t + lead, a, b, pose, kf, w0, timing, dq, qd, sn, cs)
    status = servo_into_kernel(q, qd, p_head, p_rod, True, joint_index, motor, k_v, a_a,
                               a_b, terms, q_rated, p_s, p_t, u_db, smooth, u)
    if status != 0:
        return status
    for j in range(n):
        qd[j] = k_p * (q_des[j] - q[j])
    u2 = work[3, :nv]
    status = servo_into_kernel(q, qd, p_head, p_rod, False, joint_index, motor, k_v, a_a,
                               a_b, terms, q_rated, p_s, p_t, 0.0, 0.0, u2)
    if status != 0:
        return status
    for i in range(nv):
        x = u[i] + u2[i]
        if x < -1.0:
            x = -1.0
        elif x > 1.0:
            x = 1.0
        u[i] = x
    return 0


excite_into_kernel = _jit(_excite_into_py)
flush_if_callees_changed(excite_into_kernel, (valve_flow,))
flush_if_callees_changed(servo_into_kernel, (valve_flow,))


@dataclass(frozen=True)
class ServoTables:
    """A plant's valves for :data:`servo_into_kernel`, in valve order: the joint each
    drives, motor or cylinder, the flow gain K_v (m^3/s/sqrt(Pa)), the head and rod areas
    (m^2, a motor's displacement), the cylinder's packed geometry terms, the rated flow
    ``K_v sqrt(dp_rated)``, supply and tank pressure (Pa) and the spool overlap (-)."""

    joint_index: IntArray
    motor: NDArray[np.bool_]
    k_v: FloatArray
    a_a: FloatArray
    a_b: FloatArray
    terms: FloatArray
    q_rated: FloatArray
    p_s: float
    p_t: float
    overlap: float

    @classmethod
    def of(cls, plant: Any) -> ServoTables:
        """The tables of a :class:`~hydrohaptic.sim.plant.Plant`."""
        spec = plant.machine.spec
        hyd = spec.hydraulics
        nv = plant.n_valves
        P = plant.hyd.P
        terms = np.zeros((nv, N_TERMS))
        motor = np.array([P[i][KIND] == KIND_MOTOR for i in range(nv)], dtype=bool)
        for i, name in enumerate(plant.valve_names):
            if not motor[i]:
                t = plant.machine.cylinders[name]._terms
                terms[i, :len(t)] = t
        k_v = np.array([float(P[i][K_V]) for i in range(nv)])
        return cls(
            joint_index=np.array([int(plant.hyd.joint_index[i]) for i in range(nv)],
                                 dtype=np.int64),
            motor=motor, k_v=k_v, a_a=np.array([float(P[i][A_A]) for i in range(nv)]),
            a_b=np.array([float(P[i][A_B]) for i in range(nv)]), terms=terms,
            q_rated=np.array([kv * math.sqrt(hyd.pressure_drop_rated) for kv in k_v]),
            p_s=float(spec.supply.p_working), p_t=float(spec.supply.p_tank),
            overlap=float(hyd.spool_overlap))
