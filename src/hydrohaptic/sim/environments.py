"""Environments the simulated machine works in, as MJCF fragments plus their parameters.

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
"""

from __future__ import annotations

from dataclasses import dataclass, field

ENVIRONMENTS = ("none", "block", "wall", "log", "soil")
#: Gap between the grasp point and the top of the log, m (keeps the teeth off the bark).
GRASP_CLEARANCE = 0.25
#: Height of an anchored log's bark above the ground at rest, m.
ANCHOR_GAP = 0.02


@dataclass(frozen=True)
class EnvironmentSpec:
    """Geometry and parameters of an environment (SI units).

    Attributes
    ----------
    name : str
        One of :data:`ENVIRONMENTS`.
    x : float or None
        Forward distance (m, base frame) of the object's centre from the swing axis; None
        puts it under the tool of the machine's working pose.
    top : float or None
        Height (m) of the block's or wall plate's top surface; None puts it 0.1 m below the
        tool (teeth) of the machine's working pose.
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
        if self.name not in ENVIRONMENTS:
            raise ValueError(f"environment must be one of {ENVIRONMENTS}, got {self.name!r}")
        for key in ("m_l", "B_e", "K_e", "log_mass", "log_radius", "log_length",
                    "soil_density"):
            v = getattr(self, key)
            if not v > 0.0:
                raise ValueError(f"environment parameter {key} must be > 0, got {v!r}")

    @property
    def x_m(self) -> float:
        """Object position, m (6 m when not yet placed)."""
        return 6.0 if self.x is None else self.x

    @property
    def top_m(self) -> float:
        """Object top, m (0.6 m when not yet placed)."""
        return 0.6 if self.top is None else self.top

    def worldbody_xml(self) -> str:
        """Bodies and geoms for ``<worldbody>``. Environment geoms have conaffinity 1 (the
        machine's geoms, contype 1 and conaffinity 0, touch them); the log also has
        contype 1, so that it lies on the ground (contype 0 everywhere let it sink through
        the ground and hang from the grapple at its full weight)."""
        ground = (
            '<geom name="ground" type="plane" size="30 30 0.1" contype="0" conaffinity="1" '
            'rgba="0.55 0.5 0.4 1" friction="0.8"/>'
        )
        if self.name == "none":
            return ""
        if self.name == "block":
            h = self.top_m / 2.0
            return ground + (
                f'<body name="block" pos="{self.x_m!r} 0 {h!r}"><geom name="block" type="box" '
                f'size="0.6 1.0 {h!r}" contype="0" conaffinity="1" friction="0.8" '
                'rgba="0.5 0.5 0.55 1"/></body>'
            )
        if self.name == "wall":
            return ground + (
                f'<body name="wall" pos="{self.x_m!r} 0 {self.top_m - 0.1!r}" gravcomp="1">'
                f'<joint name="wall" type="slide" axis="0 0 1" stiffness="{self.K_e!r}" '
                f'damping="{self.B_e!r}" range="-0.5 0.5"/>'
                f'<inertial pos="0 0 0" mass="{self.m_l!r}" diaginertia="50 50 50"/>'
                '<geom name="wall" type="box" size="0.8 1.2 0.1" contype="0" conaffinity="1" '
                'friction="0.8" rgba="0.3 0.5 0.8 1" mass="0"/></body>'
            )
        if self.name == "log":
            r, half = self.log_radius, self.log_length / 2.0
            z = r if self.top is None else self.top - r - GRASP_CLEARANCE
            if self.log_anchored:
                z = r + ANCHOR_GAP if self.top is None else z
                # vertical: the tether's spring; horizontal: free, damped (dragged)
                joint = (f'<joint name="log" type="slide" axis="0 0 1" stiffness="{self.K_e!r}" '
                         f'damping="{self.B_e!r}" range="-0.5 0.5"/>'
                         f'<joint name="log_x" type="slide" axis="1 0 0" '
                         f'damping="{self.log_damping!r}"/>'
                         f'<joint name="log_y" type="slide" axis="0 1 0" '
                         f'damping="{self.log_damping!r}"/>')
            else:
                joint = f'<joint name="log" type="free" damping="{self.log_damping!r}"/>'
            grav = ' gravcomp="1"' if self.log_anchored else ""
            return ground + (
                f'<body name="log" pos="{self.x_m!r} 0 {z!r}"{grav}>{joint}'
                f'<site name="log_centre" pos="0 0 {r + GRASP_CLEARANCE!r}" size="0.05"/>'
                f'<inertial pos="0 0 0" mass="{self.log_mass!r}" '
                f'diaginertia="{self.log_mass * r * r / 2!r} '
                f'{self.log_mass * (3 * r * r + 4 * half * half) / 12!r} '
                f'{self.log_mass * (3 * r * r + 4 * half * half) / 12!r}"/>'
                f'<geom name="log" type="capsule" fromto="0 {-half!r} 0 0 {half!r} 0" '
                f'size="{r!r}" contype="1" conaffinity="1" friction="0.9" rgba="0.5 0.3 0.15 1"'
                ' mass="0"/></body>'
            )
        # soil: ground outside the bin, the bin's floor 1.5 m down
        x0, x1 = self.x_m - 2.0, self.x_m + 2.0
        return (
            f'<geom name="ground_near" type="box" pos="{(x0 - 15.0) / 2!r} 0 -0.5" '
            f'size="{(x0 + 15.0) / 2!r} 15 0.5" contype="0" conaffinity="1" '
            'rgba="0.55 0.5 0.4 1"/>'
            f'<geom name="ground_far" type="box" pos="{(x1 + 15.0) / 2!r} 0 -0.5" '
            f'size="{(15.0 - x1) / 2!r} 15 0.5" contype="0" conaffinity="1" '
            'rgba="0.55 0.5 0.4 1"/>'
            f'<geom name="bin_floor" type="box" pos="{self.x_m!r} 0 -1.6" size="2.0 3 0.1" '
            'contype="0" conaffinity="1" rgba="0.45 0.35 0.25 1"/>'
        )

    def soil_contains(self, x: float, y: float) -> bool:
        """Whether a point (base frame, m) lies over the soil bin."""
        return self.name == "soil" and abs(x - self.x_m) < 2.0 and abs(y) < 3.0

    def soil_force_magnitude(self, depth: float, width: float) -> float:
        """Fundamental-earthmoving-equation force (N) at tooth depth ``depth`` (m) below the
        surface for a cutting width ``width`` (m); zero above the surface."""
        if depth <= 0.0:
            return 0.0
        g = 9.80665
        return width * depth * (self.soil_density * g * depth * self.N_gamma
                                + self.soil_cohesion * self.N_c)
