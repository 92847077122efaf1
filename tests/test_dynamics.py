"""Dynamics against pinocchio's RNEA/CRBA/regressor on the exported URDF, and the paper forms."""

from __future__ import annotations

import copy
import math

import numpy as np
import pinocchio as pin
import pytest

import hydrohaptic as hh
from hydrohaptic import dynamics
from hydrohaptic.dynamics import PlanarArm
from hydrohaptic.model_check import pinocchio_model, random_states

N_STATES = 1000
SEED001_TABLE1 = np.array([5733.4127, 211.2115, 1437.103, 161.5111, 458.3555, 371.0572])


def _rel_err(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / max(1.0, float(np.max(np.abs(b)))))


def test_inverse_dynamics_and_gravity_match_pinocchio(machine: hh.Machine) -> None:
    pm, pd = pinocchio_model(machine)
    q, qd, qdd = random_states(machine, N_STATES, seed=10)
    tau = machine.inverse_dynamics(q, qd, qdd)
    grav = machine.gravity_torque(q)
    zero = np.zeros(machine.n)
    for k in range(N_STATES):
        ref = pin.rnea(pm, pd, q[k], qd[k], qdd[k])
        assert _rel_err(tau[k], ref) < 1e-9
        ref_g = pin.rnea(pm, pd, q[k], zero, zero)
        assert _rel_err(grav[k], ref_g) < 1e-9
    # single-state calls give the same as batched ones
    np.testing.assert_allclose(machine.inverse_dynamics(q[0], qd[0], qdd[0]), tau[0], rtol=1e-14)


def test_mass_matrix_matches_crba(machine: hh.Machine) -> None:
    pm, pd = pinocchio_model(machine)
    q, _, _ = random_states(machine, 100, seed=11)
    for qk in q:
        M_ref = pin.crba(pm, pd, qk)
        M_ref = np.triu(M_ref) + np.triu(M_ref, 1).T
        M = machine.mass_matrix(qk)
        assert _rel_err(M, M_ref) < 1e-9
        assert np.all(np.linalg.eigvalsh(M) > 0.0)


def test_regressor_matches_pinocchio_regressor(machine: hh.Machine) -> None:
    pm, pd = pinocchio_model(machine)
    q, qd, qdd = random_states(machine, 50, seed=12)
    Y = machine.regressor(q, qd, qdd)
    for k in range(len(q)):
        Y_ref = pin.computeJointTorqueRegressor(pm, pd, q[k], qd[k], qdd[k])
        np.testing.assert_allclose(Y[k], Y_ref, rtol=1e-9, atol=1e-9 * np.abs(Y_ref).max())
    # and pinocchio's own parameters are ours (fixed links merged the same way)
    pi_ref = np.concatenate([pm.inertias[i].toDynamicParameters() for i in range(1, pm.njoints)])
    np.testing.assert_allclose(machine.chain.pi.reshape(-1), pi_ref, rtol=1e-12, atol=1e-9)


def test_base_parameters_reproduce_torques(machine: hh.Machine) -> None:
    bp = machine.base_parameters
    q, qd, qdd = random_states(machine, 300, seed=13)
    Y = machine.regressor(q, qd, qdd)
    beta = bp.from_standard(machine.chain.pi)
    tau = machine.inverse_dynamics(q, qd, qdd)
    assert _rel_err(bp.regressor(Y) @ beta, tau) < 1e-9
    W = bp.regressor(Y).reshape(-1, bp.count)
    assert np.linalg.matrix_rank(W) == bp.count  # identifiable: full column rank
    assert bp.count < 10 * machine.n


def _seed001_eq10_as_printed(arm: PlanarArm, q: np.ndarray, qd: np.ndarray,
                             qdd: np.ndarray, sign_fixed: bool = False) -> np.ndarray:
    """Seed 001 eq. 10 transcribed literally (q2-rates where q12-rates belong, and a plus
    sign on the m2 l1 r2 centripetal term of tau_1 unless ``sign_fixed``)."""
    l1, l2 = arm.l[0], arm.l[1]
    m1, m2, m3 = arm.m
    r1, r2, r3 = arm.r
    a1, a2, a3 = arm.alpha
    I1, I2, I3 = arm.I
    g = arm.g
    q1, q2, q3 = q
    d1, d2, d3 = qd
    dd1, dd2, dd3 = qdd
    q12, q23, q123 = q1 + q2, q2 + q3, q1 + q2 + q3
    d123, dd12, dd123 = d1 + d2 + d3, dd1 + dd2, dd1 + dd2 + dd3
    c, s = math.cos, math.sin
    t3 = ((I3 + m3 * r3**2) * dd123 + m3 * l1 * r3 * (dd1 * c(q23 + a3) + d1**2 * s(q23 + a3))
          + m3 * l2 * r3 * (dd2 * c(q3 + a3) + d2**2 * s(q3 + a3)) + m3 * g * r3 * c(q123 + a3))
    t2 = (t3 + (I2 + m2 * r2**2 + m3 * l2**2) * dd12 + m3 * l1 * l2 * (dd1 * c(q2) + d1**2 * s(q2))
          + m3 * l2 * r3 * (dd123 * c(q3 + a3) - d123**2 * s(q3 + a3))
          + m2 * l1 * r2 * (dd1 * c(q2 + a2) + d1**2 * s(q2 + a2))
          + m3 * g * l2 * c(q12) + m2 * g * r2 * c(q12 + a2))
    t1 = (t2 + (I1 + m1 * r1**2 + (m2 + m3) * l1**2) * dd1
          + m2 * l1 * r2 * (dd2 * c(q2 + a2) + (-1 if sign_fixed else 1) * d2**2 * s(q2 + a2))
          + m3 * l1 * l2 * (dd2 * c(q2) - d2**2 * s(q2))
          + m3 * l1 * r3 * (dd123 * c(q23 + a3) - d123**2 * s(q23 + a3))
          + (m2 + m3) * g * l1 * c(q1) + m1 * g * r1 * c(q1 + a1))
    return np.array([t1, t2, t3])


def test_seed001_eq10_closed_form_matches_pinocchio(excavator: hh.Machine) -> None:
    pm, pd = pinocchio_model(excavator)
    arm = excavator.planar_arm
    q, qd, qdd = random_states(excavator, N_STATES, seed=14)
    qd[:, 0] = 0.0  # the closed form holds with the cabin at rest (seed 001: swing ignored)
    qdd[:, 0] = 0.0
    printed_worst = 0.0
    for k in range(N_STATES):
        ref = pin.rnea(pm, pd, q[k], qd[k], qdd[k])[1:]
        assert _rel_err(dynamics.seed001_eq10(arm, q[k, 1:], qd[k, 1:], qdd[k, 1:]), ref) < 1e-9
        printed = _seed001_eq10_as_printed(arm, q[k, 1:], qd[k, 1:], qdd[k, 1:])
        printed_worst = max(printed_worst, _rel_err(printed, ref))
    assert printed_worst > 1e-3  # the misprints documented in docs/dynamics.md are real
    # with the boom at rest, q12-rates equal q2-rates: tau_2 and tau_3 as printed are right,
    # tau_1 is right once the sign of its m2 l1 r2 centripetal term is corrected
    qs, qd_s, qdd_s = q[0, 1:], np.array([0.0, 0.4, 0.3]), np.array([0.0, 0.5, -1.0])
    exact = dynamics.seed001_eq10(arm, qs, qd_s, qdd_s)
    printed = _seed001_eq10_as_printed(arm, qs, qd_s, qdd_s)
    np.testing.assert_allclose(printed[1:], exact[1:], rtol=1e-12)
    assert abs(printed[0] - exact[0]) > 1.0
    np.testing.assert_allclose(_seed001_eq10_as_printed(arm, qs, qd_s, qdd_s, sign_fixed=True),
                               exact, rtol=1e-12)


def test_gravity_regressor_times_rho_equals_gravity_torque(excavator: hh.Machine) -> None:
    arm = excavator.planar_arm
    rho = dynamics.rho_G(arm)
    q, _, _ = random_states(excavator, N_STATES, seed=15)
    Y = dynamics.gravity_regressor_planar(q[:, 1:], arm.g)
    grav = excavator.gravity_torque(q)
    np.testing.assert_allclose(Y @ rho, grav[:, 1:], rtol=1e-9, atol=1e-9 * np.abs(grav).max())
    assert np.abs(grav[:, 0]).max() < 1e-6  # vertical swing axis carries no gravity torque
    # the difference form is seed 001 eq. 14 with row 2 corrected: [0 0 g c12 -g s12 0 0]
    D = dynamics.gravity_regressor_planar(q[0, 1:], arm.g, form="difference")
    q1, q2, q3 = q[0, 1:]
    g = arm.g
    expected = np.array([
        [g * math.cos(q1), -g * math.sin(q1), 0, 0, 0, 0],
        [0, 0, g * math.cos(q1 + q2), -g * math.sin(q1 + q2), 0, 0],
        [0, 0, 0, 0, g * math.cos(q1 + q2 + q3), -g * math.sin(q1 + q2 + q3)],
    ])
    np.testing.assert_allclose(D, expected, rtol=1e-14)
    t = grav[0, 1:]
    np.testing.assert_allclose(D @ rho, [t[0] - t[1], t[1] - t[2], t[2]], rtol=1e-9)


def test_rho_G_matches_eq15_term_by_term(excavator: hh.Machine) -> None:
    links = {lk.name: lk for lk in excavator.spec.links}
    m1, m2, m3 = (links[n].mass for n in ("boom", "stick", "bucket"))
    c1, c2, c3 = (np.array(links[n].com) for n in ("boom", "stick", "bucket"))
    l1, l2 = 5.7, 2.9
    # r_i c(alpha_i) = x of the centre of gravity, r_i s(alpha_i) = its height off the x axis
    eq15 = np.array([
        (m2 + m3) * l1 + m1 * c1[0], m1 * c1[2],
        m3 * l2 + m2 * c2[0], m2 * c2[2],
        m3 * c3[0], m3 * c3[2],
    ])
    np.testing.assert_allclose(dynamics.rho_G(excavator.planar_arm), eq15, rtol=1e-12)


def _machine_with_rho(base: hh.Machine, rho: np.ndarray) -> hh.Machine:
    """A machine whose boom/stick/bucket centres of gravity give the requested rho_G."""
    arm = base.planar_arm
    masses = np.array([700.0, 400.0, 500.0])
    lengths = np.array([4.6, 2.0, 1.2])
    r, alpha = dynamics.planar_links_for_rho_G(rho, lengths, masses)
    data = copy.deepcopy(base.spec.model_dump())
    for k, name in enumerate(("boom", "stick", "bucket")):
        link = next(lk for lk in data["links"] if lk["name"] == name)
        link["mass"] = float(masses[k])
        link["com"] = (float(r[k] * math.cos(alpha[k])), 0.0, float(r[k] * math.sin(alpha[k])))
    for k, name in enumerate(("stick", "bucket")):
        link = next(lk for lk in data["links"] if lk["name"] == name)
        j = dict(link["joint"])
        j["origin_xyz"] = (float(lengths[k]), 0.0, 0.0)
        link["joint"] = j
    data["cylinders"] = ()
    data["linkage"] = None
    del arm
    return hh.machine_from_spec(data)


def test_model_built_from_seed001_table1_is_identified_back(excavator: hh.Machine) -> None:
    m = _machine_with_rho(excavator, SEED001_TABLE1)
    np.testing.assert_allclose(dynamics.rho_G(m.planar_arm), SEED001_TABLE1, rtol=1e-12)
    # static samples: joint torques from pinocchio on the exported URDF, then eq. 13
    pm, pd = pinocchio_model(m)
    q, _, _ = random_states(m, 300, seed=16)
    zero = np.zeros(m.n)
    tau = np.array([pin.rnea(pm, pd, qk, zero, zero)[1:] for qk in q])
    Y = dynamics.gravity_regressor_planar(q[:, 1:], m.spec.gravity).reshape(-1, 6)
    rho_hat = np.linalg.solve(Y.T @ Y, Y.T @ tau.reshape(-1))
    np.testing.assert_allclose(rho_hat, SEED001_TABLE1, rtol=1e-6)


def test_seed000_gravity_form_matches_pinocchio() -> None:
    m = hh.load_machine("log-loader-215")
    pm, pd = pinocchio_model(m)
    abcd = dynamics.seed000_gravity_parameters(m.planar_arm)
    q, _, _ = random_states(m, 300, seed=17)
    zero = np.zeros(m.n)
    for qk in q:
        ref = pin.rnea(pm, pd, qk, zero, zero)[1:]
        np.testing.assert_allclose(dynamics.seed000_gravity_regressor(qk[1:]) @ abcd, ref,
                                   rtol=1e-9)


def test_planar_arm_rejects_non_planar_chains() -> None:
    fb = hh.load_machine("feller-buncher")
    with pytest.raises(ValueError, match="declares no planar_joints"):
        _ = fb.planar_arm
    with pytest.raises(ValueError, match="three planar links"):
        dynamics.seed001_eq10(hh.load_machine("log-loader-215").planar_arm, np.zeros(2),
                              np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError, match="beyond the planar arm"):
        dynamics.planar_arm(fb.chain, ("boom", "stick"))
