"""The 1-D loop with a machine's own parameters (hydrohaptic.analysis.machine_loop): the
machine's stiffness at the tool against the plant, the parameters against the closed loop
that ``simulate`` runs, and ``hydrohaptic stability --machine``."""

from __future__ import annotations

import json
import math
from collections.abc import Callable

import numpy as np
import pytest
from typer.testing import CliRunner

import hydrohaptic as hh
from hydrohaptic.analysis.machine_loop import (
    MASTER_DAMPING,
    closed_loop_params,
    joint_stiffness,
    tool_compliance,
    tool_mode,
    tool_stiffness,
)
from hydrohaptic.analysis.report import stability_report
from hydrohaptic.sim.working_pose import working_pose


@pytest.fixture(scope="module")
def exc() -> hh.Machine:
    return hh.load_machine("excavator-20t")


def _tool_deflection(exc: hh.Machine, force_N: Callable[[int], float], steps: int
                     ) -> tuple[np.ndarray, np.ndarray]:
    """The plant settled 3 s at the working pose, valves neutral, in free air, then
    ``force_N(k)`` N applied vertically at the tool point at step k: (the pose before the
    load, rad; the tool point's height change after each step, m)."""
    from hydrohaptic.sim.plant import Plant

    plant = Plant(exc, env="none")
    u = np.zeros(exc.n)
    for _ in range(3000):
        plant.step(u)
    q = plant.data.qpos[plant._qpos_adr].copy()
    d, b, site = plant.data, plant.tool_body, plant.tool_site
    z0 = float(plant.tool_point_state()[0][2])
    z = np.empty(steps)
    for k in range(steps):
        f = force_N(k)
        r = d.site_xpos[site] - d.xipos[b]  # the force at the tool point: its moment
        d.xfrc_applied[b, :3] = (0.0, 0.0, f)
        d.xfrc_applied[b, 3:] = np.cross(r, (0.0, 0.0, f))
        plant.step(u)
        z[k] = float(plant.tool_point_state()[0][2]) - z0
    return q, z


def test_tool_stiffness_is_what_the_plant_gives_under_a_slow_load(exc: hh.Machine) -> None:
    """The plant, valves neutral, in free air, 10 kN ramped in over 1 s at the tool point
    (a step would ring the oil columns at 2-3 Hz): its mean deflection 1.5-3 s in gives the
    stiffness that the linearised oil columns predict, within 5 % (measured 4.96e5 N/m
    against 5.01e5)."""
    F = -1.0e4
    q, z = _tool_deflection(exc, lambda k: F * min(1.0, (k + 1) / 1000), 3000)
    measured = F / float(np.mean(z[1500:]))
    assert measured == pytest.approx(tool_stiffness(exc, q), rel=0.05)
    # the plant settled where the model is evaluated by default
    np.testing.assert_allclose(q, working_pose(exc), atol=0.02)


def test_tool_mode_is_the_ring_of_the_plant_after_a_step_load(exc: hh.Machine) -> None:
    """A 2 kN step at the tool point, valves neutral: the plant's first period of the ring
    (0.44 s, 2.3 Hz) is the arm's oil-column mode at the tool within 10 % (2.39 Hz). The
    tool's own z-mass with the other directions free (1.8 t) would give 2.66 Hz, 17 % off."""
    q, z = _tool_deflection(exc, lambda k: -2.0e3, 1500)
    zz = np.asarray(z) - np.mean(z[750:])
    crossings = np.flatnonzero(np.diff(np.sign(zz)) != 0) * 1.0e-3  # the 1 ms step
    period = crossings[2] - crossings[0]
    w, m_arm = tool_mode(exc, q)
    assert 1.0 / period == pytest.approx(w / (2.0 * math.pi), rel=0.10)
    # the mode carries the tool's static compliance: K / m is its frequency squared
    assert math.sqrt(tool_stiffness(exc, q) / m_arm) == pytest.approx(w, rel=0.02)
    J, M = exc.jacobian(q), exc.mass_matrix(q)
    m_free = 1.0 / (J @ np.linalg.solve(M, J.T))[2, 2]
    assert abs(math.sqrt(tool_stiffness(exc, q) / m_free) * period / (2 * math.pi) - 1) > 0.12


def test_tool_compliance_from_the_kinematics_by_finite_differences(exc: hh.Machine) -> None:
    """The joint springs from the cylinders' lengths and the tool's compliance from the
    forward kinematics, both by central differences (not the analytic moment arms and
    Jacobian that the module uses): within 1e-5."""
    from hydrohaptic.hydraulics import (
        A_A,
        A_B,
        G_BETA,
        STROKE,
        V0_A,
        V0_B,
        HydraulicSystem,
    )

    q = np.asarray(working_pose(exc))
    hyd = HydraulicSystem.from_machine(exc)
    h = 1e-6
    k_fd = np.zeros(exc.n)
    for i, name in enumerate(hyd.names):
        j = int(hyd.joint_index[i])
        P = hyd.P[i]
        if hyd.is_motor[i]:  # the swing motor: displacement D in A_A, on the joint itself
            k_fd[j] += hyd.G[G_BETA] * P[A_A] ** 2 * (1.0 / P[V0_A] + 1.0 / P[V0_B])
            continue
        geo = exc.cylinders[name]
        dq = np.zeros(exc.n)
        dq[j] = h
        arm = (exc.cylinder_lengths(q + dq)[name] - exc.cylinder_lengths(q - dq)[name]) / (2 * h)
        x = exc.cylinder_lengths(q)[name] - geo.length_min
        V_A, V_B = P[V0_A] + P[A_A] * x, P[V0_B] + P[A_B] * (P[STROKE] - x)
        k_fd[j] += hyd.G[G_BETA] * (P[A_A] ** 2 / V_A + P[A_B] ** 2 / V_B) * arm**2
    k = joint_stiffness(exc, q)
    assert np.all(k > 0.0)  # every joint of the excavator has its actuator
    np.testing.assert_allclose(k, k_fd, rtol=1e-5)
    J_fd = np.column_stack([(exc.forward_kinematics(q + h * e) - exc.forward_kinematics(q - h * e))
                            / (2 * h) for e in np.eye(exc.n)])
    C = tool_compliance(exc, q)
    np.testing.assert_allclose(C, J_fd @ np.diag(1.0 / k_fd) @ J_fd.T, rtol=1e-5, atol=1e-14)
    np.testing.assert_allclose(C, C.T, rtol=1e-12)
    assert tool_stiffness(exc, q) == pytest.approx(1.0 / C[2, 2])


def test_closed_loop_params_are_the_closed_loops_own(exc: hh.Machine) -> None:
    """Every parameter matches the object the closed loop builds for the same command."""
    from hydrohaptic.closedloop import LOOP_OPTIONS, ClosedLoop

    assert MASTER_DAMPING == LOOP_OPTIONS["master_damping"]
    loop = ClosedLoop(exc, scheme="rate-force", operator="force-target", env="wall")
    p, derived = closed_loop_params(exc, "rate-force", "wall")
    axis = loop.task_master_axis
    assert p.K_h == loop.hand.K_h and p.B_h == loop.hand.B_h and p.m_h == loop.hand.m_h
    assert p.m_m == pytest.approx(float(np.asarray(loop.master.mass)[axis]))
    assert p.B_c == pytest.approx(float(np.asarray(loop.master.damping)[axis]))
    assert p.K_c == pytest.approx(float(np.asarray(loop.master.stiffness)[axis]))
    env = loop.plant.env
    # the wall: its plate and the arm's mass at the tool, behind the machine's oil columns
    w_arm, m_arm = tool_mode(exc, working_pose(exc))
    assert (p.m_l, p.B_e, p.K_e) == (env.m_l + m_arm, env.B_e, env.K_e)
    assert p.C_s == pytest.approx(1.0 / derived["K_machine_N_m"])
    assert derived["K_env_N_m"] == env.K_e
    assert derived["K_static_N_m"] == pytest.approx(1.0 / (1.0 / env.K_e + p.C_s))
    h = exc.spec.hydraulics
    assert (p.delay, p.tau) == (h.transport_delay, h.spool_time_constant)
    assert (p.K_vel, p.K_for) == (loop.scheme_params["K_vel"], loop.scheme_params["K_for"])
    # rate-derivative: its derivative gain and filter are the 1-D model's K_for and tau_f
    p_d, _ = closed_loop_params(exc, "rate-derivative", "block")
    assert (p_d.K_for, p_d.tau_f) == (loop.scheme_params["K_for_d"], loop.scheme_params["tau_d"])
    # rigid: the tool is held, the machine's spring alone
    assert p_d.K_e == pytest.approx(derived["K_machine_N_m"])
    assert (p_d.C_s, p_d.B_e) == (0.0, 0.0) and p_d.m_l <= 1e-6


def test_the_compliant_machine_bound_against_an_exact_delay_simulation(exc: hh.Machine) -> None:
    """The bound with the oil columns in series (the characteristic polynomial times
    1 + C_s E, Pade order 6) against the 1-D time-domain loop with the exact delay and the
    load integrated behind the spring (an independent construction): at 0.85x the bound the
    force's swing decays, at 1.15x it grows."""
    from hydrohaptic.analysis.bounds import max_gain
    from hydrohaptic.onedim import growth_ratio, simulate

    for scheme in ("rate-force", "rate-derivative"):
        p, _ = closed_loop_params(exc, scheme, "wall")
        K_for = np.array([0.85, 1.15]) * float(max_gain(p, scheme)) / p.K_vel
        r = simulate(p, scheme, duration=30.0, x_des=1e-3, sweep={"K_for": K_for},
                     decimate=10)
        g = growth_ratio(r.f_e - r.f_e[-1], r.t, 6.0)
        assert g[0] < 0.9 and g[1] > 1.1, (scheme, g)


def test_a_compliance_behind_a_massless_load_is_the_springs_in_series() -> None:
    """``E / (1 + C_s E)`` with ``E`` about ``K_e`` (a microgram behind the spring, 1 N s/m
    so that it does not ring undamped) is the two springs in series: the bound of the rigid
    machine on ``1 / (1/K_e + C_s)``. With the load's mass and damping behind the spring it
    is not the series spring with that mass and damping outside it (the reduction that the
    analysis first used): 0.021 against 0.024 for rate-force."""
    from hydrohaptic.analysis.bounds import max_gain
    from hydrohaptic.onedim import OneDimParams

    base = OneDimParams(delay=0.22, tau=0.13, m_l=1e-6, B_e=1.0, K_e=2e5)
    series = base.with_(K_e=1.0 / (1.0 / 2e5 + 2e-6), B_e=0.0)
    for scheme in ("rate-force", "position-force", "rate-derivative"):
        assert float(max_gain(base.with_(C_s=2e-6), scheme)) == pytest.approx(
            float(max_gain(series, scheme)), rel=1e-4)
    behind = float(max_gain(base.with_(C_s=2e-6, m_l=500.0, B_e=2e4), "rate-force"))
    outside = float(max_gain(series.with_(m_l=500.0, B_e=2e4), "rate-force"))
    assert abs(behind / outside - 1.0) > 0.1


def test_the_verdicts_at_the_closed_loops_gains(exc: hh.Machine) -> None:
    """docs/closedloop.md's table: rate-force stable on the wall (3.2x) and not on the block
    (2.0x over), rate-derivative at the limit on the wall (0.97x) and unstable on the block
    (1.4x over), position-force unstable on both (14-17x over), rate-stiffness converging
    on the block."""
    def margin(scheme: str, env: str) -> float:
        p, _ = closed_loop_params(exc, scheme, env)
        r = stability_report(p, scheme)
        return math.inf if r["max_gain"] is None else r["max_gain"] / r["gain"]

    assert margin("rate-force", "wall") > 2.0
    assert margin("rate-force", "block") < 0.6
    assert 0.9 < margin("rate-derivative", "wall") < 1.05
    assert margin("rate-derivative", "block") < 0.8
    assert margin("position-force", "wall") < 0.1
    assert margin("position-force", "block") < 0.1
    assert margin("rate-stiffness", "block") > 1.0


@pytest.mark.parametrize(("args", "option"), [
    (["--env", "soil"], "--env"),
    (["--subject", "nobody"], "--subject"),
    (["--scheme", "position-impedance"], "--scheme"),
    # each value valid, together a load too fast for the deadband study's 1 ms step
    (["--scheme", "rate-stiffness", "--set", "m_l=1e-6"], "C_s"),
])
def test_stability_machine_bad_input(args: list[str], option: str) -> None:
    from hydrohaptic.cli import app

    res = CliRunner().invoke(app, ["stability", "--machine", "excavator-20t", *args])
    assert res.exit_code == 2
    assert res.output.strip().count("\n") == 0 and option in res.output


def test_stability_machine_json_and_overrides() -> None:
    from hydrohaptic.cli import app

    res = CliRunner().invoke(app, ["stability", "--scheme", "rate-force", "--machine",
                                   "excavator-20t", "--env", "block", "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert doc["closed_loop"]["env"] == "block" and doc["params"]["tau"] == 0.13
    assert doc["max_gain"] < doc["gain"]
    res = CliRunner().invoke(app, ["stability", "--scheme", "rate-force", "--machine",
                                   "excavator-20t", "--set", "K_for=1e-5", "--json"])
    assert json.loads(res.output)["params"]["K_for"] == 1e-5
    res = CliRunner().invoke(app, ["stability", "--env", "block"])
    assert res.exit_code == 2 and "--machine" in res.output
