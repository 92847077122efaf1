"""Open-loop and joint-servo valve inputs for driving the plant without an operator.

- ``steps``: each arm valve in turn opens to +/-0.3 for 1 s, then closes.
- ``sine``: every arm valve follows 0.25 sin(2 pi f t) with its own frequency (0.2-0.5 Hz).
- ``press``: the boom lowers the bucket onto whatever is below it, then keeps a small valve
  opening so that the force on the object rises (tens of kN) until the end.
- ``excite``: a joint-space multi-sine within the limits (for identification), tracked by a
  joint servo whose valve command comes from an inverse flow model.

An input is a callable ``u = input(t, meas)`` returning the valve command in joint order.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from hydrohaptic.chain import FloatArray
from hydrohaptic.hydraulics import A_A, A_B, K_V, KIND, KIND_MOTOR
from hydrohaptic.sim import joint_servo
from hydrohaptic.sim.plant import Measurement, Plant
from hydrohaptic.valve_flow import valve_command_at_load_kernel, valve_command_kernel

INPUTS = ("steps", "sine", "press", "excite")

Input = Callable[[float, Measurement], FloatArray]


def _arm_valves(plant: Plant) -> list[int]:
    """Valves of the arm: all but the one driving the first (swing or cabin) joint."""
    return [i for i in range(plant.n_valves) if int(plant.hyd.joint_index[i]) > 0]


#: Command scale (-) over which :func:`joint_rate_to_valve` phases in its overlap
#: compensation (smoothly, so that a rate passing through zero gives no command step).
OVERLAP_EPS = 0.01


def joint_rate_to_valve(plant: Plant, q: FloatArray, qd_des: FloatArray,
                        overlap: bool = False, p_head: FloatArray | None = None,
                        p_rod: FloatArray | None = None) -> FloatArray:
    """Inverse flow model: valve commands (-1..1) for desired joint rates (rad/s).

    The model of :mod:`hydrohaptic.valve_flow` (its compiled kernels) on the plant's own
    valves: the actuator speed ``v = (dl/dq) qd`` (a motor: ``qd``, its displacement as
    the area) needs the flow ``A v`` through a land with the rated pressure drop, so the
    opening is ``A v / Q_rated`` with ``Q_rated = K_v sqrt(dp_rated)``, the head area when
    extending and the rod annulus when retracting
    (:data:`~hydrohaptic.valve_flow.valve_command_kernel`).

    With the measured chamber pressures ``p_head``, ``p_rod`` (Pa, per valve) a cylinder's
    command instead inverts the steady flow through both lands of the critical-centre
    spool at the present load ``F = p_head A_head - p_rod A_rod``, metering in from the
    supply ``p_s`` and out to the tank ``p_t``
    (:data:`~hydrohaptic.valve_flow.valve_command_at_load_kernel`, the reference
    :func:`~hydrohaptic.valve_flow.valve_command_at_load`): a lowering load needs far
    less opening than the rated drop suggests; with no drive left the valve opens fully.

    ``overlap``: also invert the closed-centre spool overlap ``x_ov`` (the land opens by
    ``(|x| - x_ov) / (1 - x_ov)``) smoothly: ``|u| = min((1 - x_ov) a + x_ov tanh(a /
    eps), 1)`` for the opening ``a``, with ``eps`` = :data:`OVERLAP_EPS`, so small rates
    are not lost in the overlap (:func:`~hydrohaptic.valve_flow.spool_stroke`). A
    non-finite rate or pressure gives 0 (the valve closed); so does a non-finite joint
    angle in the compiled path (:data:`~hydrohaptic.sim.joint_servo.servo_into_kernel`,
    the same commands as :func:`joint_rate_to_valve_reference` to the bit otherwise),
    where the plain-Python one raises for ±inf.
    """
    tables = _servo_tables(plant)
    u = np.zeros(plant.n_valves)
    at_load = p_head is not None and p_rod is not None
    q_arr = np.asarray(q, dtype=float)
    qd_arr = np.asarray(qd_des, dtype=float)
    ph = np.asarray(p_head, dtype=float) if at_load else u
    pr = np.asarray(p_rod, dtype=float) if at_load else u
    ov = tables.overlap if overlap else 0.0
    if joint_servo.servo_into_kernel(q_arr, qd_arr, ph, pr, at_load, tables.joint_index,
                                     tables.motor, tables.k_v, tables.a_a, tables.a_b,
                                     tables.terms, tables.q_rated, tables.p_s, tables.p_t,
                                     ov, OVERLAP_EPS if overlap else 0.0, u) == 0:
        return u
    return joint_rate_to_valve_reference(plant, q, qd_des, overlap, p_head, p_rod)


def _servo_tables(plant: Plant) -> joint_servo.ServoTables:
    """The plant's :class:`~hydrohaptic.sim.joint_servo.ServoTables`, built once."""
    tables = plant.__dict__.get("_servo_tables")
    if tables is None:  # the valves and cylinders are fixed for a plant's life
        tables = joint_servo.ServoTables.of(plant)
        plant.__dict__["_servo_tables"] = tables
    return tables


def joint_rate_to_valve_reference(plant: Plant, q: FloatArray, qd_des: FloatArray,
                                  overlap: bool = False, p_head: FloatArray | None = None,
                                  p_rod: FloatArray | None = None) -> FloatArray:
    """:func:`joint_rate_to_valve` in plain Python, valve by valve (the reference its
    compiled twin, :data:`~hydrohaptic.sim.joint_servo.servo_into_kernel`, is tested
    against; it raises the geometry's own :class:`~hydrohaptic.cylinder_geometry.
    LinkageError`)."""
    u = np.zeros(plant.n_valves)
    hyd = plant.machine.spec.hydraulics
    dp_rated = hyd.pressure_drop_rated
    ov = float(hyd.spool_overlap) if overlap else 0.0
    eps = OVERLAP_EPS if overlap else 0.0
    p_s = float(plant.machine.spec.supply.p_working)
    p_t = float(plant.machine.spec.supply.p_tank)
    for i, name in enumerate(plant.valve_names):
        j = int(plant.hyd.joint_index[i])
        P = plant.hyd.P[i]
        k_v = float(P[K_V])
        aa, ab = float(P[A_A]), float(P[A_B])
        if P[KIND] == KIND_MOTOR:
            v = float(qd_des[j])
        else:
            v = plant.machine.cylinders[name].moment_arm(float(q[j])) * float(qd_des[j])
        if p_head is not None and p_rod is not None and P[KIND] != KIND_MOTOR:
            u[i] = valve_command_at_load_kernel(v, aa, ab, k_v, float(p_head[i]),
                                                float(p_rod[i]), p_s, p_t, ov, eps)
        else:
            u[i] = valve_command_kernel(v, aa, ab, k_v * math.sqrt(dp_rated), ov, eps)
    return u


def make_input(name: str, plant: Plant, duration: float, seed: int = 0) -> Input:
    """The named input for ``plant`` over ``duration`` s.

    Raises
    ------
    ValueError
        For an unknown name.
    """
    if name not in INPUTS:
        raise ValueError(f"input must be one of {INPUTS}, got {name!r}")
    n = plant.n_valves
    arm = _arm_valves(plant)
    if name == "steps":
        def steps(t: float, meas: Measurement) -> FloatArray:
            u = np.zeros(n)
            k = int(t // 1.0)
            slot = k % (2 * len(arm) + 1)
            if slot < 2 * len(arm) and (t % 1.0) < 0.999:
                u[arm[slot // 2]] = 0.3 if slot % 2 == 0 else -0.3
            return u
        return steps
    if name == "sine":
        freqs = {v: 0.2 + 0.1 * k for k, v in enumerate(arm)}

        def sine(t: float, meas: Measurement) -> FloatArray:
            u = np.zeros(n)
            for v, f in freqs.items():
                u[v] = 0.25 * math.sin(2 * math.pi * f * t)
            return u
        return sine
    if name == "press":
        return _press_input(plant, duration)
    return _excite_input(plant, duration, seed)


def _press_input(plant: Plant, duration: float) -> Input:
    """Lower the boom (the machine's lift joint, :attr:`~hydrohaptic.Machine.lift_index`)
    until the tool stops descending (contact), then ramp the pressure of the boom's
    lowering chamber from its value at contact to the working pressure over the rest of
    the run with a proportional pressure loop on the measured pressure, so the force on
    the object rises steadily (tens of kN). The approach slows over the last 0.5 m above
    the environment's :meth:`~hydrohaptic.sim.environments.Environment.approach_height`."""
    machine = plant.machine
    v_boom = plant.valve_of_joint(machine.lift_index)
    sign_down = -plant.valve_sign()[v_boom]  # command that lowers the boom
    p_work = machine.spec.supply.p_working
    n_valves = plant.n_valves
    rod_lowers = bool(sign_down < 0)  # the chamber whose pressure presses down
    top = plant.environment.approach_height()
    # the tool point by the compiled kinematics (equal to Machine.forward_kinematics to
    # rounding: the approach's comparisons give the same commands, tests/sim/test_run.py)
    from hydrohaptic.kinematics_fast import FastPose

    pose = FastPose(machine)
    pose.update(plant.measurement.q)  # its compiled code loaded now, not in the run (3 ms)
    # the state of the approach, in closure variables (the same arithmetic as before in
    # a dict; plain Python scalars, no lookups per step)
    contact_t, z_prev, t_prev, p0, z_last = -1.0, math.inf, 0.0, 0.0, math.inf

    zeros = np.zeros
    # after contact: the span of the ramp and the rise it ramps through are fixed (the
    # same operands, so the same bits as computing them every step)
    span, rise = 1e-3, 0.0

    def press(t: float, meas: Measurement) -> FloatArray:
        nonlocal contact_t, z_prev, t_prev, p0, z_last, span, rise
        u = zeros(n_valves)
        if contact_t >= 0.0:
            frac = min(1.0, (t - contact_t) / span)
            p_target = p0 + frac * rise
            p_low = float((meas.p_rod if rod_lowers else meas.p_head)[v_boom])
            err = (p_target - p_low) / p_work
            u[v_boom] = sign_down * max(-0.3, min(0.3, 2.0 * err))
            return u
        if t - t_prev >= 0.05:
            pose.update(meas.q)
            z = float(pose.tip[2])
            descending = (z_prev - z) / (t - t_prev)
            z_prev, t_prev = z, t
            z_last = z
            if t > 0.8 and descending < 0.005:
                contact_t = t
                p0 = float(meas.p_rod[v_boom] if rod_lowers else meas.p_head[v_boom])
                span = max(duration - contact_t, 1e-3)
                rise = 0.95 * p_work - p0
        # approach briskly, creep over the last 0.5 m above the object (the valve's
        # 0.35 s of delay and spool lag must not land the approach speed on it)
        u[v_boom] = (0.09 if z_last - top < 0.5 else 0.2) * sign_down
        return u
    return press


#: Excitation hold schedule (``--input excite``): after the start blend the path parameter
#: holds for ``HOLD_S``, accelerates over ``RAMP_S``, moves at full speed for ``MOVE_S`` and
#: decelerates over ``RAMP_S``, over and over (s).
BLEND_S = 2.0
#: Joint-rate limit of the excitation path, rad/s.
QD_MAX = 0.25
HOLD_S = 1.2
RAMP_S = 1.0
MOVE_S = 0.3


def _smootherstep(x: float) -> tuple[float, float, float]:
    """Quintic ``6x^5 - 15x^4 + 10x^3`` on [0, 1]: value, derivative, integral from 0."""
    v = x * x * x * (x * (6.0 * x - 15.0) + 10.0)
    d = 30.0 * x * x * (1.0 - x) ** 2
    integ = x**4 * (x * (x - 3.0) + 2.5)
    return v, d, integ


def hold_schedule(duration: float, hold_s: float = HOLD_S, ramp_s: float = RAMP_S,
                  move_s: float = MOVE_S, blend_s: float = BLEND_S) -> list[tuple[float, float]]:
    """Commanded hold intervals ``(start, end)`` (s) of :func:`excitation_trajectory` within
    ``duration``: the path's rate is zero on each (the plant, 0.35 s behind, settles into
    them)."""
    out = []
    cycle = hold_s + 2.0 * ramp_s + move_s
    t = blend_s
    while t < duration:
        out.append((t, min(t + hold_s, duration)))
        t += cycle
    return out


def _excite_centre(plant: Plant, margin: float) -> FloatArray:
    """Start pose of the excitation path: the middle of each joint's range less ``margin``
    (the swing / cabin stays where the default pose has it)."""
    m = plant.machine
    lo = m.lower + margin * (m.upper - m.lower)
    hi = m.upper - margin * (m.upper - m.lower)
    centre = np.asarray(0.5 * (lo + hi), dtype=float)
    centre[0] = plant.default_pose()[0]
    return centre


def excitation_blend(plant: Plant, margin: float = 0.15) -> float:
    """Duration (s) of the excitation's smooth start (quintic, :func:`_smootherstep`) from
    the plant's present pose to the path's start when it holds: at least :data:`BLEND_S`,
    and long enough for the peak rate ``1.875 dq / T`` to stay within ``2 QD_MAX`` (about
    the peak of the former 2 s cubic blend; the quintic's gentle end lets the arm arrive
    at rest, so the first hold is static)."""
    dq = float(np.max(np.abs(_excite_centre(plant, margin) - plant.truth().q)))
    return max(BLEND_S, 1.875 * dq / (2.0 * QD_MAX))


def _warp(t: float, hold_s: float, ramp_s: float, move_s: float) -> tuple[float, float]:
    """Path parameter s (s) and its rate ds/dt at time t after the blend: hold, ramp up,
    move, ramp down, repeat (speed profile C2, :func:`_smootherstep`)."""
    cycle = hold_s + 2.0 * ramp_s + move_s
    advance = ramp_s + move_s  # path time per cycle (each ramp covers ramp_s / 2)
    c, tau = divmod(t, cycle)
    s = c * advance
    if tau < hold_s:
        return s, 0.0
    tau -= hold_s
    if tau < ramp_s:
        v, _, integ = _smootherstep(tau / ramp_s)
        return s + ramp_s * integ, v
    s += 0.5 * ramp_s
    tau -= ramp_s
    if tau < move_s:
        return s + tau, 1.0
    s += move_s
    tau -= move_s
    v, _, integ = _smootherstep(tau / ramp_s)
    return s + tau - ramp_s * integ, 1.0 - v


def excitation_trajectory(
    plant: Plant, duration: float, seed: int = 0, harmonics: int = 3, margin: float = 0.15,
    holds: bool = True,
) -> Callable[[float], tuple[FloatArray, FloatArray]]:
    """A band-limited Fourier-series joint path within the limits (less ``margin`` of each
    range) with a base period of ``duration`` / 2, traversed with stop-and-hold phases;
    returns (q, qd) at time t.

    The swing joint is left still; the others swing about the middle of their range (less
    ``margin``), starting from the plant's current pose with a smooth blend (2 s; with
    holds :func:`excitation_blend`). Coefficients are seeded; amplitudes are scaled so
    that each joint reaches at most 80 % of its allowed half-range and :data:`QD_MAX`
    along the path (over one base period).

    With ``holds`` (default) the path is time-warped (:func:`hold_schedule`): the path
    parameter ``s(t)`` stops for :data:`HOLD_S` s between moves (:data:`RAMP_S` up, a
    :data:`MOVE_S` cruise, :data:`RAMP_S` down; a quintic, C2 speed profile along the same
    path), first right after the blend,
    so the static (gravity) models get many distinct poses at rest, each one a cluster of
    the robust standard errors (see :mod:`hydrohaptic.estimation.identification`).
    """
    rng = np.random.default_rng(seed)
    m = plant.machine
    n = m.n
    start = plant.truth().q
    blend = excitation_blend(plant, margin) if holds else BLEND_S
    if holds:  # one base period over the path the run traverses: a closed path, so every
        # joint moves both ways (friction's sign and the offsets are then told apart)
        path_s = _warp(max(duration - blend, 0.0), HOLD_S, RAMP_S, MOVE_S)[0]
        w0 = 2 * math.pi / max(path_s, 1.0)
    else:
        w0 = 2 * math.pi / max(duration / 2.0, 1.0)
    a = rng.normal(size=(n, harmonics)) / np.arange(1, harmonics + 1)
    b = rng.normal(size=(n, harmonics)) / np.arange(1, harmonics + 1)
    lo = m.lower + margin * (m.upper - m.lower)
    hi = m.upper - margin * (m.upper - m.lower)
    # excite about the middle of each range (the working pose can sit near a limit); the
    # trajectory starts from the plant's pose and blends into the excitation
    centre = _excite_centre(plant, margin)
    half = np.minimum(centre - lo, hi - centre) * 0.8
    scale = np.zeros(n)
    k = np.arange(1, harmonics + 1)
    # the largest excursion and rate over one base period (sampled: the sum of the
    # coefficients' magnitudes bounds them loosely and would shrink the motion)
    ph = np.linspace(0.0, 2.0 * math.pi, 720, endpoint=False)[:, None] * k
    for j in range(n):
        if j == 0:  # the swing / cabin (as in _excite_centre)
            continue
        bound = np.max(np.abs(np.sin(ph) @ a[j] + (np.cos(ph) - 1.0) @ b[j]))
        rate_bound = w0 * np.max(np.abs(np.cos(ph) @ (a[j] * k) - np.sin(ph) @ (b[j] * k)))
        scale[j] = min(half[j] / bound, QD_MAX / rate_bound)

    def path(s: float) -> tuple[FloatArray, FloatArray]:
        sn = np.sin(k * w0 * s)
        c = np.cos(k * w0 * s)
        q = centre + scale * ((a * sn).sum(axis=1) + (b * (c - 1.0)).sum(axis=1))
        dq = scale * ((a * k * w0 * c).sum(axis=1) - (b * k * w0 * sn).sum(axis=1))
        return q, dq

    def traj(t: float) -> tuple[FloatArray, FloatArray]:
        if holds:
            if t >= blend:
                s, ds = _warp(t - blend, HOLD_S, RAMP_S, MOVE_S)
                q, dq = path(s)
                return q, dq * ds
            q, dq = centre, np.zeros(n)  # the blend ends at rest on the path's start
        else:
            q, dq = path(t)
        if t < blend:  # smooth start from the initial pose
            x = t / blend
            if holds:
                w, dw, _ = _smootherstep(x)
                dw /= blend
            else:
                w = x * x * (3.0 - 2.0 * x)
                dw = 6.0 * x * (1.0 - x) / blend
            return start + w * (q - start), w * dq + dw * (q - start)
        return q, dq
    # its terms, for the compiled twin (sim.joint_servo.excite_into_kernel)
    traj.terms = {"a": a, "b": b, "k": k, "w0": w0, "centre": centre,  # type: ignore[attr-defined]
                  "scale": scale, "start": start, "blend": blend, "holds": holds}
    return traj


def _excite_input(plant: Plant, duration: float, seed: int) -> Input:
    """Track :func:`excitation_trajectory` (with holds): the feed-forward rate is taken
    ``lead`` s ahead on the path (the valves' transport delay plus spool time constant,
    0.35 s) through the load-aware, overlap-compensated inverse flow model
    (:func:`joint_rate_to_valve`), so the arm stops and starts with the path; the position
    error is corrected with ``k_p`` through the inverse without overlap compensation (its
    small commands stay inside the spool overlap: compensated, they make the boom
    limit-cycle at ~2.5 Hz in a hold)."""
    traj = excitation_trajectory(plant, duration, seed)
    hyd = plant.machine.spec.hydraulics
    lead = float(hyd.transport_delay + hyd.spool_time_constant)
    k_p = 0.5  # 1/s: position error to joint-rate correction (2 1/s limit-cycles against
    # the valves' 0.35 s lag)

    def excite_reference(t: float, meas: Measurement) -> FloatArray:
        q_des, _ = traj(t)
        _, qd_ff = traj(t + lead)
        u = joint_rate_to_valve_reference(plant, meas.q, qd_ff, overlap=True,
                                          p_head=meas.p_head, p_rod=meas.p_rod)
        u += joint_rate_to_valve_reference(plant, meas.q, k_p * (q_des - meas.q))
        return np.clip(u, -1.0, 1.0)

    terms = traj.terms  # type: ignore[attr-defined]
    if not terms["holds"] or terms["k"].size >= 8:
        # the twin has the held path only, and sums the harmonics in order (numpy's sum
        # of fewer than 8 along a row)
        return excite_reference
    tables = _servo_tables(plant)
    a, b = np.ascontiguousarray(terms["a"]), np.ascontiguousarray(terms["b"])
    pose = np.ascontiguousarray(np.stack([terms["centre"], terms["scale"], terms["start"]]))
    kf = terms["k"].astype(float)
    timing = np.array([terms["blend"], HOLD_S, RAMP_S, MOVE_S, 2.0, 4.0])
    work = np.zeros((5, max(plant.machine.n, kf.size, plant.n_valves)))
    w0 = float(terms["w0"])
    ov = tables.overlap
    kernel = joint_servo.excite_into_kernel

    def excite(t: float, meas: Measurement) -> FloatArray:
        u = np.empty(plant.n_valves)
        if kernel(t, lead, k_p, meas.q, meas.p_head, meas.p_rod, a, b, pose, kf, w0,
                  timing, tables.joint_index, tables.motor, tables.k_v, tables.a_a,
                  tables.a_b, tables.terms, tables.q_rated, tables.p_s, tables.p_t, ov,
                  OVERLAP_EPS, work, u) == 0:
            return u
        return excite_reference(t, meas)  # raises the geometry's error
    excite.reference = excite_reference  # type: ignore[attr-defined]
    return excite
