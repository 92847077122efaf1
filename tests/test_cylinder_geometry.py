"""Cylinder lengths and moment arms: finite differences, MuJoCo tendons, force balance."""

from __future__ import annotations

import numpy as np
import pytest

import hydrohaptic as hh
from hydrohaptic.model_check import mujoco_model, random_states, set_mujoco_pose


def test_moment_arm_matches_finite_difference_of_length(machine: hh.Machine) -> None:
    for geo in machine.cylinders.values():
        lo, hi = machine.lower[geo.joint_index], machine.upper[geo.joint_index]
        for q in np.linspace(lo + 1e-4, hi - 1e-4, 300):
            fd = (geo.length(q + 1e-7) - geo.length(q - 1e-7)) / 2e-7
            assert geo.moment_arm(q) == pytest.approx(fd, abs=1e-6)


def test_lengths_equal_mujoco_tendons_and_four_bar_closes(machine: hh.Machine) -> None:
    mm, md = mujoco_model(machine)
    q, _, _ = random_states(machine, 300, seed=4)
    for qk in q:
        set_mujoco_pose(machine, mm, md, qk)
        for name, length in machine.cylinder_lengths(qk).items():
            assert md.ten_length[mm.tendon(name).id] == pytest.approx(length, abs=1e-9)
        if machine.spec.linkage is not None:
            np.testing.assert_allclose(md.site("coupler_end").xpos, md.site("coupler_pin").xpos,
                                       atol=1e-9)


def test_stroke_covers_joint_range_and_inverse_map(excavator: hh.Machine) -> None:
    for geo in excavator.cylinders.values():
        j = geo.joint_index
        lo, hi = float(excavator.lower[j]), float(excavator.upper[j])
        lengths = [geo.length(q) for q in np.linspace(lo, hi, 100)]
        assert min(lengths) >= geo.length_min - 1e-3
        assert max(lengths) <= geo.length_max + 1e-3
        q_mid = 0.3 * lo + 0.7 * hi
        assert geo.angle_of_length(geo.length(q_mid), lo, hi) == pytest.approx(q_mid, abs=1e-9)


def test_virtual_work_cylinder_force_to_joint_torque(excavator: hh.Machine) -> None:
    """tau = F dl/dq must equal MuJoCo's generalised force from the tendon actuator."""
    import mujoco

    mm, md = mujoco_model(excavator)
    q = np.array([0.2, 0.1, -1.4, -0.8])
    set_mujoco_pose(excavator, mm, md, q)
    force_N = 1.0e5
    for name in ("boom", "stick"):
        md.ctrl[:] = 0.0
        md.ctrl[mm.actuator(name).id] = force_N
        mujoco.mj_forward(mm, md)
        geo = excavator.cylinders[name]
        dof = mm.joint(geo.spec.joint).dofadr[0]
        assert md.qfrc_actuator[dof] == pytest.approx(force_N * geo.moment_arm(q[geo.joint_index]),
                                                      rel=1e-9)


def test_excavator_moment_arms_are_plausible(excavator: hh.Machine) -> None:
    """Arms of 0.1-0.9 m: with 35 MPa the boom lifts ~2x the front's gravity torque."""
    q = np.array([0.0, 0.0, -1.57, -1.0])
    arms = excavator.cylinder_moment_arms(q)
    assert 0.1 < abs(arms["bucket"]) < 0.9
    boom = excavator.cylinders["boom"]
    tau_max = boom.area_head * excavator.spec.supply.p_working * abs(arms["boom"])
    tau_g = abs(excavator.gravity_torque(q)[1])
    assert 1.5 < tau_max / tau_g < 6.0
