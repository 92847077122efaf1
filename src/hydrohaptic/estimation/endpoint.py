"""Endpoint force from cylinder pressures (seed 000 section 4, seed 001 section 4).

The chain of equations, per sample:

1. Actuator force from the chamber pressures, ``F_i = p_head,i A_head,i - p_rod,i A_rod,i``
   (N along a cylinder; for a motor the torque ``D (p_A - p_B)``, N m, D in m^3/rad),
   optionally less the identified seal friction ``F_fric(v_i)``.
2. Joint torque through the moment arm (virtual work), ``tau_act,j = F_i dl_i/dq_j``
   (the bucket's arm includes the four-bar); a motor's torque is its joint torque.
3. External joint torque ``tau_ext = tau_model(q, qd, qdd) - tau_act`` with the rigid-body
   model ``M(q) qdd + c(q, qd) + g(q)``: the plant obeys ``M qdd + c + g = tau_act + tau_ext``.
4. Endpoint force ``F_end_B`` from ``tau_ext = J^T w``: ``method="wrench"`` solves for the
   force and the moment about the arm's plane normal (exact for any contact point on the
   tool link; square for swing + 3 planar joints), ``method="point"`` for the force alone at
   the tool point (``J^-T`` of the linear Jacobian; least squares, optionally weighted, where
   J is not square — with two planar joints this is seed 000's r-z plane form).

Example
-------
>>> import numpy as np, hydrohaptic as hh
>>> from hydrohaptic.estimation.endpoint import Actuators, endpoint_force
>>> m = hh.load_machine("excavator-20t")
>>> act = Actuators.from_machine(m)
>>> act.names
('swing', 'boom', 'stick', 'bucket')
>>> q = np.array([0.0, 0.3, -1.5, -1.0])
>>> F = np.array([1000.0, 0.0, 20000.0])
>>> tau_ext = m.jacobian(q).T @ F
>>> np.allclose(endpoint_force(m, q, tau_ext, method="point"), F)
True
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hydrohaptic.chain import FloatArray
from hydrohaptic.machine import Machine

#: Points of the moment-arm tables (uniform in the joint angle over its range).
ARM_TABLE_POINTS = 4001
#: Tables already made, per machine description and table size (tabulating takes ~1 s).
_TABLES: dict[tuple[str, str, int], Actuators] = {}


@dataclass(frozen=True)
class Actuators:
    """Hydraulic actuators of a machine in valve order (the plant's and the logs').

    Attributes
    ----------
    names : tuple of str
        Valve / actuator names, joint order.
    joint_index : (n_a,) int array
        Chain index of the joint each actuator drives.
    area_head, area_rod : (n_a,) arrays
        Piston and annulus areas, m^2 (cylinder count included); for a motor both are its
        displacement per joint radian, m^3/rad.
    is_motor : (n_a,) bool array
    q_grid : (n_a, P) array
        Joint angles of the moment-arm tables, rad.
    arm_grid : (n_a, P) array
        Moment arm dl/dq on ``q_grid``, m/rad (1 for motors: torque = force).
    """

    names: tuple[str, ...]
    joint_index: np.ndarray
    area_head: FloatArray
    area_rod: FloatArray
    is_motor: np.ndarray
    q_grid: FloatArray
    arm_grid: FloatArray

    @classmethod
    def from_machine(cls, machine: Machine, points: int = ARM_TABLE_POINTS) -> Actuators:
        """Cylinders and motors of ``machine``; moment arms tabulated from the analytic
        geometry (piecewise-linear interpolation error < 1e-6 m/rad with the default).

        The tables are made once per machine description (its name and content) and
        size, and then shared by every block that needs them (the one cache of moment-arm
        tables: estimators, coordinated control, identification)."""
        key = (machine.name, machine.spec.model_dump_json(), points)
        act = _TABLES.get(key)
        if act is None:
            act = cls._tabulate(machine, points)
            _TABLES[key] = act
        return act

    @classmethod
    def _tabulate(cls, machine: Machine, points: int) -> Actuators:
        rows: list[tuple[int, str, bool, float, float, FloatArray, FloatArray]] = []
        for cyl in machine.spec.cylinders:
            geo = machine.cylinders[cyl.name]
            j = geo.joint_index
            grid = np.linspace(float(machine.lower[j]), float(machine.upper[j]), points)
            arm = np.array([geo.moment_arm(float(x)) for x in grid])
            rows.append((j, cyl.name, False, geo.area_head, geo.area_rod, grid, arm))
        for mot in machine.spec.motors:
            j = machine.joint_names.index(mot.joint)
            grid = np.linspace(float(machine.lower[j]), float(machine.upper[j]), points)
            rows.append((j, mot.name, True, mot.displacement, mot.displacement, grid,
                         np.ones(points)))
        rows.sort(key=lambda r: r[0])
        return cls(
            names=tuple(r[1] for r in rows),
            joint_index=np.array([r[0] for r in rows], dtype=np.int64),
            area_head=np.array([r[3] for r in rows]),
            area_rod=np.array([r[4] for r in rows]),
            is_motor=np.array([r[2] for r in rows], dtype=bool),
            q_grid=np.array([r[5] for r in rows]),
            arm_grid=np.array([r[6] for r in rows]),
        )

    @property
    def n(self) -> int:
        """Number of actuators."""
        return len(self.names)

    def moment_arms(self, q: FloatArray) -> FloatArray:
        """dl_i/dq_j of each actuator at joint angles ``q`` (N, n_joints) -> (N, n_a), m/rad."""
        Q = np.atleast_2d(np.asarray(q, dtype=float))
        out = np.empty((Q.shape[0], self.n))
        for i in range(self.n):
            out[:, i] = np.interp(Q[:, self.joint_index[i]], self.q_grid[i], self.arm_grid[i])
        return out[0] if np.ndim(q) == 1 else out

    def torque_from_force(self, F: FloatArray, arm: FloatArray, n_joints: int) -> FloatArray:
        """Joint torques (N m) of actuator forces ``F`` (N) with moment arms ``arm``."""
        F = np.atleast_2d(F)
        tau = np.zeros((F.shape[0], n_joints))
        for i in range(self.n):
            tau[:, self.joint_index[i]] += F[:, i] * np.atleast_2d(arm)[:, i]
        return tau[0] if np.ndim(arm) == 1 and F.shape[0] == 1 else tau


def actuator_names(machine: Machine) -> tuple[str, ...]:
    """Actuator names in :class:`Actuators` order (by driven joint), without tabulating."""
    rows = [(machine.cylinders[c.name].joint_index, c.name) for c in machine.spec.cylinders]
    rows += [(machine.joint_names.index(mt.joint), mt.name) for mt in machine.spec.motors]
    return tuple(name for _, name in sorted(rows, key=lambda r: r[0]))


def actuator_force(p_head: FloatArray, p_rod: FloatArray, area_head: FloatArray,
                   area_rod: FloatArray) -> FloatArray:
    """``F = p_head A_head - p_rod A_rod``: N (Pa times m^2), or N m for a motor."""
    return np.asarray(p_head) * area_head - np.asarray(p_rod) * area_rod


def joint_torque_from_pressures(act: Actuators, q: FloatArray, p_head: FloatArray,
                                p_rod: FloatArray, n_joints: int,
                                force_offset: FloatArray | None = None) -> FloatArray:
    """Actuator joint torques ``tau_act = F dl/dq`` (N m) from chamber pressures (Pa).

    Parameters
    ----------
    act : Actuators
    q : (N, n_joints) array
        Joint angles, rad.
    p_head, p_rod : (N, n_a) arrays
        Chamber pressures, Pa (motor: port A, port B).
    n_joints : int
    force_offset : (n_a,) array, optional
        Subtracted from each actuator force (N): a tare or a calibration offset.
    """
    F = actuator_force(p_head, p_rod, act.area_head, act.area_rod)
    if force_offset is not None:
        F = F - force_offset
    return act.torque_from_force(np.atleast_2d(F), np.atleast_2d(act.moment_arms(q)), n_joints)


def external_torque(tau_model: FloatArray, tau_act: FloatArray) -> FloatArray:
    """``tau_ext = tau_model - tau_act`` (N m): the torque the environment must supply for the
    model (rigid body + friction) to balance the actuators (seed 001: "real minus
    estimated" with the opposite sign convention, the torque *on* the arm)."""
    return np.asarray(tau_model) - np.asarray(tau_act)


def plane_normal_B(machine: Machine, q: FloatArray) -> FloatArray:
    """Axis (base frame, unit) of the planar joints at ``q``: the normal of the arm's plane."""
    idx = machine.planar_index
    if not idx:
        raise ValueError(f"{machine.name}: no planar joints")
    J = machine.jacobian_full(np.asarray(q, dtype=float))
    z = J[3:, idx[0]]
    return np.asarray(z / np.linalg.norm(z))


def endpoint_force(machine: Machine, q: FloatArray, tau_ext: FloatArray,
                   method: str = "wrench", weights: FloatArray | None = None) -> FloatArray:
    """Force of the environment on the tool, base frame, N, from external joint torques.

    Parameters
    ----------
    machine : Machine
    q : (n,) or (N, n) array
        Joint angles, rad.
    tau_ext : (n,) or (N, n) array
        External joint torques, N m.
    method : {"wrench", "point"}
        ``"wrench"``: unknowns are F (3) and the moment about the arm-plane normal
        (contact anywhere on the tool link); ``"point"``: F alone, acting at the tool point.
        Non-square systems are solved in the (weighted) least-squares sense.
    weights : (n,) or (N, n) array, optional
        Weights of the joint equations (e.g. 1 / torque-error variance), per sample if 2-D.

    Returns
    -------
    (3,) or (N, 3) array, N
    """
    if method not in ("wrench", "point"):
        raise ValueError(f"method must be 'wrench' or 'point', got {method!r}")
    Q = np.atleast_2d(np.asarray(q, dtype=float))
    T = np.atleast_2d(np.asarray(tau_ext, dtype=float))
    N, n = Q.shape
    W = np.ones((1, n)) if weights is None else np.atleast_2d(np.asarray(weights, dtype=float))
    W = np.sqrt(np.broadcast_to(W, (N, n)))
    out = np.zeros((N, 3))
    for k in range(N):
        J = machine.jacobian_full(Q[k])
        if method == "wrench" and machine.planar_index:
            axis = J[3:, machine.planar_index[0]]
            A = np.vstack([J[:3], axis @ J[3:]]).T  # tau = A [F; M_n]
        else:
            A = J[:3].T
        w = W[k]
        sol = np.linalg.lstsq(A * w[:, None], T[k] * w, rcond=1e-10)[0]
        out[k] = sol[:3]
    return out[0] if np.ndim(q) == 1 else out
