"""Common model of a force-reflecting master device.

A master is a handle with ``dof`` generalised axes (metres for translations, radians for
rotations), stepped at a declared rate (1 kHz by default) from an explicit
:class:`MasterState`. Each step takes the force the hand puts on the handle and the
feedback force the teleoperation scheme asks for, and integrates

    m ẍ + B_c ẋ + K_c x = f_hand − f_fb + f_stop

per axis (seed 000 section 3, the master of its Fig. 4), where ``m, B_c, K_c`` are the
impedance the device renders (programmable on a maglev master, a PD spring on a motor
joystick) and ``f_stop`` the reaction of the workspace end stops. The actuator force
``f_act = −B_c ẋ − K_c x − f_fb`` is limited to the device's force limit per axis; while
it is within the limit the linear part is integrated implicitly (backward Euler, stable
for every non-negative B_c, K_c), otherwise explicitly with the saturated force.

Model (constant description, the device object) and state (:class:`MasterState`) are
separate, as in pinocchio's Model/Data split; the hot path uses plain Python floats.

Example
-------
>>> from hydrohaptic.master import MaglevMaster
>>> dev = MaglevMaster(dof=3)
>>> s = dev.initial_state()
>>> s = dev.step(s, f_hand=[1.0, 0.0, 0.0], f_fb=[0.0, 0.0, 0.0])
>>> s.x[0] > 0.0
True
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass


def _finite_all(values: Sequence[float]) -> bool:
    for v in values:
        if not math.isfinite(v):
            return False
    return True


@dataclass(slots=True)
class MasterState:
    """Explicit, mutable state of a master device.

    Attributes
    ----------
    t : float
        Time, s.
    x, xd : list of float
        Handle position and velocity per axis (m and m/s, or rad and rad/s).
    f_cmd : list of float
        Actuator force/torque commanded in the last step after limits (N or N m).
    saturated : list of bool
        Axes whose actuator force hit the force limit in the last step.
    at_stop : list of bool
        Axes that sat on a workspace end stop at the end of the last step.
    rejected : int
        Steps whose inputs contained NaN/inf and were replaced by zero force.
    """

    t: float
    x: list[float]
    xd: list[float]
    f_cmd: list[float]
    saturated: list[bool]
    at_stop: list[bool]
    rejected: int = 0

    def copy(self) -> MasterState:
        """An independent copy."""
        return MasterState(self.t, list(self.x), list(self.xd), list(self.f_cmd),
                           list(self.saturated), list(self.at_stop), self.rejected)


@dataclass(frozen=True)
class AxisLimits:
    """Workspace and actuator limits of one axis.

    Attributes
    ----------
    lower, upper : float
        End stops (m or rad).
    force_max : float
        Largest actuator force/torque magnitude (N or N m).
    """

    lower: float
    upper: float
    force_max: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lower) and math.isfinite(self.upper)
                and self.lower < 0.0 < self.upper):
            raise ValueError(f"need finite lower < 0 < upper, got {self.lower}, {self.upper}")
        if not (math.isfinite(self.force_max) and self.force_max > 0.0):
            raise ValueError(f"force_max must be finite and > 0, got {self.force_max}")


@dataclass
class Impedance:
    """Rendered impedance per axis: mass (kg or kg m^2), damping, stiffness.

    The three lists are of length ``dof``; units follow the axis (N s/m, N/m for
    translations; N m s/rad, N m/rad for rotations).
    """

    mass: list[float]
    damping: list[float]
    stiffness: list[float]


class MasterDevice(ABC):
    """Abstract master: limits, rendered impedance and the fixed-step integrator.

    Subclasses give the axis names, limits, the physical (minimum) mass and the
    initial impedance, and may add device-specific forces with :meth:`extra_force`.

    Parameters
    ----------
    axis_names : sequence of str
        One name per axis, e.g. ``("x", "y", "z")``.
    limits : sequence of AxisLimits
        One per axis.
    impedance : Impedance
        Initial rendered impedance.
    mass_min : sequence of float
        Physical moving mass/inertia per axis; the rendered mass cannot go below it.
    rate_hz : float
        Step rate, Hz (1000 by default).
    programmable_mass : bool
        Whether the rendered mass may be changed at run time.
    """

    def __init__(
        self,
        axis_names: Sequence[str],
        limits: Sequence[AxisLimits],
        impedance: Impedance,
        mass_min: Sequence[float],
        *,
        rate_hz: float = 1000.0,
        programmable_mass: bool = True,
    ) -> None:
        n = len(axis_names)
        if n == 0 or len(limits) != n or len(mass_min) != n:
            raise ValueError("axis_names, limits and mass_min must have the same length >= 1")
        if not (math.isfinite(rate_hz) and rate_hz > 0.0):
            raise ValueError(f"rate_hz must be finite and > 0, got {rate_hz}")
        for m in mass_min:
            if not (math.isfinite(m) and m > 0.0):
                raise ValueError(f"mass_min must be finite and > 0, got {list(mass_min)}")
        self.axis_names: tuple[str, ...] = tuple(axis_names)
        self.dof = n
        self.limits: tuple[AxisLimits, ...] = tuple(limits)
        self.rate_hz = float(rate_hz)
        self.dt = 1.0 / self.rate_hz
        self.mass_min: tuple[float, ...] = tuple(float(m) for m in mass_min)
        self.programmable_mass = programmable_mass
        self._lo = [lim.lower for lim in self.limits]
        self._hi = [lim.upper for lim in self.limits]
        self._fmax = [lim.force_max for lim in self.limits]
        # whether a subclass adds a passive force (looked up once, not every step)
        self._has_extra = type(self).extra_force is not MasterDevice.extra_force
        self.mass: list[float] = list(self.mass_min)
        self.damping: list[float] = [0.0] * n
        self.stiffness: list[float] = [0.0] * n
        self.set_impedance(mass=impedance.mass if programmable_mass else None,
                           damping=impedance.damping, stiffness=impedance.stiffness)

    # ------------------------------------------------------------------ impedance

    def _vector(self, name: str, value: float | Sequence[float]) -> list[float]:
        vals = [float(value)] * self.dof if isinstance(value, int | float) else [
            float(v) for v in value]
        if len(vals) != self.dof:
            raise ValueError(f"{name} needs {self.dof} values, got {len(vals)}")
        for v in vals:
            if not math.isfinite(v) or v < 0.0:
                raise ValueError(f"{name} must be finite and >= 0, got {vals}")
        return vals

    def set_impedance(
        self,
        *,
        mass: float | Sequence[float] | None = None,
        damping: float | Sequence[float] | None = None,
        stiffness: float | Sequence[float] | None = None,
    ) -> None:
        """Change the rendered impedance at run time (scalars apply to every axis).

        Raises
        ------
        ValueError
            On a negative or non-finite value, a mass below the physical mass, or a
            mass change on a device whose mass is not programmable.
        """
        if mass is not None:
            if not self.programmable_mass:
                raise ValueError(f"{type(self).__name__} cannot render another mass")
            vals = self._vector("mass", mass)
            for v, v_min in zip(vals, self.mass_min, strict=True):
                if v < v_min:
                    raise ValueError(f"mass {vals} below the physical mass {self.mass_min}")
            self.mass = vals
        if damping is not None:
            self.damping = self._vector("damping", damping)
        if stiffness is not None:
            self.stiffness = self._vector("stiffness", stiffness)

    def set_stiffness_axis(self, i: int, k: float) -> None:
        """Fast setter of one axis stiffness (N/m or N m/rad), for 1 kHz schemes.

        A non-finite or negative value is ignored (the previous stiffness stays).
        """
        if math.isfinite(k) and k >= 0.0:
            self.stiffness[i] = k

    def impedance(self) -> Impedance:
        """Copy of the currently rendered impedance."""
        return Impedance(list(self.mass), list(self.damping), list(self.stiffness))

    # ------------------------------------------------------------------ stepping

    def initial_state(self, x0: Sequence[float] | None = None) -> MasterState:
        """State at rest at ``x0`` (default the neutral position, zeros)."""
        x = [0.0] * self.dof if x0 is None else [float(v) for v in x0]
        if len(x) != self.dof or not _finite_all(x):
            raise ValueError(f"x0 must hold {self.dof} finite values, got {x0}")
        return MasterState(0.0, x, [0.0] * self.dof, [0.0] * self.dof,
                           [False] * self.dof, [False] * self.dof)

    def extra_force(self, state: MasterState, i: int) -> float:
        """Device-specific passive force on axis ``i`` (friction, gravity), N or N m."""
        return 0.0

    def step(
        self,
        state: MasterState,
        f_hand: Sequence[float],
        f_fb: Sequence[float],
        m_added: float = 0.0,
    ) -> MasterState:
        """Advance the handle by one period ``dt``; updates ``state`` in place.

        Parameters
        ----------
        state : MasterState
            Updated in place and returned.
        f_hand : sequence of float
            Force/torque of the hand on the handle per axis, N or N m.
        f_fb : sequence of float
            Feedback force the scheme asks the device to oppose the hand with (the
            actuator applies ``−f_fb``), N or N m.
        m_added : float
            Mass moving with the handle (a hand model's mass), kg.

        Returns
        -------
        MasterState
            The same object.

        Notes
        -----
        A step whose inputs hold NaN/inf applies no hand or feedback force on any axis
        (the device still renders its impedance) and increments ``state.rejected``.
        """
        dt = self.dt
        n = self.dof
        ok = len(f_hand) == n and len(f_fb) == n and m_added - m_added == 0.0 \
            and m_added >= 0.0
        if ok:
            # a - a == 0.0 exactly when a is finite
            for a in f_hand:
                if not (a - a == 0.0):
                    ok = False
            for a in f_fb:
                if not (a - a == 0.0):
                    ok = False
        if not ok:
            state.rejected += 1
            f_hand = [0.0] * n
            f_fb = [0.0] * n
            m_added = 0.0
        x, xd = state.x, state.xd
        f_cmd, saturated, at_stop = state.f_cmd, state.saturated, state.at_stop
        mass, damping, stiffness = self.mass, self.damping, self.stiffness
        lo, hi, fmaxes = self._lo, self._hi, self._fmax
        extra = self.extra_force if self._has_extra else None
        dt2 = dt * dt
        for i in range(n):
            m = mass[i] + m_added
            b = damping[i]
            k = stiffness[i]
            xi = x[i]
            vi = xd[i]
            fh = f_hand[i] + (0.0 if extra is None else extra(state, i))
            ffb = f_fb[i]
            # implicit (backward Euler) on the rendered spring-damper
            v_new = (m * vi + dt * (fh - ffb - k * xi)) / (m + dt * b + dt2 * k)
            x_new = xi + dt * v_new
            f_act = -b * v_new - k * x_new - ffb
            fmax = fmaxes[i]
            sat = False
            if f_act > fmax or f_act < -fmax:
                sat = True
                f_act = fmax if f_act > 0.0 else -fmax
                v_new = vi + dt * (fh + f_act) / m
                x_new = xi + dt * v_new
            stop = False
            if x_new <= lo[i]:
                x_new = lo[i]
                stop = True
                if v_new < 0.0:
                    v_new = 0.0
            elif x_new >= hi[i]:
                x_new = hi[i]
                stop = True
                if v_new > 0.0:
                    v_new = 0.0
            x[i] = x_new
            xd[i] = v_new
            f_cmd[i] = f_act
            saturated[i] = sat
            at_stop[i] = stop
        state.t += dt
        return state

    @property
    @abstractmethod
    def name(self) -> str:
        """Short device name."""
