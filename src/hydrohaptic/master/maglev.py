"""Programmable-impedance master after seed 000's magnetically levitated wrist.

Seed 000 (Parker, Salcudean, Lawrence 1993, section 2) uses a maglev hand controller
built at UBC (its refs. [7], [8]: Salcudean, Wong & Hollis 1992; Hollis, Salcudean &
Allan 1991) whose handle "flies" on Lorentz actuators: no linkage, no backlash or
friction, and stiffness, damping and inertia programmable at run time. Its stiffness
feedback scheme (section 3.2.2) relies on exactly that: the endpoint force is shown as a
change of the handle's stiffness.

Figures (assumptions, of the order of Hollis et al. 1991's maglev wrist; the seed gives
none): flotor mass 0.6 kg and rotational inertia 1.5e-3 kg m^2; translation range
+-5 mm, rotation range +-0.1 rad (a few degrees); continuous force 20 N, torque 1 N m.

Example
-------
>>> dev = MaglevMaster(dof=3, stiffness=400.0, damping=8.0)
>>> dev.set_impedance(stiffness=[400.0, 400.0, 1200.0])
>>> dev.axis_names
('x', 'y', 'z')
"""

from __future__ import annotations

from collections.abc import Sequence

from hydrohaptic.master.base import AxisLimits, Impedance, MasterDevice

#: Flotor mass, kg (assumption, see module docstring).
FLOTOR_MASS = 0.6
#: Flotor rotational inertia about each axis, kg m^2 (assumption).
FLOTOR_INERTIA = 1.5e-3
#: Translational workspace half-range, m (assumption).
TRANSLATION_RANGE = 5.0e-3
#: Rotational workspace half-range, rad (assumption).
ROTATION_RANGE = 0.1
#: Actuator force limit per translational axis, N (assumption).
FORCE_MAX = 20.0
#: Actuator torque limit per rotational axis, N m (assumption).
TORQUE_MAX = 1.0


class MaglevMaster(MasterDevice):
    """Maglev-wrist-like master: 3 (translations) or 6 DOF, programmable impedance.

    Axes are ``x, y, z`` (m) and, with 6 DOF, ``rx, ry, rz`` (rad, small angles). The
    operator/cabin frame convention: x forward, y left, z up.

    Parameters
    ----------
    dof : {3, 6}
    mass : float or sequence, optional
        Rendered mass per translational axis, kg (>= flotor mass). Default flotor mass.
    damping : float or sequence
        N s/m (N m s/rad for rotations); a scalar applies to translations, rotations get
        ``damping * rot_scale``.
    stiffness : float or sequence
        N/m (N m/rad for rotations), same rule.
    rot_scale : float
        Factor (m^2) from translational to rotational damping and stiffness when scalars
        are given; default 1e-3 (a 3 cm lever).
    translation_range, rotation_range : float
        Workspace half-ranges, m and rad.
    force_max, torque_max : float
        Actuator limits, N and N m.
    rate_hz : float
        Step rate, Hz.
    """

    def __init__(
        self,
        dof: int = 3,
        *,
        mass: float | Sequence[float] | None = None,
        damping: float | Sequence[float] = 5.0,
        stiffness: float | Sequence[float] = 300.0,
        rot_scale: float = 1.0e-3,
        translation_range: float = TRANSLATION_RANGE,
        rotation_range: float = ROTATION_RANGE,
        force_max: float = FORCE_MAX,
        torque_max: float = TORQUE_MAX,
        rate_hz: float = 1000.0,
    ) -> None:
        if dof not in (3, 6):
            raise ValueError(f"dof must be 3 or 6, got {dof}")
        names = ("x", "y", "z", "rx", "ry", "rz")[:dof]
        limits = [AxisLimits(-translation_range, translation_range, force_max)] * 3
        mass_min = [FLOTOR_MASS] * 3
        if dof == 6:
            limits += [AxisLimits(-rotation_range, rotation_range, torque_max)] * 3
            mass_min += [FLOTOR_INERTIA] * 3

        def expand(v: float | Sequence[float] | None, default: list[float],
                   rot: float) -> list[float]:
            if v is None:
                return default
            if isinstance(v, int | float):
                return [float(v)] * 3 + [float(v) * rot] * (dof - 3)
            return [float(a) for a in v]

        imp = Impedance(
            mass=expand(mass, list(mass_min), FLOTOR_INERTIA / FLOTOR_MASS),
            damping=expand(damping, [], rot_scale),
            stiffness=expand(stiffness, [], rot_scale),
        )
        super().__init__(names, limits, imp, mass_min, rate_hz=rate_hz,
                         programmable_mass=True)

    @property
    def name(self) -> str:
        """``"maglev"``."""
        return "maglev"
