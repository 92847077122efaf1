"""The hydraulic actuators of a machine and their moment-arm tables, made once per machine.

:class:`Actuators` lists a machine's cylinders and motors in valve order with their areas
and their moment arms ``dl/dq`` tabulated against the driven joint's angle (the analytic
geometry of :mod:`hydrohaptic.cylinder_geometry`, sampled). :meth:`Actuators.from_machine`
is the one cache of these tables: the estimators, coordinated control, identification and
the compiled kinematics all take them from it.

Example
-------
>>> import hydrohaptic as hh
>>> act = Actuators.from_machine(hh.load_machine("excavator-20t"))
>>> act.names
('swing', 'boom', 'stick', 'bucket')
>>> Actuators.from_machine(hh.load_machine("excavator-20t")) is act  # cached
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
