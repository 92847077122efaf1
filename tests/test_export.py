"""URDF and MJCF exports load in pinocchio and MuJoCo with the right structure."""

from __future__ import annotations

import mujoco
import numpy as np

import hydrohaptic as hh
from hydrohaptic.model_check import mujoco_model, pinocchio_model


def test_urdf_joint_names_and_limits(machine: hh.Machine) -> None:
    pm, _ = pinocchio_model(machine)
    assert tuple(pm.names)[1:] == machine.joint_names
    np.testing.assert_allclose(pm.lowerPositionLimit, machine.lower)
    np.testing.assert_allclose(pm.upperPositionLimit, machine.upper)
    total = sum(lk.mass for lk in machine.spec.links)
    assert sum(pm.inertias[i].mass for i in range(1, pm.njoints)) == total


def test_mjcf_structure(machine: hh.Machine) -> None:
    mm, md = mujoco_model(machine)
    for name in machine.joint_names:
        assert mm.joint(name).type == mujoco.mjtJoint.mjJNT_HINGE
    assert mm.ntendon == len(machine.cylinders)
    assert mm.nu == len(machine.cylinders) + len(machine.spec.motors)
    assert mm.opt.timestep == 0.001
    assert mm.opt.gravity[2] == -machine.spec.gravity
    if machine.spec.linkage is not None:
        assert mm.neq == 1 and mm.eq_type[0] == mujoco.mjtEq.mjEQ_CONNECT
    # arm geoms never collide with each other (contype 1, conaffinity 0)
    assert np.all(mm.geom_conaffinity == 0)


def test_mjcf_four_bar_holds_under_gravity(excavator: hh.Machine) -> None:
    """Closed by the equality, the linkage stays assembled as the arm falls for 0.2 s."""
    from hydrohaptic.model_check import set_mujoco_pose

    mm, md = mujoco_model(excavator)
    set_mujoco_pose(excavator, mm, md, np.array([0.0, 0.2, -1.5, -1.0]))
    for _ in range(200):
        mujoco.mj_step(mm, md)
    gap = np.linalg.norm(md.site("coupler_end").xpos - md.site("coupler_pin").xpos)
    assert gap < 2e-3
    assert np.all(np.isfinite(md.qpos))
