"""The joint-servo inputs' compiled twins (sim.joint_servo) against their Python references,
to the bit: the cylinders' moment arms, the inverse flow model, the ``excite`` input along a
run of the plant; and the four-bar's error where it cannot close."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import hydrohaptic as hh
from hydrohaptic.sim import Plant
from hydrohaptic.sim.inputs import (
    joint_rate_to_valve,
    joint_rate_to_valve_reference,
    make_input,
)
from hydrohaptic.sim.joint_servo import ServoTables, length_arm_kernel

MACHINES = hh.available_machines()


@pytest.mark.parametrize("name", MACHINES)
def test_moment_arms_equal_the_geometry(name: str) -> None:
    m = hh.load_machine(name)
    for cyl in m.cylinders.values():
        j = cyl.joint_index
        span = m.upper[j] - m.lower[j]
        for q in np.linspace(m.lower[j] - 0.02 * span, m.upper[j] + 0.02 * span, 401):
            length, arm, status = length_arm_kernel(np.asarray(cyl._terms), float(q))
            assert status == 0
            assert (length, arm) == cyl.length_and_arm(float(q)), (name, cyl.spec.name, q)


@pytest.mark.parametrize("name", MACHINES)
def test_inverse_flow_equals_the_reference(name: str) -> None:
    """Random poses, rates and chamber pressures, with and without the overlap and the
    load (every branch of the valves' inversion, motors included)."""
    m = hh.load_machine(name)
    plant = Plant(m, env="none")
    rng = np.random.default_rng(7)
    p_s = m.spec.supply.p_working
    for _ in range(300):
        q = m.lower + rng.uniform(0.05, 0.95, m.n) * (m.upper - m.lower)
        qd = rng.normal(0.0, 0.3, m.n) * (rng.uniform(size=m.n) > 0.2)
        p_head = rng.uniform(0.0, p_s, plant.n_valves)
        p_rod = rng.uniform(0.0, p_s, plant.n_valves)
        for overlap in (False, True):
            for pressures in ((None, None), (p_head, p_rod)):
                got = joint_rate_to_valve(plant, q, qd, overlap, *pressures)
                want = joint_rate_to_valve_reference(plant, q, qd, overlap, *pressures)
                assert np.array_equal(got, want), (name, q, qd, overlap)


def test_a_four_bar_that_cannot_close_is_left_to_the_reference() -> None:
    """Where the kernel's geometry cannot close (status 1) the command is the Python
    reference's (which raises the four-bar's own LinkageError where the real geometry
    cannot close either); here the kernel's terms are broken (rocker length squared < 0),
    the machine's are not: the reference's command comes back."""
    m = hh.load_machine("excavator-20t")
    plant = Plant(m, env="none")
    tables = ServoTables.of(plant)
    i = [k for k, name in enumerate(plant.valve_names)
         if name in m.cylinders and m.cylinders[name].linkage is not None][0]
    bad = tables.terms.copy()
    bad[i, 17] = -1.0
    q = (m.lower + m.upper) / 2.0
    j = int(tables.joint_index[i])
    assert length_arm_kernel(bad[i], float(q[j]))[2] == 1
    assert length_arm_kernel(tables.terms[i], float(q[j]))[2] == 0
    plant.__dict__["_servo_tables"] = dataclasses.replace(tables, terms=bad)
    qd = np.full(m.n, 0.1)
    assert np.array_equal(joint_rate_to_valve(plant, q, qd),
                          joint_rate_to_valve_reference(plant, q, qd))


@pytest.mark.parametrize("name", MACHINES)
def test_excite_input_equals_its_reference_along_a_run(name: str) -> None:
    """The compiled ``excite`` input against the Python one at every step of 3 s of the
    plant driven by it (the blend, the first hold and the move after it: the inputs
    switch to the held path at excitation_blend, 2-3 s)."""
    m = hh.load_machine(name)
    plant = Plant(m, env="none")
    meas = plant.reset(seed=2)
    drive = make_input("excite", plant, 20.0, seed=2)
    reference = drive.reference  # type: ignore[attr-defined]
    moved = 0.0
    for _ in range(3500):
        u = drive(meas.t, meas)
        assert np.array_equal(u, reference(meas.t, meas)), (name, meas.t)
        moved = max(moved, float(np.max(np.abs(u))))
        meas = plant.step(u)
    assert moved > 0.05  # the valves opened


@pytest.mark.parametrize("name", MACHINES)
def test_excite_path_equals_the_trajectory_over_a_whole_run(name: str) -> None:
    """The compiled path (holds, ramps, moves, the blend) against
    excitation_trajectory at 4000 random times over 40 s and at the phase edges."""
    from hydrohaptic.sim.inputs import (
        HOLD_S,
        MOVE_S,
        RAMP_S,
        excitation_trajectory,
        hold_schedule,
    )
    from hydrohaptic.sim.joint_servo import _traj_into_kernel

    plant = Plant(hh.load_machine(name), env="none")
    plant.reset(seed=5)
    traj = excitation_trajectory(plant, 40.0, seed=5)
    T = traj.terms  # type: ignore[attr-defined]
    pose = np.ascontiguousarray(np.stack([T["centre"], T["scale"], T["start"]]))
    timing = np.array([T["blend"], HOLD_S, RAMP_S, MOVE_S, 2.0, 4.0])
    kf = T["k"].astype(float)
    n = plant.machine.n
    q, dq, sn, cs = np.empty(n), np.empty(n), np.empty(kf.size), np.empty(kf.size)
    edges = [t for h in hold_schedule(40.0, blend_s=T["blend"]) for t in h]
    times = [*np.random.default_rng(5).uniform(0.0, 40.0, 4000), *edges,
             *(t + d for t in edges for d in (RAMP_S, RAMP_S + MOVE_S, -1e-9, 1e-9))]
    for t in times:
        _traj_into_kernel(float(t), T["a"], T["b"], pose, kf, float(T["w0"]), timing, q, dq,
                          sn, cs)
        q_ref, dq_ref = traj(float(t))
        assert np.array_equal(q, q_ref) and np.array_equal(dq, dq_ref), (name, t)
