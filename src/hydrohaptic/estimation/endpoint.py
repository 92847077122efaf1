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

import numpy as np

from hydrohaptic.actuators import ARM_TABLE_POINTS, Actuators  # noqa: F401 - re-exported
from hydrohaptic.chain import FloatArray
from hydrohaptic.machine import Machine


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
