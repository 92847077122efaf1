"""Validated schema of a machine description (TOML, SI units).

A machine description is a serial chain of rigid links, each carried by one joint
(revolute or fixed) from its parent, plus the hydraulic cylinders that drive the joints,
an optional four-bar linkage (the bucket linkage of an excavator) and the pump limits.
Every block carries a ``source`` string: a citation, or the word "assumption" with a
reason. Unknown keys are errors.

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
from typing import Literal, get_args

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

Vec3 = tuple[float, float, float]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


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
    origin_rpy: Vec3 = (0.0, 0.0, 0.0)
    axis: Vec3 = (0.0, 0.0, 1.0)
    lower: float = -math.pi
    upper: float = math.pi
    velocity: float = Field(default=1.0, gt=0.0)
    effort: float = Field(default=1.0e6, gt=0.0)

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
    mass: float = Field(gt=0.0)
    com: Vec3
    inertia: tuple[float, float, float, float, float, float]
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
    bore: float = Field(gt=0.0)
    rod: float = Field(gt=0.0)
    stroke: float = Field(gt=0.0)
    retracted_length: float = Field(gt=0.0)
    base: PinSpec
    rod_end: PinSpec
    rated_flow: float = Field(default=3.0e-3, gt=0.0)
    friction_coulomb: float = Field(default=2000.0, ge=0.0)
    friction_static: float = Field(default=3000.0, ge=0.0)
    friction_viscous: float = Field(default=2.0e4, ge=0.0)
    hose_volume: float = Field(default=2.0e-3, gt=0.0)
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
    displacement: float = Field(gt=0.0)
    chamber_volume: float = Field(gt=0.0)
    rated_flow: float = Field(gt=0.0)
    friction_coulomb: float = Field(default=2000.0, ge=0.0)
    friction_static: float = Field(default=3000.0, ge=0.0)
    friction_viscous: float = Field(default=5.0e3, ge=0.0)
    source: str = Field(min_length=3)


class HydraulicsSpec(_Strict):
    """Fluid, valve, pump and cushion parameters shared by every actuator of a machine.

    Pressures are absolute, Pa. The valve is a closed-centre proportional 4/3 spool:
    command -> transport delay -> first-order spool -> overlap (deadband) -> orifices
    sized so that ``rated_flow`` of each actuator passes at ``pressure_drop_rated`` per land.
    """

    bulk_modulus: float = Field(default=1.2e9, gt=0.0)
    density: float = Field(default=870.0, gt=0.0)
    p_floor: float = Field(default=2.0e4, gt=0.0)
    transport_delay: float = Field(default=0.22, ge=0.0)
    spool_time_constant: float = Field(default=0.13, gt=0.0)
    spool_overlap: float = Field(default=0.05, ge=0.0, lt=0.5)
    pressure_drop_rated: float = Field(default=1.0e6, gt=0.0)
    laminar_pressure: float = Field(default=1.0e5, gt=0.0)
    land_leakage: float = Field(default=2.0e-14, ge=0.0)
    internal_leakage: float = Field(default=1.0e-14, ge=0.0)
    relief_gain: float = Field(default=1.0e-9, gt=0.0)
    pump_flow_max: float = Field(default=7.0e-3, gt=0.0)
    stribeck_velocity: float = Field(default=0.01, gt=0.0)
    friction_smoothing_velocity: float = Field(default=1.0e-3, gt=0.0)
    cushion_length: float = Field(default=0.03, ge=0.0)
    cushion_damping: float = Field(default=2.0e6, ge=0.0)
    source: str = Field(default="assumption: defaults typical of 20 t class machines",
                        min_length=3)


class SensorSpec(_Strict):
    """Sensors a real machine has (pressure transducers, encoders, optional load cell).

    Pressure transducers: full scale ``pressure_range`` (Pa), accuracy as a fraction of
    full scale (seed 000: 0.5 % FS), white noise (fraction of FS, standard deviation),
    ADC bits, sample rate (Hz, a divisor of the 1 kHz plant rate). Encoders: resolution
    (rad per count) and noise (rad). Load cell: range (N) and noise (N).
    """

    pressure_range: float = Field(default=40.0e6, gt=0.0)
    pressure_accuracy: float = Field(default=0.005, ge=0.0, lt=0.1)
    pressure_noise: float = Field(default=5.0e-4, ge=0.0, lt=0.1)
    pressure_bits: int = Field(default=12, ge=4, le=24)
    pressure_rate: float = Field(default=1000.0, gt=0.0)
    encoder_resolution: float = Field(default=3.835e-4, gt=0.0)
    encoder_noise: float = Field(default=0.0, ge=0.0)
    load_cell: bool = False
    load_cell_range: float = Field(default=1.0e5, gt=0.0)
    load_cell_noise: float = Field(default=10.0, ge=0.0)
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
    rocker_length: float = Field(gt=0.0)
    coupler_pin_xyz: Vec3
    coupler_length: float = Field(gt=0.0)
    branch: Literal[-1, 1] = 1
    rocker_mass: float = Field(default=20.0, gt=0.0)
    coupler_mass: float = Field(default=30.0, gt=0.0)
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
    width: float = Field(default=1.0, gt=0.0)
    kind: ToolKind = "bucket"
    source: str = Field(min_length=3)


class SupplySpec(_Strict):
    """Pump supply: working pressure and relief (lift/boost) pressure in Pa, tank pressure."""

    p_working: float = Field(gt=0.0)
    p_relief: float = Field(gt=0.0)
    p_tank: float = Field(default=0.0, ge=0.0)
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
    operating_mass: float = Field(gt=0.0)
    gravity: float = Field(default=9.80665, gt=0.0)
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
