"""Valve flow model: the orifice equation and its inverse (valve command for a wanted rate).

The one inverse flow model of the toolkit: the coordinated controller
(:mod:`hydrohaptic.teleop.coordinated`, reference and compiled step) and the open-loop
inputs (:func:`hydrohaptic.sim.inputs.joint_rate_to_valve`) both use it;
:mod:`hydrohaptic.teleop.flow` re-exports it. Each formula is written twice, side by side:
a reference function readable like the equations (on :class:`ValveParams`) and a
plain-float kernel compiled with ``hydrohaptic.hydraulics._jit`` for the compiled
controller; ``tests/test_valve_flow.py`` checks that they agree on random inputs.

A proportional directional valve meters oil into one chamber of a cylinder through a
sharp-edged orifice::

    Q = C_d w x_v sqrt(2 Δp / ρ) = K_v a sqrt(Δp)                    (orifice equation)

with C_d the discharge coefficient, w the area gradient (port width, m), x_v the spool
stroke (m), Δp the pressure drop across the metering edge (Pa), ρ the oil density,
a = x_v / x_max the opening and K_v = C_d w x_max sqrt(2 / ρ) the flow coefficient (the
plant's ``K_v`` of :mod:`hydrohaptic.hydraulics`). Extending, the flow enters the head
side (Q = A_head v); retracting, the rod side (Q = A_rod |v|). The inverse, for a wanted
extension rate v (m/s):

1. **Opening** (orifice equation inverted): a = A_in |v| / Q_full with the flow through
   the fully open edge Q_full = C_d w x_max sqrt(2 Δp / ρ). Δp is

   - the nominal drop Δp_nom (:func:`valve_command`; a measured drop may be passed to
     compensate the load, floored at 10^-3 Δp_nom), or
   - the steady drop across the meter-in land of a critical-centre spool at the present
     load (:func:`valve_command_at_load`): meter-in and meter-out lands at one opening
     and the force balance F = p_head A_head - p_rod A_rod give
     Δp_in = A_in^2 (A_head p_s - A_rod p_t - F) / (A_head^3 + A_rod^3) extending and
     Δp_in = A_in^2 (F - A_head p_t + A_rod p_s) / (A_head^3 + A_rod^3) retracting
     (:func:`meter_in_drop`); with no drop left (Δp_in <= 0) the valve opens fully.

2. **Stroke** across the closed-centre spool overlap u_db (the land opens by
   (|u| - u_db) / (1 - u_db), :mod:`hydrohaptic.hydraulics`), saturated at full stroke
   (:func:`spool_stroke`)::

       |u| = min(u_db s + (1 - u_db) a, 1),   u = sign(v) |u|

   with s = 1 (the exact inverse: any non-zero rate gets at least u_db) or, with a
   smoothing width ε > 0, s = tanh(a / ε) (no command step where the rate passes through
   zero; the open-loop joint servo uses ε = 0.01).

A non-finite input gives u = 0 (the valve closed).

Defaults and their sources: C_d = 0.61 (sharp-edged orifice, turbulent flow: Merritt,
*Hydraulic Control Systems*, Wiley 1967, ch. 3: 0.6-0.65); ρ = 870 kg/m³ (ISO VG 46
mineral oil at about 40 °C); Δp_nom = p_supply/3 in :func:`default_valves`, the load
pressure of 2/3 of supply at which a valve-controlled actuator transfers the most power
(Merritt 1967, ch. 5). The spool stroke x_max = 5 mm is an assumption; only the product
w x_max matters, and :meth:`ValveParams.sized` sets w from a rated flow.

Example
-------
>>> v = ValveParams.sized(q_rated=3.0e-3, dp_nominal=10e6)
>>> round(valve_command(0.1, 0.02, 0.01, v), 4)
0.6667
>>> valve_command_kernel(0.1, 0.02, 0.01, v.full_flow(), 0.0, 0.0) == valve_command(
...     0.1, 0.02, 0.01, v)
True
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

from hydrohaptic.hydraulics import _jit

if TYPE_CHECKING:
    from hydrohaptic.machine import Machine

#: Discharge coefficient of a sharp-edged spool orifice (Merritt 1967).
C_D = 0.61
#: Density of ISO VG 46 mineral oil, kg/m^3.
RHO_OIL = 870.0
#: Spool stroke, m (assumption).
X_MAX = 5.0e-3


def orifice_flow(C_d: float, area: float, dp: float, rho: float = RHO_OIL) -> float:
    """Orifice equation Q = C_d A sqrt(2 |Δp| / ρ) sign(Δp), m^3/s.

    Parameters
    ----------
    C_d : float
        Discharge coefficient.
    area : float
        Open area w x_v, m^2.
    dp : float
        Pressure drop, Pa (negative gives reverse flow).
    rho : float
        Oil density, kg/m^3.
    """
    return math.copysign(C_d * area * math.sqrt(2.0 * abs(dp) / rho), dp)


@dataclass(frozen=True)
class ValveParams:
    """Metering-edge parameters of one valve section.

    Attributes
    ----------
    w : float
        Area gradient (port width), m.
    x_max : float
        Spool stroke at u = 1, m.
    dp_nominal : float
        Nominal pressure drop across the metering edge, Pa.
    C_d : float
        Discharge coefficient.
    rho : float
        Oil density, kg/m^3.
    u_deadband : float
        Spool overlap as a fraction of the stroke (0 for a zero-lap valve).
    """

    w: float
    x_max: float = X_MAX
    dp_nominal: float = 10.0e6
    C_d: float = C_D
    rho: float = RHO_OIL
    u_deadband: float = 0.0

    def __post_init__(self) -> None:
        for name in ("w", "x_max", "dp_nominal", "C_d", "rho"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"ValveParams.{name} must be finite and > 0, got {v}")
        if not (0.0 <= self.u_deadband < 1.0):
            raise ValueError(f"u_deadband must be in [0, 1), got {self.u_deadband}")

    @property
    def q_max(self) -> float:
        """Flow at full stroke and the nominal pressure drop, m^3/s."""
        return orifice_flow(self.C_d, self.w * self.x_max, self.dp_nominal, self.rho)

    @property
    def k_v(self) -> float:
        """Flow coefficient K_v = C_d w x_max sqrt(2 / ρ), m^3/(s sqrt(Pa)): Q = K_v a sqrt(Δp)."""
        return self.C_d * self.w * self.x_max * math.sqrt(2.0 / self.rho)

    def full_flow(self, dp: float | None = None) -> float:
        """Q_full = C_d w x_max sqrt(2 Δp / ρ): flow through the fully open edge at the
        pressure drop ``dp`` (Pa, > 0; default ``dp_nominal``), m^3/s."""
        dp_ = self.dp_nominal if dp is None else dp
        return self.C_d * self.w * self.x_max * math.sqrt(2.0 * dp_ / self.rho)

    @classmethod
    def sized(
        cls,
        q_rated: float,
        dp_nominal: float,
        *,
        x_max: float = X_MAX,
        C_d: float = C_D,
        rho: float = RHO_OIL,
        u_deadband: float = 0.0,
    ) -> ValveParams:
        """A valve passing ``q_rated`` (m^3/s) at full stroke and ``dp_nominal`` (Pa)."""
        if not (math.isfinite(q_rated) and q_rated > 0.0):
            raise ValueError(f"q_rated must be finite and > 0, got {q_rated}")
        w = q_rated / (C_d * x_max * math.sqrt(2.0 * dp_nominal / rho))
        return cls(w=w, x_max=x_max, dp_nominal=dp_nominal, C_d=C_d, rho=rho,
                   u_deadband=u_deadband)

    def with_dp(self, dp_nominal: float) -> ValveParams:
        """Copy with another nominal pressure drop, Pa."""
        return replace(self, dp_nominal=dp_nominal)


# ---------------------------------------------------------------------------------------
# reference: the equations
# ---------------------------------------------------------------------------------------


def spool_stroke(opening: float, u_deadband: float, smooth: float = 0.0) -> float:
    """Spool stroke |u| in [0, 1] that gives the land ``opening`` a >= 0 (fraction of the
    full port area; above 1 the valve saturates): min(u_db s + (1 - u_db) a, 1).

    Parameters
    ----------
    opening : float
        Needed opening a (from :func:`flow_ratio`).
    u_deadband : float
        Spool overlap u_db, fraction of the stroke.
    smooth : float
        Smoothing width ε of the overlap: 0 crosses it at once (s = 1), ε > 0 crosses it
        as s = tanh(a / ε).
    """
    crossed = 1.0 if smooth == 0.0 else math.tanh(opening / smooth)
    return min(u_deadband * crossed + (1.0 - u_deadband) * opening, 1.0)


def flow_ratio(
    v_cyl: float, area_head: float, area_rod: float, valve: ValveParams, dp: float | None = None
) -> float:
    """Unclipped opening a = |Q| / Q_full: the fraction of full stroke a cylinder velocity
    needs (past the overlap).

    Above 1 the valve cannot deliver ``v_cyl`` (m/s) at the pressure drop ``dp`` (Pa,
    default nominal; floored at 10^-3 of it); coordinated control uses it to slow all
    joints down together. 0 for a non-finite ``v_cyl``.
    """
    if not math.isfinite(v_cyl):
        return 0.0
    dp_eff = valve.dp_nominal if dp is None else max(dp, 1e-3 * valve.dp_nominal)
    q = (area_head if v_cyl > 0.0 else area_rod) * abs(v_cyl)
    return q / valve.full_flow(dp_eff)


def valve_command(
    v_cyl: float,
    area_head: float,
    area_rod: float,
    valve: ValveParams,
    dp: float | None = None,
    *,
    smooth: float = 0.0,
) -> float:
    """Normalised valve command u in [−1, 1] for a desired cylinder velocity.

    Parameters
    ----------
    v_cyl : float
        Desired extension rate, m/s (positive extends).
    area_head, area_rod : float
        Head-side and rod-side (annulus) areas, m^2.
    valve : ValveParams
    dp : float, optional
        Pressure drop across the metering edge, Pa; default ``valve.dp_nominal``. Pass
        the measured supply minus load pressure to compensate the load.
    smooth : float
        Smoothing width of the overlap inverse (:func:`spool_stroke`); 0: exact.

    Returns
    -------
    float
        u, clipped to [−1, 1]; 0 for a non-finite input (the valve is closed).
    """
    if not (math.isfinite(v_cyl) and (dp is None or math.isfinite(dp))):
        return 0.0
    if v_cyl == 0.0:
        return 0.0
    a = flow_ratio(v_cyl, area_head, area_rod, valve, dp)
    u = spool_stroke(a, valve.u_deadband, smooth)
    return u if v_cyl > 0.0 else -u


def meter_in_drop(
    v_cyl: float, area_head: float, area_rod: float, p_head: float, p_rod: float,
    p_supply: float, p_tank: float,
) -> float:
    """Steady pressure drop across the meter-in land of a critical-centre spool, Pa.

    Both lands open alike, so Δp_out = (A_out / A_in)^2 Δp_in; with the chambers at
    p_s - Δp_in and p_t + Δp_out the force balance against the present load
    F = p_head A_head - p_rod A_rod (N) gives
    Δp_in = A_in^2 (A_head p_s - A_rod p_t - F) / (A_head^3 + A_rod^3) extending
    (v_cyl >= 0, A_in = A_head) and A_in^2 (F - A_head p_t + A_rod p_s) / (A_head^3 +
    A_rod^3) retracting (A_in = A_rod). Pressures in Pa, areas in m^2; <= 0: the load
    leaves no pressure to drive the flow.
    """
    force = p_head * area_head - p_rod * area_rod
    if v_cyl >= 0.0:
        drive, area_in = area_head * p_supply - area_rod * p_tank - force, area_head
    else:
        drive, area_in = force - area_head * p_tank + area_rod * p_supply, area_rod
    return area_in**2 * drive / (area_head**3 + area_rod**3)


def valve_command_at_load(
    v_cyl: float, area_head: float, area_rod: float, valve: ValveParams, p_head: float,
    p_rod: float, p_supply: float, p_tank: float, *, smooth: float = 0.0,
) -> float:
    """Valve command u in [−1, 1] for a desired cylinder velocity at the measured load.

    As :func:`valve_command` with the pressure drop across the meter-in land taken from
    the chamber pressures (:func:`meter_in_drop`, both lands of the critical-centre spool
    in steady flow) instead of a nominal one: a lowering load needs far less opening.
    With no drop left the valve opens fully (±1). Velocity in m/s, areas in m^2,
    pressures in Pa; 0 for a non-finite input.
    """
    if v_cyl == 0.0 or not all(math.isfinite(x) for x in (v_cyl, p_head, p_rod, p_supply,
                                                           p_tank)):
        return 0.0
    dp_in = meter_in_drop(v_cyl, area_head, area_rod, p_head, p_rod, p_supply, p_tank)
    if dp_in <= 0.0:
        return math.copysign(1.0, v_cyl)
    q = (area_head if v_cyl > 0.0 else area_rod) * abs(v_cyl)
    u = spool_stroke(q / valve.full_flow(dp_in), valve.u_deadband, smooth)
    return u if v_cyl > 0.0 else -u


def cylinder_velocity(
    u: float, area_head: float, area_rod: float, valve: ValveParams, dp: float | None = None
) -> float:
    """Forward model, the inverse of :func:`valve_command` inside the dead zone's exterior.

    Returns the extension rate (m/s) a command u in [−1, 1] gives at pressure drop ``dp``.
    """
    a = abs(u)
    if a <= valve.u_deadband:
        return 0.0
    opening = (min(a, 1.0) - valve.u_deadband) / (1.0 - valve.u_deadband)
    dp_eff = valve.dp_nominal if dp is None else dp
    q = orifice_flow(valve.C_d, valve.w * valve.x_max * opening, dp_eff, valve.rho)
    return q / area_head if u > 0.0 else -q / area_rod


# ---------------------------------------------------------------------------------------
# kernels: the same model on plain floats, compiled (numba through _jit; plain Python
# where numba is missing). Q_full (or K_v) comes precomputed, so a caller with the plant's
# K_v and rated drop (hydrohaptic.sim.inputs) and one with ValveParams share them.
# ---------------------------------------------------------------------------------------


def _flow_ratio_scalar(v: float, area_head: float, area_rod: float, q_full: float) -> float:
    if not math.isfinite(v):
        return 0.0
    return (area_head if v > 0.0 else area_rod) * abs(v) / q_full


#: :func:`flow_ratio` on floats: ``(v, area_head, area_rod, q_full)``, Q_full = flow
#: through the fully open edge at the pressure drop meant (m^3/s).
flow_ratio_kernel = _jit(_flow_ratio_scalar)


def _spool_stroke_scalar(opening: float, u_db: float, smooth: float) -> float:
    s = 1.0 if smooth == 0.0 else math.tanh(opening / smooth)
    return min((1.0 - u_db) * opening + u_db * s, 1.0)


#: :func:`spool_stroke` on floats: ``(opening, u_db, smooth)``.
spool_stroke_kernel = _jit(_spool_stroke_scalar)


def _valve_command_scalar(v: float, area_head: float, area_rod: float, q_full: float,
                          u_db: float, smooth: float) -> float:
    if not math.isfinite(v) or v == 0.0:
        return 0.0
    u = spool_stroke_kernel(flow_ratio_kernel(v, area_head, area_rod, q_full), u_db, smooth)
    return u if v > 0.0 else -u


#: :func:`valve_command` on floats: ``(v, area_head, area_rod, q_full, u_db, smooth)``
#: (m/s, m^2, m^2, m^3/s, -, -); Q_full = :meth:`ValveParams.full_flow` at the drop meant.
valve_command_kernel = _jit(_valve_command_scalar)


def _valve_command_at_load_scalar(v: float, area_head: float, area_rod: float, k_v: float,
                                  p_head: float, p_rod: float, p_s: float, p_t: float,
                                  u_db: float, smooth: float) -> float:
    if not math.isfinite(v) or v == 0.0:
        return 0.0
    force = p_head * area_head - p_rod * area_rod
    if v >= 0.0:
        drive = area_head * p_s - area_rod * p_t - force
    else:
        drive = force - area_head * p_t + area_rod * p_s
    if not math.isfinite(drive):
        return 0.0
    if drive <= 0.0:
        return 1.0 if v > 0.0 else -1.0
    # A_in |v| / (K_v sqrt(Δp_in)) with A_in cancelled (** 3.0: the same pow() compiled
    # as in Python, where an integer power is multiplied out and rounds otherwise)
    opening = abs(v) * math.sqrt((area_head ** 3.0 + area_rod ** 3.0) / drive) / k_v
    u = spool_stroke_kernel(opening, u_db, smooth)
    return u if v > 0.0 else -u


#: :func:`valve_command_at_load` on floats: ``(v, area_head, area_rod, k_v, p_head, p_rod,
#: p_s, p_t, u_db, smooth)`` (m/s, m^2, m^2, m^3/(s sqrt(Pa)), Pa x 4, -, -).
valve_command_at_load_kernel = _jit(_valve_command_at_load_scalar)


# ---------------------------------------------------------------------------------------
# sizing
# ---------------------------------------------------------------------------------------


def default_valves(
    machine: Machine, dp_nominal: float | None = None, samples: int = 91
) -> dict[str, ValveParams]:
    """Valves sized so that u = 1 drives each joint at its rated velocity.

    Each cylinder's rated flow is A_head · ω_max · max|dl/dq| over the joint range (the
    extension speed that reaches the joint's velocity limit where the moment arm is
    largest), at ``dp_nominal`` (default a third of ``spec.supply.p_working``). The sizing
    rule is an assumption of this toolkit, not a catalogue figure.
    """
    dp = machine.spec.supply.p_working / 3.0 if dp_nominal is None else float(dp_nominal)
    omega = joint_velocity_limits(machine)
    valves: dict[str, ValveParams] = {}
    for name, geo in machine.cylinders.items():
        j = geo.joint_index
        lo, hi = float(machine.lower[j]), float(machine.upper[j])
        arm = max(abs(geo.moment_arm(lo + (hi - lo) * k / (samples - 1)))
                  for k in range(samples))
        q_rated = geo.area_head * omega[j] * arm
        valves[name] = ValveParams.sized(q_rated, dp)
    return valves


def joint_velocity_limits(machine: Machine) -> list[float]:
    """Rate limit of every moving joint in chain order, rad/s (from the description)."""
    by_name: dict[str, float] = {}
    for link in machine.spec.links:
        joint = getattr(link, "joint", None)
        if joint is not None:
            by_name[joint.name] = float(joint.velocity)
    return [by_name.get(n, 1.0) for n in machine.joint_names]
