"""Validated schema of a machine description (TOML, SI units).

A machine description is a serial chain of rigid links, each carried by one joint
(revolute or fixed) from its parent, plus the hydraulic cylinders that drive the joints,
an optional four-bar linkage (the bucket linkage of an excavator) and the pump limits.
Every block carries a ``source`` string: a citation, or the word "assumption" with a
reason. Unknown keys are errors. Every number is finite and within the physical bounds
below (``MAX_MASS`` and the rest), so that a slip of the exponent (``mass = 1e300``) or an
``inf`` is an error naming the field rather than a machine with 1e303 Pa in its cylinders.

Frames: the base frame ``B`` has z up and x forward (towards the work tool). A link frame
is its joint frame: origin at the joint, rotated by the joint angle. Planar arm links
(boom, stick, bucket) have x along the line from their joint to the next joint and turn
about ``-y`` so that a positive angle raises the link.

Example
-------
>>> from hydrohaptic.machines.schema import MachineSpec
>>> MachineSpec.model_fields["links"].annotation  # doctest: +SKIP
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal, get_args

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

# ----------------------------------------------------------------------- physical bounds
# Generous bounds on every number of a description (SI units). They admit any real machine
# from a 1 t mini excavator (boom about 1.5 m, cylinder bores from about 40 mm, 20-25 MPa)
# to a 100 t mining shovel (boom about 9-10 m, reach about 15 m, bores about 250 mm, 32-35
# MPa, pumps about 2 x 650 L/min), after the manufacturers' specification sheets of those
# classes (Kubota U10 / CAT 301.5, CAT 320, Komatsu PC1250 / Hitachi EX1200), with a factor
# of ten or more to spare: even the largest hydraulic excavators built (Liebherr R 9800,
# CAT 6090 FS: 800-1000 t, reach about 20 m, bores about 0.4 m) fit inside them.
#: Mass of the whole machine or of one link, kg (1000 t: the largest excavators built).
MAX_MASS = 1.0e6
#: Smallest link or linkage mass, kg (a light wrist link is a few kg).
MIN_MASS = 1.0e-2
#: Largest moment of inertia (either sign for products of inertia), kg m^2: 1000 t at 30 m.
MAX_INERTIA = 1.0e9
#: Largest coordinate, pin position or length, m (reach of the largest: about 20 m).
MAX_LENGTH = 100.0
#: Smallest length of a part (rocker, coupler, stroke), m.
MIN_LENGTH = 1.0e-3
#: Cylinder bore and rod diameters, m (mini excavators from about 40 mm, the largest
#: mining excavators about 0.4 m).
MIN_DIAMETER, MAX_DIAMETER = 5.0e-3, 2.0
#: Joint limits and frame angles, rad (one turn either way).
MAX_ANGLE = 2.0 * math.pi
#: Joint rate limit, rad/s (swing drives about 1-1.5 rad/s, fast rotators about 5).
MAX_JOINT_RATE = 50.0
#: Torque, N m (boom of a 100 t shovel about 4e6; the largest about 3e7).
MAX_TORQUE = 1.0e9
#: Force, N (one cylinder of the largest excavators about 5e6).
MAX_FORCE = 1.0e8
#: Viscous friction, N s/m or N m s/rad.
MAX_VISCOUS = 1.0e9
#: Pressure, Pa absolute: 100 MPa (mobile hydraulics work to 35-45 MPa, industrial
#: high-pressure circuits to 70 MPa).
MAX_PRESSURE = 1.0e8
#: Flow, m^3/s: 60 000 L/min (the largest excavators' pumps give about 8000 L/min in all).
MAX_FLOW = 1.0
#: Oil volume of a chamber and its hoses, m^3 (a 0.4 m x 3 m cylinder holds 0.4 m^3).
MIN_VOLUME, MAX_VOLUME = 1.0e-7, 10.0
#: Effective bulk modulus, Pa: mineral oil 1.4-1.8 GPa, lowered by hoses and entrained
#: air to about 0.1 GPa; steel is 160 GPa.
MIN_BULK_MODULUS, MAX_BULK_MODULUS = 1.0e7, 1.0e10
#: Fluid density, kg/m^3 (mineral oils about 870, water glycol about 1080, phosphate esters
#: about 1150).
MIN_DENSITY, MAX_DENSITY = 500.0, 2000.0
#: Delays and time constants, s (a valve's transport delay and spool lag are 0.01-0.5 s).
MIN_TIME_CONSTANT, MAX_TIME = 1.0e-5, 10.0
#: Leakage and relief coefficients, m^3/(s Pa) (nominal 1e-14 and 1e-9: 1e-6 passes 1 m^3/s
#: at 1 MPa).
MAX_FLOW_GAIN = 1.0e-6
#: Velocity scales of friction, m/s or rad/s.
MIN_VELOCITY_SCALE, MAX_VELOCITY_SCALE = 1.0e-7, 10.0
#: Gravity, m/s^2 (the Moon 1.6; the Earth 9.81).
MIN_GRAVITY, MAX_GRAVITY = 0.1, 30.0
#: Sample rates, Hz.
MAX_RATE_HZ = 1.0e6


def _bounded(default: object = ..., *, lo: float | None = None, hi: float | None = None,
             lo_open: bool = False, hi_open: bool = False, **kw: object) -> Any:
    """A field within [lo, hi] (an open end with ``lo_open`` / ``hi_open``)."""
    ends: dict[str, float] = {}
    if lo is not None:
        ends["gt" if lo_open else "ge"] = lo
    if hi is not None:
        ends["lt" if hi_open else "le"] = hi
    return Field(default, **ends, **kw)  # type: ignore[call-overload]


Coord = Annotated[float, Field(ge=-MAX_LENGTH, le=MAX_LENGTH)]
Angle = Annotated[float, Field(ge=-MAX_ANGLE, le=MAX_ANGLE)]
InertiaEntry = Annotated[float, Field(ge=-MAX_INERTIA, le=MAX_INERTIA)]
Vec3 = tuple[Coord, Coord, Coord]
Rpy = tuple[Angle, Angle, Angle]


class _Strict(BaseModel):
    # allow_inf_nan=False: "inf" or "nan" in a file is an error naming the field
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class JointSpec(_Strict):
    """Joint carrying a link from its parent.

    ``origin_xyz`` (m) and ``origin_rpy`` (rad, roll-pitch-yaw, URDF convention) place the
    joint frame in the parent link frame; ``axis`` is a unit vector in the joint frame.
    ``lower``/``upper`` are limits (rad), ``velocity`` the rate limit (rad/s) and ``effort``
    the torque limit (N m) that the export writes; neither bound is used for a fixed joint.
    """

    name: str = Field(min_length=1)
    type: Literal["revolute", "fixed"] = "revolute"
    origin_xyz: Vec3 = (0.0, 0.0, 0.0)
    origin_rpy: Rpy = (0.0, 0.0, 0.0)
    axis: Vec3 = (0.0, 0.0, 1.0)
    lower: float = _bounded(-math.pi, lo=-MAX_ANGLE, hi=MAX_ANGLE)
    upper: float = _bounded(math.pi, lo=-MAX_ANGLE, hi=MAX_ANGLE)
    velocity: float = _bounded(1.0, lo=0.0, lo_open=True, hi=MAX_JOINT_RATE)
    effort: float = _bounded(1.0e6, lo=0.0, lo_open=True, hi=MAX_TORQUE)

    @field_validator("axis")
    @classmethod
    def _unit_axis(cls, v: Vec3) -> Vec3:
        n = math.sqrt(sum(c * c for c in v))
        if not math.isfinite(n) or abs(n - 1.0) > 1e-9:
            raise ValueError(f"axis must be a unit vector, got {list(v)} (norm {n:.6g})")
        return v

    @model_validator(mode="after")
    def _limits_ordered(self) -> JointSpec:
        if self.type == "revolute" and not self.lower < self.upper:
            raise ValueError(
                f"joint limits reversed: lower={self.lower} must be < upper={self.upper}"
            )
        return self


class LinkSpec(_Strict):
    """Rigid link: mass (kg), centre of mass in the link frame (m), inertia about the
    centre of mass in link-frame axes (kg m^2, order ixx, iyy, izz, ixy, ixz, iyz)."""

    name: str = Field(min_length=1)
    parent: str | None = None
    joint: JointSpec
    mass: float = _bounded(lo=MIN_MASS, hi=MAX_MASS)
    com: Vec3
    inertia: tuple[InertiaEntry, InertiaEntry, InertiaEntry, InertiaEntry, InertiaEntry,
                   InertiaEntry]
    source: str = Field(min_length=3)

    @field_validator("inertia")
    @classmethod
    def _inertia_physical(
        cls, v: tuple[float, float, float, float, float, float]
    ) -> tuple[float, float, float, float, float, float]:
        ixx, iyy, izz, ixy, ixz, iyz = v
        import numpy as np

        inertia = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        eig = np.linalg.eigvalsh(inertia)
        if eig.min() <= 0.0:
            raise ValueError(f"inertia must be positive definite, got {list(v)}")
        a, b, c = sorted(eig)
        if a + b < c * (1.0 - 1e-9):
            raise ValueError(f"inertia violates the triangle inequality, got {list(v)}")
        return v


class PinSpec(_Strict):
    """A cylinder pin: a point (m) in the frame of ``link``; ``link = "linkage"`` names the
    rocker pin of the four-bar linkage (position given by the linkage itself)."""

    link: str = Field(min_length=1)
    xyz: Vec3 = (0.0, 0.0, 0.0)


class CylinderSpec(_Strict):
    """Hydraulic cylinder (double acting) between two pins, driving one joint.

    Geometry in m: bore and rod diameters, stroke and the pin-to-pin length when fully
    retracted. ``count`` cylinders act in parallel (the two boom cylinders of an
    excavator).
    """

    name: str = Field(min_length=1)
    joint: str = Field(min_length=1)
    count: int = Field(default=1, ge=1, le=4)
    bore: float = _bounded(lo=MIN_DIAMETER, hi=MAX_DIAMETER)
    rod: float = _bounded(lo=MIN_DIAMETER / 2.0, hi=MAX_DIAMETER)
    stroke: float = _bounded(lo=MIN_LENGTH, hi=MAX_LENGTH)
    retracted_length: float = _bounded(lo=MIN_LENGTH, hi=MAX_LENGTH)
    base: PinSpec
    rod_end: PinSpec
    rated_flow: float = _bounded(3.0e-3, lo=0.0, lo_open=True, hi=MAX_FLOW)
    friction_coulomb: float = _bounded(2000.0, lo=0.0, hi=MAX_FORCE)
    friction_static: float = _bounded(3000.0, lo=0.0, hi=MAX_FORCE)
    friction_viscous: float = _bounded(2.0e4, lo=0.0, hi=MAX_VISCOUS)
    hose_volume: float = _bounded(2.0e-3, lo=MIN_VOLUME, hi=MAX_VOLUME)
    source: str = Field(min_length=3)

    @model_validator(mode="after")
    def _rod_fits(self) -> CylinderSpec:
        if not self.rod < self.bore:
            raise ValueError(f"rod diameter {self.rod} m must be smaller than bore {self.bore} m")
        return self


class MotorSpec(_Strict):
    """Hydraulic motor with reduction gear driving a joint (the swing drive).

    ``displacement`` is the volume swallowed per radian of the *joint* (gear included),
    m^3/rad, so torque = displacement (p_A - p_B). ``chamber_volume`` is the oil volume on
    each side (motor half plus hoses), m^3. Friction in N m, N m s/rad.
    """

    name: str = Field(min_length=1)
    joint: str = Field(min_length=1)
    displacement: float = _bounded(lo=MIN_VOLUME, hi=MAX_VOLUME)
    chamber_volume: float = _bounded(lo=MIN_VOLUME, hi=MAX_VOLUME)
    rated_flow: float = _bounded(lo=0.0, lo_open=True, hi=MAX_FLOW)
    friction_coulomb: float = _bounded(2000.0, lo=0.0, hi=MAX_TORQUE)
    friction_static: float = _bounded(3000.0, lo=0.0, hi=MAX_TORQUE)
    friction_viscous: float = _bounded(5.0e3, lo=0.0, hi=MAX_VISCOUS)
    source: str = Field(min_length=3)


class HydraulicsSpec(_Strict):
    """Fluid, valve, pump and cushion parameters shared by every actuator of a machine.

    Pressures are absolute, Pa. The valve is a closed-centre proportional 4/3 spool:
    command -> transport delay -> first-order spool -> overlap (deadband) -> orifices
    sized so that ``rated_flow`` of each actuator passes at ``pressure_drop_rated`` per land.
    """

    bulk_modulus: float = _bounded(1.2e9, lo=MIN_BULK_MODULUS, hi=MAX_BULK_MODULUS)
    density: float = _bounded(870.0, lo=MIN_DENSITY, hi=MAX_DENSITY)
    p_floor: float = _bounded(2.0e4, lo=0.0, lo_open=True, hi=MAX_PRESSURE)
    transport_delay: float = _bounded(0.22, lo=0.0, hi=MAX_TIME)
    spool_time_constant: float = _bounded(0.13, lo=MIN_TIME_CONSTANT, hi=MAX_TIME)
    spool_overlap: float = Field(default=0.05, ge=0.0, lt=0.5)
    pressure_drop_rated: float = _bounded(1.0e6, lo=0.0, lo_open=True, hi=MAX_PRESSURE)
    laminar_pressure: float = _bounded(1.0e5, lo=0.0, lo_open=True, hi=MAX_PRESSURE)
    land_leakage: float = _bounded(2.0e-14, lo=0.0, hi=MAX_FLOW_GAIN)
    internal_leakage: float = _bounded(1.0e-14, lo=0.0, hi=MAX_FLOW_GAIN)
    relief_gain: float = _bounded(1.0e-9, lo=0.0, lo_open=True, hi=MAX_FLOW_GAIN)
    pump_flow_max: float = _bounded(7.0e-3, lo=0.0, lo_open=True, hi=MAX_FLOW)
    stribeck_velocity: float = _bounded(0.01, lo=MIN_VELOCITY_SCALE, hi=MAX_VELOCITY_SCALE)
    friction_smoothing_velocity: float = _bounded(1.0e-3, lo=MIN_VELOCITY_SCALE,
                                                  hi=MAX_VELOCITY_SCALE)
    cushion_length: float = _bounded(0.03, lo=0.0, hi=MAX_LENGTH)
    cushion_damping: float = _bounded(2.0e6, lo=0.0, hi=MAX_VISCOUS)
    source: str = Field(default="assumption: defaults typical of 20 t class machines",
                        min_length=3)


class SensorSpec(_Strict):
    """Sensors a real machine has (pressure transducers, encoders, optional load cell).

    Pressure transducers: full scale ``pressure_range`` (Pa), accuracy as a fraction of
    full scale (seed 000: 0.5 % FS), white noise (fraction of FS, standard deviation),
    ADC bits, sample rate (Hz, a divisor of the 1 kHz plant rate). Encoders: resolution
    (rad per count) and noise (rad). Load cell: range (N) and noise (N).
    """

    pressure_range: float = _bounded(40.0e6, lo=0.0, lo_open=True, hi=MAX_PRESSURE)
    pressure_accuracy: float = Field(default=0.005, ge=0.0, lt=0.1)
    pressure_noise: float = Field(default=5.0e-4, ge=0.0, lt=0.1)
    pressure_bits: int = Field(default=12, ge=4, le=24)
    pressure_rate: float = _bounded(1000.0, lo=0.0, lo_open=True, hi=MAX_RATE_HZ)
    encoder_resolution: float = _bounded(3.835e-4, lo=0.0, lo_open=True, hi=MAX_ANGLE)
    encoder_noise: float = _bounded(0.0, lo=0.0, hi=MAX_ANGLE)
    load_cell: bool = False
    load_cell_range: float = _bounded(1.0e5, lo=0.0, lo_open=True, hi=MAX_FORCE)
    load_cell_noise: float = _bounded(10.0, lo=0.0, hi=MAX_FORCE)
    source: str = Field(default="seed 000: pressure transducers 0.5 % FS; encoders 14 bit: "
                        "assumption", min_length=3)


class LinkageSpec(_Strict):
    """Four-bar linkage driving a joint (the excavator bucket).

    The ground link is the joint's parent (the stick). The rocker (side link) pivots on it
    at ``rocker_pivot_xyz`` (parent frame) with length ``rocker_length``; the coupler
    (H-link) of length ``coupler_length`` joins the rocker tip to ``coupler_pin_xyz`` on the
    driven link (child frame). ``branch`` (+1 or -1) picks the assembly mode. Lengths in m,
    masses in kg (the links are light; the serial model neglects them, MuJoCo carries them).
    """

    joint: str = Field(min_length=1)
    rocker_pivot_xyz: Vec3
    rocker_length: float = _bounded(lo=MIN_LENGTH, hi=MAX_LENGTH)
    coupler_pin_xyz: Vec3
    coupler_length: float = _bounded(lo=MIN_LENGTH, hi=MAX_LENGTH)
    branch: Literal[-1, 1] = 1
    rocker_mass: float = _bounded(20.0, lo=MIN_MASS, hi=MAX_MASS)
    coupler_mass: float = _bounded(30.0, lo=MIN_MASS, hi=MAX_MASS)
    source: str = Field(min_length=3)


#: Kind of work tool a description may declare (``tool.kind``).
ToolKind = Literal["bucket", "grapple"]
#: The values of :data:`ToolKind`.
TOOL_KINDS: tuple[str, ...] = get_args(ToolKind)


class ToolSpec(_Strict):
    """Tool point (bucket teeth, grapple centre, saw): a point (m) in the frame of ``link``;
    ``width`` (m) is the width of the cutting edge (bucket) or jaws, across the arm.
    ``kind`` (one of :data:`TOOL_KINDS`, default ``"bucket"``) says what the tool is, for
    those that draw or describe it (the browser view draws a bucket or a grapple)."""

    link: str = Field(min_length=1)
    xyz: Vec3
    width: float = _bounded(1.0, lo=MIN_LENGTH, hi=MAX_LENGTH)
    kind: ToolKind = "bucket"
    source: str = Field(min_length=3)


class SupplySpec(_Strict):
    """Pump supply: working pressure and relief (lift/boost) pressure in Pa, tank pressure."""

    p_working: float = _bounded(lo=0.0, lo_open=True, hi=MAX_PRESSURE)
    p_relief: float = _bounded(lo=0.0, lo_open=True, hi=MAX_PRESSURE)
    p_tank: float = _bounded(0.0, lo=0.0, hi=MAX_PRESSURE)
    source: str = Field(min_length=3)

    @model_validator(mode="after")
    def _ordered(self) -> SupplySpec:
        if not self.p_tank < self.p_working <= self.p_relief:
            raise ValueError(
                f"need p_tank < p_working <= p_relief, got {self.p_tank}, "
                f"{self.p_working}, {self.p_relief} Pa"
            )
        return self


class MachineSpec(_Strict):
    """Whole machine description."""

    name: str = Field(min_length=1)
    title: str = ""
    operating_mass: float = _bounded(lo=MIN_MASS, hi=MAX_MASS)
    gravity: float = _bounded(9.80665, lo=MIN_GRAVITY, hi=MAX_GRAVITY)
    planar_joints: tuple[str, ...] = ()
    links: tuple[LinkSpec, ...] = Field(min_length=1)
    cylinders: tuple[CylinderSpec, ...] = ()
    motors: tuple[MotorSpec, ...] = ()
    linkage: LinkageSpec | None = None
    tool: ToolSpec
    supply: SupplySpec
    hydraulics: HydraulicsSpec = Field(default_factory=HydraulicsSpec)
    sensors: SensorSpec = Field(default_factory=SensorSpec)
    sources: dict[str, str] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _references(self) -> MachineSpec:
        names = [link.name for link in self.links]
        if len(set(names)) != len(names):
            raise ValueError(f"link names must be unique, got {names}")
        joints = [link.joint.name for link in self.links]
        if len(set(joints)) != len(joints):
            raise ValueError(f"joint names must be unique, got {joints}")
        seen: set[str] = set()
        for i, link in enumerate(self.links):
            if i == 0:
                if link.parent is not None:
                    raise ValueError(f"links[0].parent must be empty (base), got {link.parent!r}")
            elif link.parent != self.links[i - 1].name:
                raise ValueError(
                    f"links[{i}].parent must be the previous link "
                    f"{self.links[i - 1].name!r} (serial chain), got {link.parent!r}"
                )
            seen.add(link.name)
        if self.links[0].joint.type == "fixed" and len(self.links) == 1:
            raise ValueError("machine needs at least one revolute joint")
        revolute = {lk.joint.name for lk in self.links if lk.joint.type == "revolute"}
        for j in self.planar_joints:
            if j not in revolute:
                raise ValueError(f"planar_joints names unknown revolute joint {j!r}")
        link_names = set(names)
        for ci, cyl in enumerate(self.cylinders):
            if cyl.joint not in revolute:
                raise ValueError(
                    f"cylinders[{ci}].joint names unknown revolute joint {cyl.joint!r}"
                )
            for pin_name in ("base", "rod_end"):
                pin: PinSpec = getattr(cyl, pin_name)
                if pin.link == "linkage":
                    if self.linkage is None or self.linkage.joint != cyl.joint:
                        raise ValueError(
                            f"cylinders[{ci}].{pin_name}.link is 'linkage' but no linkage "
                            f"drives joint {cyl.joint!r}"
                        )
                elif pin.link not in link_names:
                    raise ValueError(
                        f"cylinders[{ci}].{pin_name}.link names unknown link {pin.link!r}"
                    )
        driven = [c.joint for c in self.cylinders] + [m.joint for m in self.motors]
        for mi, motor in enumerate(self.motors):
            if motor.joint not in revolute:
                raise ValueError(f"motors[{mi}].joint names unknown revolute joint {motor.joint!r}")
        if len(set(driven)) != len(driven):
            raise ValueError(f"each joint takes one actuator, got joints {driven}")
        names_act = [c.name for c in self.cylinders] + [m.name for m in self.motors]
        if len(set(names_act)) != len(names_act):
            raise ValueError(f"actuator names must be unique, got {names_act}")
        if self.linkage is not None and self.linkage.joint not in revolute:
            raise ValueError(f"linkage.joint names unknown revolute joint {self.linkage.joint!r}")
        if self.tool.link not in link_names:
            raise ValueError(f"tool.link names unknown link {self.tool.link!r}")
        return self
