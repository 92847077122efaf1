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
from hydrohaptic.sim.plant import Measurement, Plant

INPUTS = ("steps", "sine", "press", "excite")

Input = Callable[[float, Measurement], FloatArray]


def _arm_valves(plant: Plant) -> list[int]:
    """Valves of the arm: all but the one driving the first (swing or cabin) joint."""
    return [i for i in range(plant.n_valves) if int(plant.hyd.joint_index[i]) > 0]


def joint_rate_to_valve(plant: Plant, q: FloatArray, qd_des: FloatArray) -> FloatArray:
    """Inverse flow model: valve commands (-1..1) for desired joint rates (rad/s).

    The actuator speed ``v = (dl/dq) qd`` needs the flow ``A v`` through a land with about
    the rated pressure drop, so ``u = A v / Q_rated`` (clipped), with the head area when
    extending and the rod annulus when retracting.
    """
    u = np.zeros(plant.n_valves)
    dp_rated = plant.machine.spec.hydraulics.pressure_drop_rated
    for i, name in enumerate(plant.valve_names):
        j = int(plant.hyd.joint_index[i])
        P = plant.hyd.P[i]
        q_rated = P[K_V] * math.sqrt(dp_rated)
        if P[KIND] == KIND_MOTOR:
            v = float(qd_des[j])
        else:
            v = plant.machine.cylinders[name].moment_arm(float(q[j])) * float(qd_des[j])
        area = P[A_A] if v >= 0.0 else P[A_B]
        u[i] = max(-1.0, min(1.0, area * v / q_rated))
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
    """Lower the boom until the tool stops descending (contact), then ramp the pressure of
    the boom's lowering chamber from its value at contact to the working pressure over the
    rest of the run with a proportional pressure loop on the measured pressure, so the
    force on the object rises steadily (tens of kN)."""
    machine = plant.machine
    boom = machine.joint_names.index("boom")
    v_boom = next(i for i in range(plant.n_valves) if plant.hyd.joint_index[i] == boom)
    sign_down = -plant.valve_sign()[v_boom]  # command that lowers the boom
    p_work = machine.spec.supply.p_working
    state = {"contact_t": -1.0, "z_prev": math.inf, "t_prev": 0.0, "p0": 0.0}

    def lowering_pressure(meas: Measurement) -> float:
        return float(meas.p_rod[v_boom] if sign_down < 0 else meas.p_head[v_boom])

    env = plant.env
    top = getattr(env, "top_m", 0.0) if getattr(env, "name", "none") in ("block", "wall") else 0.0

    def press(t: float, meas: Measurement) -> FloatArray:
        u = np.zeros(plant.n_valves)
        if state["contact_t"] < 0.0:
            if t - state["t_prev"] >= 0.05:
                z = float(machine.forward_kinematics(meas.q)[2])
                descending = (state["z_prev"] - z) / (t - state["t_prev"])
                state["z_prev"], state["t_prev"] = z, t
                state["z"] = z
                if t > 0.8 and descending < 0.005:
                    state["contact_t"] = t
                    state["p0"] = lowering_pressure(meas)
            # approach briskly, creep over the last 0.5 m above the object (the valve's
            # 0.35 s of delay and spool lag must not land the approach speed on it)
            near = state.get("z", math.inf) - top < 0.5
            u[v_boom] = (0.09 if near else 0.2) * sign_down
            return u
        span = max(duration - state["contact_t"], 1e-3)
        frac = min(1.0, (t - state["contact_t"]) / span)
        p_target = state["p0"] + frac * (0.95 * p_work - state["p0"])
        err = (p_target - lowering_pressure(meas)) / p_work
        u[v_boom] = sign_down * max(-0.3, min(0.3, 2.0 * err))
        return u
    return press


def excitation_trajectory(
    plant: Plant, duration: float, seed: int = 0, harmonics: int = 3, margin: float = 0.15
) -> Callable[[float], tuple[FloatArray, FloatArray]]:
    """A band-limited Fourier-series joint trajectory within the limits (less ``margin`` of
    each range) with a base period of ``duration`` / 2, returning (q, qd) at time t.

    The swing joint is left still; the others swing about the middle of their range (less
    ``margin``), starting from the plant's current pose with a 2 s blend. Coefficients are
    seeded; amplitudes are scaled so that each joint uses 80 % of its allowed half-range
    and stays below 0.25 rad/s.
    """
    rng = np.random.default_rng(seed)
    m = plant.machine
    q0 = plant.default_pose()
    n = m.n
    start = plant.truth().q
    w0 = 2 * math.pi / max(duration / 2.0, 1.0)
    a = rng.normal(size=(n, harmonics)) / np.arange(1, harmonics + 1)
    b = rng.normal(size=(n, harmonics)) / np.arange(1, harmonics + 1)
    lo = m.lower + margin * (m.upper - m.lower)
    hi = m.upper - margin * (m.upper - m.lower)
    # excite about the middle of each range (the working pose can sit near a limit); the
    # trajectory starts from the plant's pose and blends into the excitation over 2 s
    centre = 0.5 * (lo + hi)
    centre[0] = q0[0]
    half = np.minimum(centre - lo, hi - centre) * 0.8
    scale = np.zeros(n)
    for j in range(n):
        if m.joint_names[j] in ("swing", "cabin"):
            continue
        bound = np.sum(np.abs(a[j]) + np.abs(b[j]))
        rate_bound = np.sum((np.abs(a[j]) + np.abs(b[j])) * w0 * np.arange(1, harmonics + 1))
        scale[j] = min(half[j] / bound, 0.25 / rate_bound)
    k = np.arange(1, harmonics + 1)

    blend = 2.0  # s

    def traj(t: float) -> tuple[FloatArray, FloatArray]:
        s = np.sin(k * w0 * t)
        c = np.cos(k * w0 * t)
        q = centre + scale * ((a * s).sum(axis=1) + (b * (c - 1.0)).sum(axis=1))
        qd = scale * ((a * k * w0 * c).sum(axis=1) - (b * k * w0 * s).sum(axis=1))
        if t < blend:  # smooth start from the initial pose
            x = t / blend
            w = x * x * (3.0 - 2.0 * x)
            dw = 6.0 * x * (1.0 - x) / blend
            q_out = start + w * (q - start)
            return q_out, w * qd + dw * (q - start)
        return q, qd
    return traj


def _excite_input(plant: Plant, duration: float, seed: int) -> Input:
    traj = excitation_trajectory(plant, duration, seed)
    k_p = 0.5  # 1/s: position error to joint-rate correction (2 1/s limit-cycles against
    # the valves' 0.35 s lag)

    def excite(t: float, meas: Measurement) -> FloatArray:
        q_des, qd_des = traj(t)
        qd_cmd = qd_des + k_p * (q_des - meas.q)
        return joint_rate_to_valve(plant, meas.q, qd_cmd)
    return excite
