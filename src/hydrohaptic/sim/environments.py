"""Environments the simulated machine works in: registered classes with the hooks the plant
calls, plus the parameters they read (:class:`EnvironmentSpec`).

An environment is a subclass of :class:`Environment` registered under a name with
:func:`register_environment`; ``Plant(machine, env="NAME")`` (or an
``EnvironmentSpec(name="NAME", ...)``) builds it. The plant knows no environment by name:
it asks the environment for its MJCF bodies and equalities, calls it on reset, on every
step when it overrides :meth:`Environment.step`, for the forces it puts on the tool
besides MuJoCo's contacts (truth channels), and for grasping. Bundled:

- ``none``: free motion, no ground, no objects.
- ``block``: the ground plane and a rigid block (a boulder) in front of the machine.
- ``wall``: seed 000's 1-D environment f_e = m_l x'' + B_e x' + K_e x: a plate of mass m_l
  on a vertical slide with stiffness K_e and damping B_e, above the ground, for the bucket
  to press down on (gravity compensated so that x = 0 is its rest height).
- ``log``: a log (free body) lying on the ground, or hanging with its grasp point at
  height ``top`` when given; ``Plant.grasp()`` ties its grasp point (0.25 m above the
  bark, the jaws) to the tool with a ball-joint equality, so it hangs like a log in a grapple.
  With ``log_anchored`` the log is instead tethered: on a vertical slide with stiffness
  K_e and damping B_e (free but damped horizontally, no rotation; the slide's range is
  +-0.5 m), its weight compensated, resting :data:`ANCHOR_GAP` above the ground (or at
  ``top`` when given), so that pulling it up meets seed 000's law f_e = m x'' + B_e x' +
  K_e x in tension with the log's mass m = ``log_mass`` (the ``wall`` plate's law, for
  force control in both directions).
- ``soil``: a soil bin in front of the machine; below its surface the bucket teeth meet the
  resistive force of a simplified fundamental earthmoving equation (Reece 1964;
  McKyes, *Soil Cutting and Tillage*, 1985)::

      F = w d (gamma g d N_gamma + c N_c)

  with cutting width w (m), tooth depth d (m), soil density gamma (kg/m^3), cohesion c
  (Pa) and the dimensionless factors N_gamma, N_c (defaults 1800 kg/m^3, 5 kPa, 2.5, 5.0,
  typical of a loose to firm loam at a 45 deg rake: assumption). It acts against the
  teeth's velocity, smoothed over ``v_smooth`` (m/s) so it vanishes at rest.

Example: a user-defined environment, registered from outside the package

>>> import hydrohaptic as hh
>>> from hydrohaptic.sim import Plant
>>> from hydrohaptic.sim.environments import (Environment, register_environment,
...                                           unregister_environment)
>>> class Pad(Environment):
...     def worldbody_xml(self) -> str:
...         return (f'<geom name="pad" type="box" pos="{self.spec.x_m!r} 0 '
...                 f'{self.spec.top_m - 0.05!r}" size="0.5 0.5 0.05" contype="0" '
...                 'conaffinity="1"/>')
>>> _ = register_environment("pad", Pad)
>>> plant = Plant(hh.load_machine("excavator-20t"), env="pad")
>>> plant.environment.name
'pad'
>>> unregister_environment("pad")
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, ClassVar, overload

import mujoco
import numpy as np

from hydrohaptic.chain import FloatArray

if TYPE_CHECKING:
    from hydrohaptic.sim.plant import Plant

#: Gap between the grasp point and the top of the log, m (keeps the teeth off the bark).
GRASP_CLEARANCE = 0.25
#: Height of an anchored log's bark above the ground at rest, m.
ANCHOR_GAP = 0.02
#: The ground plane of ``block``, ``wall`` and ``log`` (MJCF): conaffinity 1, so that the
#: machine's geoms (contype 1) touch it.
GROUND_XML = (
    '<geom name="ground" type="plane" size="30 30 0.1" contype="0" conaffinity="1" '
    'rgba="0.55 0.5 0.4 1" friction="0.8"/>'
)


class _Names(Sequence[str]):
    """Live, read-only view of the registered environment names, in registration order
    (the bundled ones first). Compares equal to the tuple of the same names."""

    def __iter__(self) -> Iterator[str]:
        return iter(tuple(_REGISTRY))

    def __len__(self) -> int:
        return len(_REGISTRY)

    @overload
    def __getitem__(self, i: int) -> str: ...

    @overload
    def __getitem__(self, i: slice) -> tuple[str, ...]: ...

    def __getitem__(self, i: int | slice) -> str | tuple[str, ...]:
        return tuple(_REGISTRY)[i]

    def __contains__(self, name: object) -> bool:
        return name in _REGISTRY

    def __eq__(self, other: object) -> bool:
        if isinstance(other, Sequence) and not isinstance(other, str):
            return tuple(self) == tuple(other)
        return NotImplemented

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return repr(tuple(_REGISTRY))


#: Names of the registered environments (a live view: ``name in ENVIRONMENTS``,
#: ``", ".join(ENVIRONMENTS)``; environments registered later appear in it).
ENVIRONMENTS: Sequence[str] = _Names()


@dataclass(frozen=True)
class EnvironmentSpec:
    """Name and parameters of an environment (SI units).

    The bundled environments read the named fields; an environment registered from
    outside the package reads its own parameters from ``extra`` (or from these fields).

    Attributes
    ----------
    name : str
        A registered environment (one of :data:`ENVIRONMENTS`).
    x : float or None
        Forward distance (m, base frame) of the object's centre from the swing axis; None
        puts it under the tool of the machine's working pose.
    top : float or None
        Height (m) of the block's or wall plate's top surface; None puts it 0.1 m below the
        tool (teeth) of the machine's working pose (see :attr:`Environment.top_under_tool`).
    m_l, B_e, K_e : float
        Wall plate mass (kg), damping (N s/m), stiffness (N/m).
    log_mass, log_radius, log_length : float
        Log payload, kg and m.
    log_damping : float
        Damping of the log's free motion (air, bark on the jaws), N s/m and N m s/rad.
    log_anchored : bool
        Tether the log (vertical slide, ``K_e``, ``B_e``, weight compensated) instead of a
        free body.
    soil_density, soil_cohesion, N_gamma, N_c, v_smooth : float
        Soil parameters (see module docstring).
    extra : dict of str to float
        Parameters of other environments (their units are theirs to document).
    """

    name: str = "none"
    x: float | None = None
    top: float | None = None
    m_l: float = 500.0
    B_e: float = 2.0e4
    K_e: float = 2.0e5
    log_mass: float = 1500.0
    log_damping: float = 2000.0
    log_radius: float = 0.3
    log_length: float = 3.0
    log_anchored: bool = False
    soil_density: float = 1800.0
    soil_cohesion: float = 5.0e3
    N_gamma: float = 2.5
    N_c: float = 5.0
    v_smooth: float = 0.05
    extra: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        cls = environment_class(self.name)
        for key in ("m_l", "B_e", "K_e", "log_mass", "log_radius", "log_length",
                    "soil_density"):
            v = getattr(self, key)
            if not v > 0.0:
                raise ValueError(f"environment parameter {key} must be > 0, got {v!r}")
        cls.validate(self)

    @property
    def x_m(self) -> float:
        """Object position, m (6 m when not yet placed)."""
        return 6.0 if self.x is None else self.x

    @property
    def top_m(self) -> float:
        """Object top, m (0.6 m when not yet placed)."""
        return 0.6 if self.top is None else self.top

    def worldbody_xml(self) -> str:
        """Bodies and geoms for ``<worldbody>`` (:meth:`Environment.worldbody_xml` of the
        named environment)."""
        return environment_class(self.name)(self).worldbody_xml()

    def soil_force_magnitude(self, depth: float, width: float) -> float:
        """Fundamental-earthmoving-equation force (N) at tooth depth ``depth`` (m) below the
        surface for a cutting width ``width`` (m); zero above the surface."""
        if depth <= 0.0:
            return 0.0
        g = 9.80665
        return width * depth * (self.soil_density * g * depth * self.N_gamma
                                + self.soil_cohesion * self.N_c)


class Environment:
    """An environment of the simulated machine: the hooks :class:`~hydrohaptic.sim.Plant`
    calls. Subclass it, override the hooks you need and register the subclass with
    :func:`register_environment`; the base class is free motion (nothing in the world).

    Parameters
    ----------
    spec : EnvironmentSpec
        Its name and parameters, placed by the plant (``x`` and, when
        :attr:`top_under_tool`, ``top`` filled in from the machine's working pose).

    Notes
    -----
    The plant calls, in this order:

    1. :meth:`worldbody_xml` and :meth:`equality_xml` while it builds the MJCF model;
    2. :meth:`bind` once the model is compiled (look up body, site, equality ids);
    3. :meth:`reset` on every ``Plant.reset``, after the joint angles are set and before
       ``mj_forward``;
    4. :meth:`step` on every ``Plant.step`` before the hydraulics and ``mj_step`` (only
       when a subclass overrides it, so that a passive environment costs the step
       nothing);
    5. :meth:`tool_forces` whenever the truth channels (``truth``, ``endpoint_truth``, the
       load cell) gather the force of the environment on the tool: MuJoCo's contacts
       between the arm and any other body are counted by the plant itself, so list only
       forces applied otherwise (``xfrc_applied``, equality constraints);
    6. :meth:`grasp` and :meth:`release` from ``Plant.grasp`` and ``Plant.release``.

    Geoms of an environment need ``conaffinity="1"`` to touch the machine (whose geoms
    have contype 1, conaffinity 0) and to be drawn by the browser view.
    """

    #: Whether the plant places an unset ``top`` 0.1 m under the tool of the machine's
    #: working pose (False: ``top`` stays None when not given, as the log's does).
    top_under_tool: ClassVar[bool] = True

    def __init__(self, spec: EnvironmentSpec) -> None:
        self.spec = spec

    @property
    def name(self) -> str:
        """Registered name."""
        return self.spec.name

    @classmethod
    def validate(cls, spec: EnvironmentSpec) -> None:
        """Check the parameters (``EnvironmentSpec`` calls it); raise ValueError naming the
        bad one. The default accepts anything."""

    # ------------------------------------------------------------------ model

    def worldbody_xml(self) -> str:
        """MJCF bodies and geoms for ``<worldbody>``, m and kg (default: none)."""
        return ""

    def equality_xml(self) -> str:
        """MJCF constraints for ``<equality>`` (default: none). The site ``tool`` is the
        machine's tool point."""
        return ""

    def bind(self, plant: Plant) -> None:
        """Look up what the hooks need in the compiled ``plant.model`` (default: nothing)."""

    # ------------------------------------------------------------------ run

    def reset(self, plant: Plant) -> None:
        """Put the environment at its start state (``plant.data`` was just reset by MuJoCo;
        default: nothing)."""

    def step(self, plant: Plant) -> None:
        """Per-step work before the hydraulics and ``mj_step``, e.g. applying forces with
        ``plant.data.xfrc_applied`` (default: nothing; not called unless overridden).

        The plant brings MuJoCo's kinematics (``xpos``, ``xipos``, ``site_xpos``,
        ``xaxis``, ``cvel``: :meth:`Plant.tool_point_state`) to the state now before the
        call; contacts and constraint forces (``contact``, ``efc_force``) are still those
        of the last step's start (docs/simulation.md, "What a step's data describe")."""

    def tool_forces(self, plant: Plant) -> list[tuple[FloatArray, FloatArray]]:
        """Forces the environment exerts on the tool link other than MuJoCo contacts, as
        ``(point, force)`` pairs, world frame (m, N); each one counts as contact.
        Default: none."""
        return []

    def grasp(self, plant: Plant) -> bool:
        """Close the tool on the object if it is within reach; returns whether it closed.

        Raises
        ------
        ValueError
            When there is nothing to grasp (the default).
        """
        raise ValueError(f"grasp() needs the 'log' environment, not {self.name!r}")

    def release(self, plant: Plant) -> None:
        """Open the tool (default: nothing)."""

    def approach_height(self) -> float:
        """Height (m) of the top of what the tool comes down on: the ``press`` input
        approaches briskly and creeps over the last 0.5 m above it. Default: the ground
        (0 m)."""
        return 0.0


class BlockEnvironment(Environment):
    """``block``: the ground and a rigid box 1.2 m long, 2 m wide, its top at ``top``."""

    def worldbody_xml(self) -> str:
        """The ground and the block."""
        s = self.spec
        h = s.top_m / 2.0
        return GROUND_XML + (
            f'<body name="block" pos="{s.x_m!r} 0 {h!r}"><geom name="block" type="box" '
            f'size="0.6 1.0 {h!r}" contype="0" conaffinity="1" friction="0.8" '
            'rgba="0.5 0.5 0.55 1"/></body>'
        )

    def approach_height(self) -> float:
        """The block's top, m."""
        return self.spec.top_m


class WallEnvironment(Environment):
    """``wall``: a plate of mass ``m_l`` on a vertical slide (``K_e``, ``B_e``), its top at
    ``top``, weight compensated."""

    def worldbody_xml(self) -> str:
        """The ground and the sprung plate."""
        s = self.spec
        return GROUND_XML + (
            f'<body name="wall" pos="{s.x_m!r} 0 {s.top_m - 0.1!r}" gravcomp="1">'
            f'<joint name="wall" type="slide" axis="0 0 1" stiffness="{s.K_e!r}" '
            f'damping="{s.B_e!r}" range="-0.5 0.5"/>'
            f'<inertial pos="0 0 0" mass="{s.m_l!r}" diaginertia="50 50 50"/>'
            '<geom name="wall" type="box" size="0.8 1.2 0.1" contype="0" conaffinity="1" '
            'friction="0.8" rgba="0.3 0.5 0.8 1" mass="0"/></body>'
        )

    def approach_height(self) -> float:
        """The plate's top, m."""
        return self.spec.top_m


class LogEnvironment(Environment):
    """``log``: a free (or anchored) log that :meth:`grasp` ties to the tool point with a
    ball-joint equality between the site ``tool`` and the log's grasp point."""

    top_under_tool = False

    def __init__(self, spec: EnvironmentSpec) -> None:
        super().__init__(spec)
        self._eq = -1
        self._centre = -1

    def worldbody_xml(self) -> str:
        """The ground and the log. The log's geom has contype 1 too, so that it lies on the
        ground (contype 0 everywhere let it sink through the ground and hang from the
        grapple at its full weight)."""
        s = self.spec
        r, half = s.log_radius, s.log_length / 2.0
        z = r if s.top is None else s.top - r - GRASP_CLEARANCE
        if s.log_anchored:
            z = r + ANCHOR_GAP if s.top is None else z
            # vertical: the tether's spring; horizontal: free, damped (dragged)
            joint = (f'<joint name="log" type="slide" axis="0 0 1" stiffness="{s.K_e!r}" '
                     f'damping="{s.B_e!r}" range="-0.5 0.5"/>'
                     f'<joint name="log_x" type="slide" axis="1 0 0" '
                     f'damping="{s.log_damping!r}"/>'
                     f'<joint name="log_y" type="slide" axis="0 1 0" '
                     f'damping="{s.log_damping!r}"/>')
        else:
            joint = f'<joint name="log" type="free" damping="{s.log_damping!r}"/>'
        grav = ' gravcomp="1"' if s.log_anchored else ""
        return GROUND_XML + (
            f'<body name="log" pos="{s.x_m!r} 0 {z!r}"{grav}>{joint}'
            f'<site name="log_centre" pos="0 0 {r + GRASP_CLEARANCE!r}" size="0.05"/>'
            f'<inertial pos="0 0 0" mass="{s.log_mass!r}" '
            f'diaginertia="{s.log_mass * r * r / 2!r} '
            f'{s.log_mass * (3 * r * r + 4 * half * half) / 12!r} '
            f'{s.log_mass * (3 * r * r + 4 * half * half) / 12!r}"/>'
            f'<geom name="log" type="capsule" fromto="0 {-half!r} 0 0 {half!r} 0" '
            f'size="{r!r}" contype="1" conaffinity="1" friction="0.9" rgba="0.5 0.3 0.15 1"'
            ' mass="0"/></body>'
        )

    def equality_xml(self) -> str:
        """The grasp: a ``connect`` between the tool and the log's grasp point, inactive."""
        return ('<connect name="grasp" site1="tool" site2="log_centre" active="false" '
                'solref="0.02 1"/>')

    def bind(self, plant: Plant) -> None:
        """Ids of the grasp equality and of the grasp point."""
        self._eq = plant.model.equality("grasp").id
        self._centre = plant.model.site("log_centre").id

    def reset(self, plant: Plant) -> None:
        """Open the grasp."""
        plant.data.eq_active[self._eq] = 0

    def grasp(self, plant: Plant) -> bool:
        """Close the grasp if the tool point is within 0.5 m of the grasp point."""
        d = plant.data
        gap = np.linalg.norm(d.site_xpos[plant.tool_site] - d.site_xpos[self._centre])
        if gap > 0.5:
            return False
        d.eq_active[self._eq] = 1
        plant.record_event("grasp", f"gap {gap:.3f} m")
        return True

    def release(self, plant: Plant) -> None:
        """Open the grasp."""
        plant.data.eq_active[self._eq] = 0

    def tool_forces(self, plant: Plant) -> list[tuple[FloatArray, FloatArray]]:
        """The grasped log's pull at the tool point, while grasped."""
        d = plant.data
        if not d.eq_active[self._eq]:
            return []
        return [(d.site_xpos[plant.tool_site].copy(), self._grasp_force(plant))]

    def _grasp_force(self, plant: Plant) -> FloatArray:
        """Force the grasped log exerts on the tool (world frame, N), from the equality's
        constraint force."""
        d = plant.data
        n = d.nefc
        rows = np.flatnonzero((d.efc_type[:n] == mujoco.mjtConstraint.mjCNSTR_EQUALITY)
                              & (d.efc_id[:n] == self._eq))
        if rows.size != 3:
            return np.zeros(3)
        # connect rows are world-frame translations; efc_force is the force on body1 (the
        # tool), checked in tests/sim against a hanging payload's weight
        return d.efc_force[rows]


class SoilEnvironment(Environment):
    """``soil``: a bin 4 m long and 6 m wide centred at ``x`` whose soil resists the tool
    point below the surface (z = 0) with the fundamental earthmoving equation."""

    def worldbody_xml(self) -> str:
        """Ground outside the bin, the bin's floor 1.5 m down."""
        s = self.spec
        x0, x1 = s.x_m - 2.0, s.x_m + 2.0
        return (
            f'<geom name="ground_near" type="box" pos="{(x0 - 15.0) / 2!r} 0 -0.5" '
            f'size="{(x0 + 15.0) / 2!r} 15 0.5" contype="0" conaffinity="1" '
            'rgba="0.55 0.5 0.4 1"/>'
            f'<geom name="ground_far" type="box" pos="{(x1 + 15.0) / 2!r} 0 -0.5" '
            f'size="{(15.0 - x1) / 2!r} 15 0.5" contype="0" conaffinity="1" '
            'rgba="0.55 0.5 0.4 1"/>'
            f'<geom name="bin_floor" type="box" pos="{s.x_m!r} 0 -1.6" size="2.0 3 0.1" '
            'contype="0" conaffinity="1" rgba="0.45 0.35 0.25 1"/>'
        )

    def contains(self, x: float, y: float) -> bool:
        """Whether a point (base frame, m) lies over the bin."""
        return abs(x - self.spec.x_m) < 2.0 and abs(y) < 3.0

    def force(self, plant: Plant) -> tuple[FloatArray, FloatArray]:
        """Tool point (m) and the soil's force on it (N), world frame."""
        p, v = plant.tool_point_state()
        if not self.contains(float(p[0]), float(p[1])):
            return p, np.zeros(3)
        mag = self.spec.soil_force_magnitude(-float(p[2]), plant.machine.spec.tool.width)
        speed = float(np.linalg.norm(v))
        if mag == 0.0 or speed < 1e-9:
            return p, np.zeros(3)
        return p, -mag * math.tanh(speed / self.spec.v_smooth) * v / speed

    def step(self, plant: Plant) -> None:
        """Apply the soil force at the tool point to the tool body."""
        d = plant.data
        p, F = self.force(plant)
        body = plant.tool_body
        d.xfrc_applied[body, :3] = F
        d.xfrc_applied[body, 3:] = np.cross(p - d.xipos[body], F)

    def tool_forces(self, plant: Plant) -> list[tuple[FloatArray, FloatArray]]:
        """The soil force at the tool point, when there is one."""
        p, F = self.force(plant)
        return [(p, F)] if np.any(F) else []


_REGISTRY: dict[str, type[Environment]] = {}
_BUNDLED = ("none", "block", "wall", "log", "soil")


def register_environment(name: str, cls: type[Environment], *,
                         replace: bool = False) -> type[Environment]:
    """Register an environment class under ``name`` (``Plant(machine, env=name)``).

    Parameters
    ----------
    name : str
        Non-empty name, no whitespace.
    cls : type
        A subclass of :class:`Environment`, built with the placed
        :class:`EnvironmentSpec`.
    replace : bool
        Allow replacing an environment already registered under ``name``.

    Returns
    -------
    type
        ``cls`` (so that the call can decorate a class through a lambda or wrapper).

    Raises
    ------
    ValueError
        For a bad or already taken name.
    TypeError
        If ``cls`` is not an :class:`Environment` subclass.
    """
    if not isinstance(name, str) or not name or any(c.isspace() for c in name):
        raise ValueError(f"environment name must be a non-empty word, got {name!r}")
    if not (isinstance(cls, type) and issubclass(cls, Environment)):
        raise TypeError(f"environment {name!r} must be an Environment subclass, got {cls!r}")
    if name in _REGISTRY and not replace:
        raise ValueError(f"environment {name!r} is already registered "
                         f"({_REGISTRY[name].__qualname__}); pass replace=True")
    _REGISTRY[name] = cls
    return cls


def unregister_environment(name: str) -> None:
    """Remove an environment registered from outside the package.

    Raises
    ------
    ValueError
        For a bundled or an unknown name.
    """
    if name in _BUNDLED:
        raise ValueError(f"environment {name!r} is bundled and cannot be removed")
    if name not in _REGISTRY:
        raise ValueError(f"environment {name!r} is not registered")
    del _REGISTRY[name]


def environment_class(name: str) -> type[Environment]:
    """The class registered under ``name``.

    Raises
    ------
    ValueError
        For an unknown name (the message lists the registered ones).
    """
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise ValueError(
            f"environment must be one of {tuple(_REGISTRY)}, got {name!r}") from None


def make_environment(spec: EnvironmentSpec | str) -> Environment:
    """The environment object of a spec (or of a name, with default parameters)."""
    if isinstance(spec, str):
        spec = EnvironmentSpec(name=spec)
    return environment_class(spec.name)(spec)


for _name, _cls in zip(_BUNDLED, (Environment, BlockEnvironment, WallEnvironment,
                                  LogEnvironment, SoilEnvironment), strict=True):
    register_environment(_name, _cls)
