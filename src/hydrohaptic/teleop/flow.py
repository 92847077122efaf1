"""Inverse flow model: desired cylinder velocity -> normalised valve command.

A proportional directional valve meters oil into one chamber of a cylinder through a
sharp-edged orifice (meter-in edge; the meter-out edge and the load are lumped into a
nominal pressure drop across it)::

    Q = C_d w x_v sqrt(2 Δp / ρ)                                      (orifice equation)

with C_d the discharge coefficient, w the area gradient (port width, m), x_v the spool
stroke (m), Δp the pressure drop across the metering edge (Pa) and ρ the oil density.
Extending, the flow enters the head side (Q = A_head v); retracting, the rod side
(Q = A_rod |v|). The normalised command is

    u = sign(v) · Q / (C_d w x_max sqrt(2 Δp_nom / ρ)),    clipped to [−1, 1],

then mapped across the spool overlap (dead zone) u_db: u_cmd = sign(u)(u_db + (1 − u_db)|u|).

Defaults and their sources: C_d = 0.61 (sharp-edged orifice, turbulent flow: Merritt,
*Hydraulic Control Systems*, Wiley 1967, ch. 3: 0.6-0.65); ρ = 870 kg/m³ (ISO VG 46
mineral oil at about 40 °C); Δp_nom = p_supply/3 by default, the load pressure of 2/3 of
supply at which a valve-controlled actuator transfers the most power (Merritt 1967,
ch. 5). The spool stroke x_max = 5 mm is an assumption; only the product w x_max matters,
and :func:`size_valve` sets w from a rated flow. These parameters are explicit so the
hydraulics model of the plant can be built from the same :class:`ValveParams`.

Example
-------
>>> v = ValveParams.sized(q_rated=3.0e-3, dp_nominal=10e6)
>>> round(valve_command(0.1, 0.02, 0.01, v), 4)
0.6667
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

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


def valve_command(
    v_cyl: float,
    area_head: float,
    area_rod: float,
    valve: ValveParams,
    dp: float | None = None,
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

    Returns
    -------
    float
        u, clipped to [−1, 1]; 0 for a non-finite input (the valve is closed).
    """
    if not (math.isfinite(v_cyl) and (dp is None or math.isfinite(dp))):
        return 0.0
    if v_cyl == 0.0:
        return 0.0
    dp_eff = valve.dp_nominal if dp is None else max(dp, 1e-3 * valve.dp_nominal)
    q = (area_head if v_cyl > 0.0 else area_rod) * abs(v_cyl)
    q_full = valve.C_d * valve.w * valve.x_max * math.sqrt(2.0 * dp_eff / valve.rho)
    u = min(q / q_full, 1.0)
    u = valve.u_deadband + (1.0 - valve.u_deadband) * u
    return u if v_cyl > 0.0 else -u


def flow_ratio(
    v_cyl: float, area_head: float, area_rod: float, valve: ValveParams, dp: float | None = None
) -> float:
    """Unclipped |Q| / Q_full: the fraction of full stroke a cylinder velocity needs.

    Above 1 the valve cannot deliver ``v_cyl`` at the pressure drop ``dp`` (Pa, default
    nominal); coordinated control uses it to slow all joints down together.
    """
    if not math.isfinite(v_cyl):
        return 0.0
    dp_eff = valve.dp_nominal if dp is None else max(dp, 1e-3 * valve.dp_nominal)
    q = (area_head if v_cyl > 0.0 else area_rod) * abs(v_cyl)
    return q / (valve.C_d * valve.w * valve.x_max * math.sqrt(2.0 * dp_eff / valve.rho))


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
