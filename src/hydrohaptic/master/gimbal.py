"""Seed 001's 2-DOF force-feedback gimbal joystick (Park et al., section 2).

Kinematics
----------
Link lengths (eq. 1): l1 = 95 mm, l2 = 45.24 mm, l3 = 146 mm, l4 = 137.34 mm. The lever
from the reference frame to the end-point is the third side of the triangle of l3 and l4
that meet at 156 deg (eq. 2, law of cosines)::

    r = sqrt(l3² + l4² − 2 l3 l4 cos 156°) = 277.154 mm   (the paper rounds to 277.15)

l1 and l2 (the yoke offsets of the paper's Fig. 3, not in the text) do not enter r; they
are kept as :data:`L1`, :data:`L2`.

Spherical to Cartesian (eq. 3), with the 25 deg mounting offset of both axes::

    x =  r cos(α − 25°) sin(β − 25°)
    y = −r sin(α − 25°)
    z =  r cos(α − 25°) cos(β − 25°)

over the workspace −25° <= α, β <= 25°. :func:`jacobian` is ∂(x, y, z)/∂(α, β, r):
rows x, y, z; columns α, β (per radian), r (per metre). With that column order its
determinant is **+** r² cos(α − 25°) (eq. 4, same sign as the paper; swapping two
columns flips it), zero at α = −65° and α = 115°, outside the workspace.

Control (eq. 5-8)
-----------------
The motors render a spring return as a PD law about β_ref = 0 (eq. 5-6),
F_s = −K_p β − K_d β̇, applied to both axes here. In contact the slave's virtual position
error e_v = −α_v (α_v: how far the environment holds the slave from the commanded pose,
expressed in handle angle) gives the reflected torque F_f = K_f e_v (eq. 7), and
F = F_s + F_f; with K_f = K_p, F = −K_p(β + α_v) − K_d β̇ (eq. 8): contact moves the
spring's rest point. (The paper writes the virtual error with the symbol α, which also
names a joystick axis; here it is ``theta_v`` per axis.)

Limits: two DC motors through compound gearing; the axis torque limit is
min(N η τ_motor_max, τ_gear_max). Motor, gear and inertia figures are assumptions (the
seed gives none): τ_motor_max = 0.12 N m, N = 20, η = 0.8, τ_gear_max = 1.5 N m, axis
inertia 3e-3 kg m², viscous friction 2e-3 N m s/rad.

Example
-------
>>> import math
>>> from hydrohaptic.master import GimbalJoystick, gimbal
>>> round(gimbal.R * 1e3, 2)
277.15
>>> J = gimbal.jacobian(0.0, 0.0, gimbal.R)
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from hydrohaptic.master.base import AxisLimits, Impedance, MasterDevice, MasterState

#: Link lengths of eq. 1, m.
L1 = 95.0e-3
L2 = 45.24e-3
L3 = 146.0e-3
L4 = 137.34e-3
#: Angle between l3 and l4 in eq. 2, rad.
LEVER_ANGLE = math.radians(156.0)
#: Lever length r of eq. 2, m (277.154 mm).
R = math.sqrt(L3**2 + L4**2 - 2.0 * L3 * L4 * math.cos(LEVER_ANGLE))
#: Mounting offset of both axes in eq. 3, rad.
OFFSET = math.radians(25.0)
#: Workspace half-range of α and β, rad.
WORKSPACE = math.radians(25.0)
#: Singular α (eq. 4 zero), rad: −65 deg and 115 deg.
SINGULAR_ALPHA = (OFFSET - math.pi / 2.0, OFFSET + math.pi / 2.0)

#: Motor torque limit, N m (assumption).
MOTOR_TORQUE_MAX = 0.12
#: Compound gear ratio (assumption).
GEAR_RATIO = 20.0
#: Gear efficiency (assumption).
GEAR_EFFICIENCY = 0.8
#: Gear output torque limit, N m (assumption).
GEAR_TORQUE_MAX = 1.5
#: Axis inertia, lever plus reflected motor rotor, kg m^2 (assumption).
AXIS_INERTIA = 3.0e-3
#: Viscous friction of each axis, N m s/rad (assumption).
AXIS_FRICTION = 2.0e-3


def lever_length(l3: float = L3, l4: float = L4, angle: float = LEVER_ANGLE) -> float:
    """Eq. 2: r = sqrt(l3² + l4² − 2 l3 l4 cos(angle)), m."""
    return math.sqrt(l3 * l3 + l4 * l4 - 2.0 * l3 * l4 * math.cos(angle))


def cartesian(alpha: float, beta: float, r: float = R) -> tuple[float, float, float]:
    """Eq. 3: handle end-point (x, y, z) in the joystick reference frame, m.

    Parameters
    ----------
    alpha, beta : float
        Axis angles, rad (workspace ±25°).
    r : float
        Lever length, m.
    """
    a = alpha - OFFSET
    b = beta - OFFSET
    ca, sa = math.cos(a), math.sin(a)
    return (r * ca * math.sin(b), -r * sa, r * ca * math.cos(b))


def jacobian(alpha: float, beta: float, r: float = R) -> list[list[float]]:
    """3x3 Jacobian ∂(x, y, z)/∂(α, β, r) of eq. 3.

    Returns
    -------
    list of 3 rows [∂/∂α, ∂/∂β, ∂/∂r]: m/rad, m/rad, dimensionless.
    Its determinant is +r² cos(α − 25°) (eq. 4).
    """
    a = alpha - OFFSET
    b = beta - OFFSET
    ca, sa = math.cos(a), math.sin(a)
    cb, sb = math.cos(b), math.sin(b)
    return [
        [-r * sa * sb, r * ca * cb, ca * sb],
        [-r * ca, 0.0, -sa],
        [-r * sa * cb, -r * ca * sb, ca * cb],
    ]


def det3(J: Sequence[Sequence[float]]) -> float:
    """Determinant of a 3x3 matrix given as rows."""
    return (J[0][0] * (J[1][1] * J[2][2] - J[1][2] * J[2][1])
            - J[0][1] * (J[1][0] * J[2][2] - J[1][2] * J[2][0])
            + J[0][2] * (J[1][0] * J[2][1] - J[1][1] * J[2][0]))


def jacobian_determinant(alpha: float, r: float = R) -> float:
    """Eq. 4: det J = r² cos(α − 25°), m²."""
    return r * r * math.cos(alpha - OFFSET)


def axis_torque_limit(
    motor_torque_max: float = MOTOR_TORQUE_MAX,
    gear_ratio: float = GEAR_RATIO,
    efficiency: float = GEAR_EFFICIENCY,
    gear_torque_max: float = GEAR_TORQUE_MAX,
) -> float:
    """Axis torque limit min(N η τ_motor_max, τ_gear_max), N m."""
    return min(gear_ratio * efficiency * motor_torque_max, gear_torque_max)


class GimbalJoystick(MasterDevice):
    """Seed 001's 2-DOF joystick: axes ``alpha``, ``beta`` (rad), PD spring return.

    The rendered stiffness and damping are the PD gains K_p (N m/rad) and K_d
    (N m s/rad) of eq. 6; the inertia is physical (not programmable). The scheme's
    feedback enters as ``f_fb = K_f θ_v`` (eq. 7-8), see :meth:`feedback_for_error`.

    Parameters
    ----------
    K_p : float
        Spring-return gain, N m/rad.
    K_d : float
        Damping gain, N m s/rad.
    K_f : float, optional
        Reflected-force gain of eq. 7, N m/rad; default K_p (the paper's choice, eq. 8).
    r : float
        Lever length, m (eq. 2).
    inertia : float
        Axis inertia, kg m².
    friction : float
        Viscous friction, N m s/rad.
    torque_max : float, optional
        Axis torque limit, N m; default :func:`axis_torque_limit`.
    rate_hz : float
    """

    def __init__(
        self,
        K_p: float = 1.5,
        K_d: float = 0.02,
        *,
        K_f: float | None = None,
        r: float = R,
        inertia: float = AXIS_INERTIA,
        friction: float = AXIS_FRICTION,
        torque_max: float | None = None,
        rate_hz: float = 1000.0,
    ) -> None:
        tmax = axis_torque_limit() if torque_max is None else float(torque_max)
        limits = [AxisLimits(-WORKSPACE, WORKSPACE, tmax)] * 2
        imp = Impedance([inertia] * 2, [K_d] * 2, [K_p] * 2)
        super().__init__(("alpha", "beta"), limits, imp, [inertia] * 2, rate_hz=rate_hz,
                         programmable_mass=False)
        if not (math.isfinite(r) and r > 0.0):
            raise ValueError(f"r must be finite and > 0, got {r}")
        if not (math.isfinite(friction) and friction >= 0.0):
            raise ValueError(f"friction must be finite and >= 0, got {friction}")
        self.r = float(r)
        self.friction = float(friction)
        self.K_f = float(K_p if K_f is None else K_f)
        self.torque_max = tmax

    @property
    def name(self) -> str:
        """``"gimbal"``."""
        return "gimbal"

    @property
    def K_p(self) -> list[float]:
        """Spring-return gains per axis, N m/rad (the rendered stiffness)."""
        return self.stiffness

    @property
    def K_d(self) -> list[float]:
        """Damping gains per axis, N m s/rad."""
        return self.damping

    def extra_force(self, state: MasterState, i: int) -> float:
        """Viscous friction of the gear train, N m."""
        return -self.friction * state.xd[i]

    def spring_return_torque(self, theta: float, theta_dot: float, i: int = 1) -> float:
        """Eq. 5-6 on axis ``i``: F_s = K_p e + K_d ė with e = −θ, N m."""
        return -self.stiffness[i] * theta - self.damping[i] * theta_dot

    def reflected_torque(self, theta_v: float) -> float:
        """Eq. 7: F_f = K_f e_v with e_v = −θ_v, N m."""
        return -self.K_f * theta_v

    def total_torque(self, theta: float, theta_dot: float, theta_v: float, i: int = 1) -> float:
        """Eq. 7-8: F = F_s + F_f (before the torque limit), N m."""
        return self.spring_return_torque(theta, theta_dot, i) + self.reflected_torque(theta_v)

    def feedback_for_error(self, theta_v: Sequence[float]) -> list[float]:
        """``f_fb`` for :meth:`step` that renders eq. 7 for virtual errors θ_v (rad)."""
        return [self.K_f * t for t in theta_v]

    def handle_position(self, state: MasterState) -> tuple[float, float, float]:
        """End-point of the lever (eq. 3) for the state's angles, m."""
        return cartesian(state.x[0], state.x[1], self.r)

    def generalized_force(
        self, alpha: float, beta: float, F: Sequence[float]
    ) -> tuple[float, float, float]:
        """J^T F: a force F (N) at the end-point as (τ_α, τ_β in N m, f_r in N)."""
        J = jacobian(alpha, beta, self.r)
        return (
            J[0][0] * F[0] + J[1][0] * F[1] + J[2][0] * F[2],
            J[0][1] * F[0] + J[1][1] * F[1] + J[2][1] * F[2],
            J[0][2] * F[0] + J[1][2] * F[1] + J[2][2] * F[2],
        )
