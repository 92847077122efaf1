"""Valve-controlled hydraulic actuators: proportional 4/3 valves, chambers, friction.

Per actuator (a double-acting cylinder, or a motor with reduction gear for the swing):

- **Valve.** Command ``u`` in [-1, 1] -> transport delay ``T_d`` -> first-order spool
  ``tau_s dx_v/dt = u(t - T_d) - x_v`` -> closed-centre overlap ``x_ov`` -> opening
  ``a = sign(x_v) max(0, |x_v| - x_ov) / (1 - x_ov)``. For ``a > 0`` the paths are
  P->A and B->T, for ``a < 0`` P->B and A->T.
- **Orifice.** ``Q = K_v a sign(dp) sqrt(|dp|)`` with ``K_v = Q_rated / sqrt(dp_rated)``
  (``Q = C_d w x_v sqrt(2 dp / rho)`` with ``C_d w sqrt(2/rho)`` lumped into ``K_v``),
  blended below ``dp_lam`` into a laminar law with a C1 join so that the flow gain stays
  finite at zero pressure drop. Closed lands leak ``C_l dp``; the piston seal leaks
  ``C_i (p_A - p_B)``.
- **Chambers.** ``dp/dt = beta / V(x) (Q_in - A dx/dt - Q_leak - Q_relief)`` with
  ``V_A = V_hose + A_A x`` and ``V_B = V_hose + A_B (s - x)`` (constant for motors); port
  relief valves open above ``p_relief`` with gain ``K_r``; pressures never fall below
  ``p_floor`` (cavitation / air release), clamped and counted.
- **Pump.** Pressure-compensated supply at ``p_working``; when the valves ask for more than
  ``Q_pump_max`` every valve's flow is scaled down by the same factor (flow sharing).
- **Force.** ``F = p_A A_A - p_B A_B - F_friction + F_cushion`` with seal friction
  ``(F_c + (F_s - F_c) exp(-(v / v_s)^2)) tanh(v / v_eps) + b v`` (Coulomb, Stribeck,
  viscous) and end-of-stroke cushions: damping ramping up over the last ``L_cush``.

The chamber update is linearly implicit in each chamber's own pressure (unconditionally
stable for the stiff orifice-volume time constant) at the plant's 1 ms step. The kernel is
one function over packed arrays, compiled by numba when it is installed (``bench/plant.py``
measures both).

Example
-------
>>> import hydrohaptic as hh
>>> from hydrohaptic.hydraulics import HydraulicSystem
>>> hs = HydraulicSystem.from_machine(hh.load_machine("excavator-20t"), dt=0.001)
>>> hs.names
('swing', 'boom', 'stick', 'bucket')
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from hydrohaptic.machine import Machine

F = TypeVar("F", bound=Callable[..., Any])

try:  # numba is optional: without it the same kernel runs as plain Python
    import numba

    def _jit(fn: F) -> F:
        return numba.njit(cache=True, fastmath=False)(fn)  # type: ignore[no-any-return]

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only where numba is missing
    HAVE_NUMBA = False

    def _jit(fn: F) -> F:
        return fn


# Column indices of the per-actuator parameter matrix P.
A_A, A_B, STROKE, V0_A, V0_B, K_V, C_LEAK, C_INT, F_C, F_S, B_VISC, L_MIN, IS_MOTOR = range(13)
N_PARAM = 13
# Global parameters G.
(G_BETA, G_PS, G_PT, G_PRELIEF, G_PFLOOR, G_DT, G_SPOOL_ALPHA, G_OVERLAP, G_QPUMP, G_DPLAM,
 G_KRELIEF, G_VS, G_VEPS, G_LCUSH, G_CCUSH) = range(15)
N_GLOBAL = 15
# State columns S.
S_PA, S_PB, S_XV, S_RELIEF, S_END, S_X, S_V, S_F = range(8)
N_STATE = 8
# Event counters.
EV_RELIEF, EV_CAVITATION, EV_ENDSTOP, EV_FLOW_LIMIT = range(4)
EVENT_NAMES = ("relief_open", "cavitation", "end_stop", "pump_flow_limit")


def orifice_root(dp: float, dp_lam: float) -> float:
    """sign(dp) sqrt(|dp|), blended into a laminar law below ``dp_lam`` (C1 join), sqrt(Pa).

    Below ``dp_lam``: ``dp / sqrt(dp_lam) (1.5 - 0.5 |dp| / dp_lam)``, which matches value
    and slope of the square root at ``|dp| = dp_lam``.
    """
    a = abs(dp)
    if a >= dp_lam:
        r = math.sqrt(a)
    else:
        r = a / math.sqrt(dp_lam) * (1.5 - 0.5 * a / dp_lam)
    return r if dp >= 0.0 else -r


def orifice_root_slope(dp: float, dp_lam: float) -> float:
    """d/d(dp) of :func:`orifice_root`, 1/sqrt(Pa)."""
    a = abs(dp)
    if a >= dp_lam:
        return 0.5 / math.sqrt(max(a, 1e-30))
    return (1.5 - a / dp_lam) / math.sqrt(dp_lam)


def seal_friction(v: float, F_c: float, F_s: float, b: float, v_s: float, v_eps: float) -> float:
    """Seal friction force (N, or N m for a motor) at velocity v (m/s or rad/s).

    Coulomb ``F_c``, static (breakaway) ``F_s`` with Stribeck velocity ``v_s``, viscous
    ``b``; ``tanh(v / v_eps)`` smooths the sign at rest.
    """
    return (F_c + (F_s - F_c) * math.exp(-((v / v_s) ** 2))) * math.tanh(v / v_eps) + b * v


_orifice_root = _jit(orifice_root)
_orifice_root_slope = _jit(orifice_root_slope)
_seal_friction = _jit(seal_friction)


def _hydraulic_step_py(
    P: NDArray[np.float64],
    G: NDArray[np.float64],
    S: NDArray[np.float64],
    buf: NDArray[np.float64],
    counters: NDArray[np.int64],
    index: NDArray[np.int64],
    u: NDArray[np.float64],
    ten_length: NDArray[np.float64],
    ten_velocity: NDArray[np.float64],
    qvel: NDArray[np.float64],
    ctrl: NDArray[np.float64],
) -> None:
    """Advance every actuator by one step G[G_DT] and write forces into ``ctrl``.

    ``index[i] = (source id, ctrl id)``: the tendon (cylinder) or dof (motor) that gives
    the actuator's position and velocity, and its MuJoCo actuator. ``buf`` is the delay
    ring (n, L) with the write slot in ``counters[4]``.
    """
    n = P.shape[0]
    L = buf.shape[1]
    k = counters[4]
    dt = G[G_DT]
    beta = G[G_BETA]
    ps = G[G_PS]
    pt = G[G_PT]
    dp_lam = G[G_DPLAM]
    overlap = G[G_OVERLAP]
    # 1. transport delay and spool; openings
    slot = k % L
    read = (k + 1) % L  # oldest entry: written L - 1 steps ago
    total_supply = 0.0
    for i in range(n):
        buf[i, slot] = u[i]
        u_del = buf[i, read]
        S[i, S_XV] += G[G_SPOOL_ALPHA] * (u_del - S[i, S_XV])
    counters[4] = k + 1
    # 2. positions, velocities, supply-side demand
    for i in range(n):
        src = index[i, 0]
        if P[i, IS_MOTOR] > 0.5:
            S[i, S_X] = 0.0
            S[i, S_V] = qvel[src]
        else:
            S[i, S_X] = ten_length[src] - P[i, L_MIN]
            S[i, S_V] = ten_velocity[src]
        xv = S[i, S_XV]
        a = abs(xv) - overlap
        if a > 0.0:
            p_load = S[i, S_PA] if xv > 0.0 else S[i, S_PB]
            total_supply += P[i, K_V] * a / (1.0 - overlap) * max(
                _orifice_root(ps - p_load, dp_lam), 0.0)
    scale = 1.0
    if total_supply > G[G_QPUMP]:
        scale = G[G_QPUMP] / total_supply
        counters[EV_FLOW_LIMIT] += 1
    # 3. chambers and force
    for i in range(n):
        pA = S[i, S_PA]
        pB = S[i, S_PB]
        xv = S[i, S_XV]
        a = abs(xv) - overlap
        opening = a / (1.0 - overlap) * scale if a > 0.0 else 0.0
        kv = P[i, K_V] * opening
        cl = P[i, C_LEAK]
        if xv > 0.0:
            QA = kv * _orifice_root(ps - pA, dp_lam)
            dQA = -kv * _orifice_root_slope(ps - pA, dp_lam)
            QB = -kv * _orifice_root(pB - pt, dp_lam)
            dQB = -kv * _orifice_root_slope(pB - pt, dp_lam)
        elif xv < 0.0 and opening > 0.0:
            QB = kv * _orifice_root(ps - pB, dp_lam)
            dQB = -kv * _orifice_root_slope(ps - pB, dp_lam)
            QA = -kv * _orifice_root(pA - pt, dp_lam)
            dQA = -kv * _orifice_root_slope(pA - pt, dp_lam)
        else:
            QA = 0.0
            dQA = 0.0
            QB = 0.0
            dQB = 0.0
        # leakage of the closed lands (both ports see supply and tank through the overlap)
        QA += cl * (ps - pA) - cl * (pA - pt)
        QB += cl * (ps - pB) - cl * (pB - pt)
        dQA -= 2.0 * cl
        dQB -= 2.0 * cl
        q_int = P[i, C_INT] * (pA - pB)
        x = S[i, S_X]
        v = S[i, S_V]
        stroke = P[i, STROKE]
        if P[i, IS_MOTOR] > 0.5:
            VA = P[i, V0_A]
            VB = P[i, V0_B]
        else:
            VA = P[i, V0_A] + P[i, A_A] * min(max(x, 0.0), stroke)
            VB = P[i, V0_B] + P[i, A_B] * min(max(stroke - x, 0.0), stroke)
        kr = G[G_KRELIEF]
        relief_A = kr * (pA - G[G_PRELIEF]) if pA > G[G_PRELIEF] else 0.0
        relief_B = kr * (pB - G[G_PRELIEF]) if pB > G[G_PRELIEF] else 0.0
        drA = kr if pA > G[G_PRELIEF] else 0.0
        drB = kr if pB > G[G_PRELIEF] else 0.0
        opened = 1.0 if (relief_A > 0.0 or relief_B > 0.0) else 0.0
        if opened > 0.0 and S[i, S_RELIEF] == 0.0:
            counters[EV_RELIEF] += 1
        S[i, S_RELIEF] = opened
        rateA = beta / VA * (QA - P[i, A_A] * v - q_int - relief_A)
        rateB = beta / VB * (QB + P[i, A_B] * v + q_int - relief_B)
        jacA = beta / VA * (dQA - P[i, C_INT] - drA)
        jacB = beta / VB * (dQB - P[i, C_INT] - drB)
        pA = pA + dt * rateA / (1.0 - dt * jacA)
        pB = pB + dt * rateB / (1.0 - dt * jacB)
        if pA < G[G_PFLOOR]:
            pA = G[G_PFLOOR]
            counters[EV_CAVITATION] += 1
        if pB < G[G_PFLOOR]:
            pB = G[G_PFLOOR]
            counters[EV_CAVITATION] += 1
        S[i, S_PA] = pA
        S[i, S_PB] = pB
        force = pA * P[i, A_A] - pB * P[i, A_B] - _seal_friction(
            v, P[i, F_C], P[i, F_S], P[i, B_VISC], G[G_VS], G[G_VEPS])
        if P[i, IS_MOTOR] < 0.5:
            lc = G[G_LCUSH]
            if lc > 0.0:
                if x < lc and v < 0.0:
                    force -= G[G_CCUSH] * v * min(1.0, 1.0 - x / lc)
                elif x > stroke - lc and v > 0.0:
                    force -= G[G_CCUSH] * v * min(1.0, 1.0 - (stroke - x) / lc)
            at_end = 1.0 if (x < 1e-3 or x > stroke - 1e-3) else 0.0
            if at_end > 0.0 and S[i, S_END] == 0.0:
                counters[EV_ENDSTOP] += 1
            S[i, S_END] = at_end
        S[i, S_F] = force
        ctrl[index[i, 1]] = force


hydraulic_step = _jit(_hydraulic_step_py)


@dataclass
class HydraulicSystem:
    """All actuators of a machine: packed parameters and state for the kernel.

    Attributes
    ----------
    names : tuple of str
        Actuators in joint order (e.g. swing, boom, stick, bucket).
    joint_index : (n,) int array
        Chain index of each actuator's joint.
    P, G : arrays
        Per-actuator and global parameters (see the column constants of this module).
    S : (n, N_STATE) array
        State: chamber pressures (Pa), spool, flags, last position/velocity/force.
    buf : (n, L) array
        Command delay ring, L = delay steps + 1.
    counters : (5,) int array
        Event counts (see ``EVENT_NAMES``) and the step counter.
    """

    names: tuple[str, ...]
    joint_index: NDArray[np.int64]
    is_motor: tuple[bool, ...]
    P: NDArray[np.float64]
    G: NDArray[np.float64]
    S: NDArray[np.float64]
    buf: NDArray[np.float64]
    counters: NDArray[np.int64]

    @classmethod
    def from_machine(cls, machine: Machine, dt: float = 0.001) -> HydraulicSystem:
        """Parameters from the machine description, time step ``dt`` (s)."""
        spec = machine.spec
        h = spec.hydraulics
        rows: list[tuple[int, str, bool, list[float]]] = []
        for cyl in spec.cylinders:
            geo = machine.cylinders[cyl.name]
            row = [0.0] * N_PARAM
            row[A_A] = geo.area_head
            row[A_B] = geo.area_rod
            row[STROKE] = cyl.stroke
            row[V0_A] = cyl.hose_volume
            row[V0_B] = cyl.hose_volume
            row[K_V] = cyl.rated_flow / math.sqrt(h.pressure_drop_rated)
            row[C_LEAK] = h.land_leakage
            row[C_INT] = h.internal_leakage
            row[F_C] = cyl.friction_coulomb
            row[F_S] = cyl.friction_static
            row[B_VISC] = cyl.friction_viscous
            row[L_MIN] = geo.length_min
            row[IS_MOTOR] = 0.0
            rows.append((geo.joint_index, cyl.name, False, row))
        for mot in spec.motors:
            row = [0.0] * N_PARAM
            row[A_A] = mot.displacement
            row[A_B] = mot.displacement
            row[STROKE] = 0.0
            row[V0_A] = mot.chamber_volume
            row[V0_B] = mot.chamber_volume
            row[K_V] = mot.rated_flow / math.sqrt(h.pressure_drop_rated)
            row[C_LEAK] = h.land_leakage
            row[C_INT] = h.internal_leakage
            row[F_C] = mot.friction_coulomb
            row[F_S] = mot.friction_static
            row[B_VISC] = mot.friction_viscous
            row[IS_MOTOR] = 1.0
            rows.append((machine.joint_names.index(mot.joint), mot.name, True, row))
        rows.sort(key=lambda r: r[0])
        G = np.zeros(N_GLOBAL)
        G[G_BETA] = h.bulk_modulus
        G[G_PS] = spec.supply.p_working
        G[G_PT] = spec.supply.p_tank
        G[G_PRELIEF] = spec.supply.p_relief
        G[G_PFLOOR] = h.p_floor
        G[G_DT] = dt
        G[G_SPOOL_ALPHA] = 1.0 - math.exp(-dt / h.spool_time_constant)
        G[G_OVERLAP] = h.spool_overlap
        G[G_QPUMP] = h.pump_flow_max
        G[G_DPLAM] = h.laminar_pressure
        G[G_KRELIEF] = h.relief_gain
        G[G_VS] = h.stribeck_velocity
        G[G_VEPS] = h.friction_smoothing_velocity
        G[G_LCUSH] = h.cushion_length
        G[G_CCUSH] = h.cushion_damping
        n = len(rows)
        delay_steps = int(round(h.transport_delay / dt))
        S = np.zeros((n, N_STATE))
        S[:, S_PA] = spec.supply.p_tank
        S[:, S_PB] = spec.supply.p_tank
        return cls(
            names=tuple(r[1] for r in rows),
            joint_index=np.array([r[0] for r in rows], dtype=np.int64),
            is_motor=tuple(r[2] for r in rows),
            P=np.array([r[3] for r in rows], dtype=float),
            G=G,
            S=S,
            buf=np.zeros((n, delay_steps + 1)),
            counters=np.zeros(5, dtype=np.int64),
        )

    @property
    def n(self) -> int:
        """Number of actuators."""
        return len(self.names)

    @property
    def delay_steps(self) -> int:
        """Command transport delay in steps."""
        return int(self.buf.shape[1] - 1)

    def reset(self, p_A: NDArray[np.float64], p_B: NDArray[np.float64]) -> None:
        """Set chamber pressures (Pa), centre the spools, empty the delay line."""
        self.S[:] = 0.0
        self.S[:, S_PA] = p_A
        self.S[:, S_PB] = p_B
        self.buf[:] = 0.0
        self.counters[:] = 0

    def holding_pressures(
        self, i: int, force: float, p_low: float
    ) -> tuple[float, float]:
        """Chamber pressures (Pa) giving actuator ``i`` the net force ``force`` (N or N m)
        with the lower chamber at ``p_low``."""
        A, B = self.P[i, A_A], self.P[i, A_B]
        if force >= 0.0:
            return (force + p_low * B) / A, p_low
        return p_low, (p_low * A - force) / B

    def valve_flow_gain(self, i: int) -> float:
        """K_v of actuator i, m^3/s per sqrt(Pa) at full opening."""
        return float(self.P[i, K_V])
