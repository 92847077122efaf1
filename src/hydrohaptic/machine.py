"""The :class:`Machine`: a validated description with its kinematics, dynamics and exports.

>>> import numpy as np, hydrohaptic as hh
>>> m = hh.load_machine("excavator-20t")
>>> m.joint_names
('swing', 'boom', 'stick', 'bucket')
>>> tau = m.gravity_torque(np.array([0.0, 0.3, -1.5, -1.0]))
"""

from __future__ import annotations

from functools import cached_property
from pathlib import Path

import numpy as np

from hydrohaptic import dynamics, export, kinematics
from hydrohaptic.chain import Chain, FloatArray
from hydrohaptic.cylinder_geometry import CylinderGeometry, LinkageError, build_cylinders
from hydrohaptic.machines.loader import MachineError, load_spec
from hydrohaptic.machines.schema import MachineSpec

#: Samples per joint range when checking that cylinder strokes cover the joint limits.
_RANGE_SAMPLES = 181


class Machine:
    """A hydraulic machine arm: description (model) plus pure-function methods on states.

    Parameters
    ----------
    spec : MachineSpec
        Validated description.
    path : Path, optional
        File it came from (named in errors).

    Raises
    ------
    MachineError
        If the geometry is inconsistent: a cylinder whose stroke does not cover its joint
        range, a linkage that cannot close within the joint limits.
    """

    def __init__(self, spec: MachineSpec, path: Path | None = None) -> None:
        self.spec = spec
        self.path = path
        where = str(path) if path is not None else spec.name
        try:
            self.chain = Chain.from_spec(spec)
            self.cylinders: dict[str, CylinderGeometry] = build_cylinders(spec, self.chain)
        except ValueError as exc:
            raise MachineError(f"{where}: {exc}") from None
        self._check_strokes(where)

    def _check_strokes(self, where: str) -> None:
        tol = 1e-3  # m: end-of-stroke cushions and rounding of the published figures
        for ci, (name, geo) in enumerate(self.cylinders.items()):
            j = geo.joint_index
            lo, hi = float(self.chain.lower[j]), float(self.chain.upper[j])
            for q in np.linspace(lo, hi, _RANGE_SAMPLES):
                try:
                    length, arm = geo.length_and_arm(float(q))
                except LinkageError as exc:
                    raise MachineError(
                        f"{where}: linkage: {exc} (within joint {geo.spec.joint!r} limits "
                        f"[{lo}, {hi}] rad)"
                    ) from None
                if not geo.length_min - tol <= length <= geo.length_max + tol:
                    raise MachineError(
                        f"{where}: cylinders[{ci}] ({name!r}): pin-to-pin length {length:.4f} m"
                        f" at joint {geo.spec.joint!r} = {q:.4f} rad is outside the stroke "
                        f"[{geo.length_min:.4f}, {geo.length_max:.4f}] m (value: "
                        f"lower={lo}, upper={hi})"
                    )
                if abs(arm) < 1e-3:
                    raise MachineError(
                        f"{where}: cylinders[{ci}] ({name!r}): moment arm vanishes at joint "
                        f"{geo.spec.joint!r} = {q:.4f} rad (dead point inside the limits)"
                    )

    # ------------------------------------------------------------------ description

    @property
    def name(self) -> str:
        """Machine name, e.g. ``"excavator-20t"``."""
        return self.spec.name

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Moving joints in chain order."""
        return self.chain.joint_names

    @property
    def n(self) -> int:
        """Number of moving joints."""
        return self.chain.n

    @property
    def lower(self) -> FloatArray:
        """Lower joint limits, rad."""
        return self.chain.lower

    @property
    def upper(self) -> FloatArray:
        """Upper joint limits, rad."""
        return self.chain.upper

    def with_parameters(self, pi: FloatArray) -> Machine:
        """A copy of the machine whose links have other inertial parameters (n, 10)."""
        clone = object.__new__(Machine)
        clone.spec, clone.path = self.spec, self.path
        clone.chain = self.chain.with_parameters(pi)
        clone.cylinders = self.cylinders
        return clone

    # ------------------------------------------------------------------ kinematics

    def forward_kinematics(self, q: FloatArray) -> FloatArray:
        """Tool-point position in the base frame, m, shape (3,)."""
        return kinematics.forward_kinematics(self.chain, q)

    def link_frames(self, q: FloatArray) -> dict[str, tuple[FloatArray, FloatArray]]:
        """Pose (R_B, p_B) of every link frame and of the tool point, in the base frame."""
        return kinematics.link_frames(self.chain, q)

    def jacobian(self, q: FloatArray) -> FloatArray:
        """Linear tool-point Jacobian in the base frame, (3, n), m/rad."""
        return kinematics.jacobian(self.chain, q)

    def jacobian_full(self, q: FloatArray) -> FloatArray:
        """Geometric Jacobian (linear rows 0-2, angular rows 3-5), (6, n)."""
        return kinematics.jacobian_full(self.chain, q)

    def tip_velocity_to_joint_rates(
        self, q: FloatArray, v_tip: FloatArray, **kwargs: object
    ) -> kinematics.RateMapping:
        """Coordinated control, see :func:`hydrohaptic.kinematics.tip_velocity_to_joint_rates`."""
        return kinematics.tip_velocity_to_joint_rates(self.chain, q, v_tip, **kwargs)  # type: ignore[arg-type]

    def cylinder_lengths(self, q: FloatArray) -> dict[str, float]:
        """Pin-to-pin length of every cylinder at joint angles q, m."""
        q = np.asarray(q, dtype=float)
        return {k: g.length(float(q[g.joint_index])) for k, g in self.cylinders.items()}

    def cylinder_moment_arms(self, q: FloatArray) -> dict[str, float]:
        """dl/dq of every cylinder at joint angles q, m/rad."""
        q = np.asarray(q, dtype=float)
        return {k: g.moment_arm(float(q[g.joint_index])) for k, g in self.cylinders.items()}

    def cylinder_rates(self, q: FloatArray, qd: FloatArray) -> dict[str, float]:
        """Cylinder extension rates dl/dt = (dl/dq) qd, m/s."""
        qd = np.asarray(qd, dtype=float)
        arms = self.cylinder_moment_arms(q)
        return {k: arms[k] * float(qd[g.joint_index]) for k, g in self.cylinders.items()}

    # ------------------------------------------------------------------ dynamics

    def inverse_dynamics(self, q: FloatArray, qd: FloatArray, qdd: FloatArray) -> FloatArray:
        """Joint torques, N m, rigid body only: M(q) qdd + C(q, qd) qd + g(q)."""
        return dynamics.inverse_dynamics(self.chain, q, qd, qdd)

    def gravity_torque(self, q: FloatArray) -> FloatArray:
        """Joint torques balancing gravity, N m."""
        return dynamics.gravity_torque(self.chain, q)

    def mass_matrix(self, q: FloatArray) -> FloatArray:
        """Joint-space inertia matrix, kg m^2, (n, n)."""
        return dynamics.mass_matrix(self.chain, q)

    def regressor(self, q: FloatArray, qd: FloatArray, qdd: FloatArray) -> FloatArray:
        """Full joint-torque regressor Y with tau = Y pi, see :func:`dynamics.regressor`."""
        return dynamics.regressor(self.chain, q, qd, qdd)

    @cached_property
    def base_parameters(self) -> dynamics.BaseParameters:
        """Identifiable parameter combinations of this machine."""
        return dynamics.base_parameters(self.chain)

    @cached_property
    def planar_arm(self) -> dynamics.PlanarArm:
        """Planar-arm parameters of ``planar_joints`` (seed 001 Fig. 6 notation).

        Raises
        ------
        ValueError
            If the description names no planar joints.
        """
        if not self.spec.planar_joints:
            raise ValueError(f"machine {self.name!r} declares no planar_joints")
        return dynamics.planar_arm(self.chain, self.spec.planar_joints)

    @property
    def planar_index(self) -> tuple[int, ...]:
        """Chain indices of the planar joints."""
        return tuple(self.joint_names.index(j) for j in self.spec.planar_joints)

    @property
    def arm_index(self) -> tuple[int, ...]:
        """Chain indices of the arm's joints: the declared ``planar_joints``, or, where the
        description declares none, every joint after the first (the swing or cabin).

        >>> import hydrohaptic as hh
        >>> hh.load_machine("feller-buncher").arm_index
        (1, 2, 3, 4)
        """
        return self.planar_index or tuple(range(1, self.n))

    @property
    def lift_index(self) -> int:
        """Chain index of the joint that raises and lowers the arm (an excavator's boom):
        the first of :attr:`arm_index`, else the only joint.

        >>> import hydrohaptic as hh
        >>> m = hh.load_machine("log-loader-215")
        >>> m.joint_names[m.lift_index]
        'boom'
        """
        arm = self.arm_index
        return arm[0] if arm else 0

    # ------------------------------------------------------------------ export

    def to_urdf(self) -> str:
        """URDF text of the serial chain (cylinders and four-bar as comments)."""
        return export.to_urdf(self)

    def to_mjcf(self) -> str:
        """MJCF text: the chain, the four-bar closed by an equality, cylinders as tendons."""
        return export.to_mjcf(self)

    def __repr__(self) -> str:
        return f"Machine({self.name!r}, joints={self.joint_names})"


def load_machine(name_or_path: str | Path) -> Machine:
    """Load a bundled machine by name, or a machine description TOML file.

    Parameters
    ----------
    name_or_path : str or Path
        ``"excavator-20t"``, ``"log-loader-215"``, ``"feller-buncher"`` or a file path.

    Raises
    ------
    MachineError
        If the file is missing, not TOML, or fails validation; the message names the file,
        the field and the value.
    """
    spec, path = load_spec(name_or_path)
    return Machine(spec, path)


def machine_from_spec(spec: MachineSpec | dict[str, object]) -> Machine:
    """Build a machine from a spec object or a plain dict (validated)."""
    if isinstance(spec, dict):
        from pydantic import ValidationError

        from hydrohaptic.machines.loader import format_validation_error

        try:
            spec = MachineSpec.model_validate(spec)
        except ValidationError as exc:
            raise MachineError(format_validation_error("<dict>", exc)) from None
    return Machine(spec)
