"""Check a machine model against independent references: pinocchio and MuJoCo.

The exported URDF is parsed by pinocchio (RNEA, CRBA, frame placements) and the exported
MJCF by MuJoCo (site positions, tendon lengths, the four-bar equality); hydrohaptic's own
kinematics and dynamics must agree with both. ``hydrohaptic demo`` runs this live; the
test-suite runs it with tighter sampling.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from hydrohaptic.chain import FloatArray
from hydrohaptic.machine import Machine


def pinocchio_model(machine: Machine) -> tuple[Any, Any]:
    """(model, data) of pinocchio built from ``machine.to_urdf()``, with its gravity."""
    import pinocchio as pin

    model = pin.buildModelFromXML(machine.to_urdf())
    model.gravity.linear = np.array([0.0, 0.0, -machine.spec.gravity])
    return model, model.createData()


def mujoco_model(machine: Machine) -> tuple[Any, Any]:
    """(model, data) of MuJoCo compiled from ``machine.to_mjcf()``."""
    import mujoco

    model = mujoco.MjModel.from_xml_string(machine.to_mjcf())
    return model, mujoco.MjData(model)


def set_mujoco_pose(machine: Machine, model: Any, data: Any, q: FloatArray) -> None:
    """Write joint angles q (rad) into MuJoCo's qpos, closing the four-bar consistently."""
    import mujoco

    for name, qi in zip(machine.joint_names, q, strict=True):
        data.qpos[model.joint(name).qposadr[0]] = qi
    lk = machine.spec.linkage
    if lk is not None:
        geo = next(g for g in machine.cylinders.values() if g.linkage is not None)
        assert geo.linkage is not None
        phi_r, phi_c = geo.linkage.angles(float(q[machine.joint_names.index(lk.joint)]))
        data.qpos[model.joint("rocker").qposadr[0]] = phi_r
        data.qpos[model.joint("coupler").qposadr[0]] = phi_c
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    mujoco.mj_tendon(model, data)


@dataclass(frozen=True)
class ModelCheck:
    """Largest disagreements over the sampled states (m for positions, relative else)."""

    samples: int
    fk_vs_mujoco_m: float
    fk_vs_pinocchio_m: float
    rnea_vs_pinocchio_rel: float
    gravity_vs_pinocchio_rel: float
    mass_matrix_vs_pinocchio_rel: float
    jacobian_vs_fd: float
    moment_arm_vs_fd: float
    cylinder_length_vs_mujoco_m: float
    four_bar_closure_m: float

    def as_dict(self) -> dict[str, float | int]:
        """Plain dict for JSON output."""
        return asdict(self)


def _rel(a: FloatArray, b: FloatArray) -> float:
    return float(np.max(np.abs(a - b)) / max(1.0, float(np.max(np.abs(b)))))


def random_states(
    machine: Machine, samples: int, seed: int
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Random (q, qd, qdd) within the joint limits: rates up to 1 rad/s, accel. 2 rad/s^2."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(machine.lower, machine.upper, size=(samples, machine.n))
    qd = rng.uniform(-1.0, 1.0, size=(samples, machine.n))
    qdd = rng.uniform(-2.0, 2.0, size=(samples, machine.n))
    return q, qd, qdd


def check_machine(machine: Machine, samples: int = 200, seed: int = 0) -> ModelCheck:
    """Compare kinematics and dynamics with pinocchio and MuJoCo on random states."""
    import pinocchio as pin

    pm, pd = pinocchio_model(machine)
    mm, md = mujoco_model(machine)
    q, qd, qdd = random_states(machine, samples, seed)
    tau = machine.inverse_dynamics(q, qd, qdd)
    zero = np.zeros_like(q)
    grav = machine.gravity_torque(q)
    tool_link = machine.spec.tool.link
    fk_mj = fk_pin = rnea = gr = mass = jac = arm = cyl = closure = 0.0
    eps = 1e-6
    for k in range(samples):
        qk = q[k]
        p_tip = machine.forward_kinematics(qk)
        set_mujoco_pose(machine, mm, md, qk)
        fk_mj = max(fk_mj, float(np.max(np.abs(md.site("tool").xpos - p_tip))))
        pin.forwardKinematics(pm, pd, qk)
        pin.updateFramePlacements(pm, pd)
        T = pd.oMf[pm.getFrameId(tool_link, pin.BODY)]
        tool_xyz = np.asarray(machine.spec.tool.xyz)
        fk_pin = max(fk_pin, float(np.max(np.abs(T.translation + T.rotation @ tool_xyz - p_tip))))
        rnea = max(rnea, _rel(tau[k], pin.rnea(pm, pd, qk, qd[k], qdd[k])))
        gr = max(gr, _rel(grav[k], pin.rnea(pm, pd, qk, zero[k], zero[k])))
        M_pin = pin.crba(pm, pd, qk)
        M_pin = np.triu(M_pin) + np.triu(M_pin, 1).T
        mass = max(mass, _rel(machine.mass_matrix(qk), M_pin))
        J = machine.jacobian(qk)
        J_fd = np.empty_like(J)
        for i in range(machine.n):
            dq = np.zeros(machine.n)
            dq[i] = eps
            J_fd[:, i] = (machine.forward_kinematics(qk + dq)
                          - machine.forward_kinematics(qk - dq)) / (2 * eps)
        jac = max(jac, float(np.max(np.abs(J - J_fd))))
        for name, geo in machine.cylinders.items():
            qi = float(qk[geo.joint_index])
            length, dl = geo.length_and_arm(qi)
            lo = max(qi - eps, float(machine.lower[geo.joint_index]))
            hi = min(qi + eps, float(machine.upper[geo.joint_index]))
            fd = (geo.length(hi) - geo.length(lo)) / (hi - lo)
            arm = max(arm, abs(dl - fd))
            cyl = max(cyl, abs(md.ten_length[mm.tendon(name).id] - length))
        if machine.spec.linkage is not None:
            closure = max(closure, float(np.max(np.abs(
                md.site("coupler_end").xpos - md.site("coupler_pin").xpos))))
    return ModelCheck(samples, fk_mj, fk_pin, rnea, gr, mass, jac, arm, cyl, closure)
