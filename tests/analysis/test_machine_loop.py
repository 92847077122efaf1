"""The 1-D loop with a machine's own parameters (hydrohaptic.analysis.machine_loop): the
machine's stiffness at the tool against the plant, the parameters against the closed loop
that ``simulate`` runs, and ``hydrohaptic stability --machine``."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

import hydrohaptic as hh
from hydrohaptic.analysis.machine_loop import (
    MASTER_DAMPING,
    closed_loop_params,
    joint_stiffness,
    tool_compliance,
    tool_stiffness,
)
from hydrohaptic.analysis.report import stability_report
from hydrohaptic.sim.working_pose import working_pose


@pytest.fixture(scope="module")
def exc() -> hh.Machine:
    return hh.load_machine("excavator-20t")


def test_tool_stiffness_is_what_the_plant_gives_under_a_slow_load(exc: hh.Machine) -> None:
    """The plant, valves neutral, in free air, 10 kN ramped in over 1 s at the tool point
    (a step would ring the oil columns at 2-3 Hz): its mean deflection 1.5-3 s in gives the
    stiffness that the linearised oil columns predict, within 5 % (measured 4.96e5 N/m
    against 5.01e5)."""
    from hydrohaptic.sim.plant import Plant

    plant = Plant(exc, env="none")
    u = np.zeros(exc.n)
    for _ in range(3000):
        plant.step(u)
    q = plant.data.qpos[plant._qpos_adr].copy()
    d, b, site = plant.data, plant.tool_body, plant.tool_site
    z0 = float(plant.tool_point_state()[0][2])
    F = -1.0e4
    z = []
    for k in range(3000):
        f = F * min(1.0, (k + 1) / 1000)
        r = d.site_xpos[site] - d.xipos[b]
        d.xfrc_applied[b, :3] = (0.0, 0.0, f)
        d.xfrc_applied[b, 3:] = np.cross(r, (0.0, 0.0, f))
        plant.step(u)
        if k >= 1500:
            z.append(float(plant.tool_point_state()[0][2]) - z0)
    measured = F / float(np.mean(z))
    assert measured == pytest.approx(tool_stiffness(exc, q), rel=0.05)
    # the plant settled where the model is evaluated by default
    np.testing.assert_allclose(q, working_pose(exc), atol=0.02)


def test_tool_compliance_is_the_joint_springs_through_the_jacobian(exc: hh.Machine) -> None:
    q = np.asarray(working_pose(exc))
    k = joint_stiffness(exc, q)
    assert np.all(k > 0.0)  # every joint of the excavator has its actuator
    C = tool_compliance(exc, q)
    np.testing.assert_allclose(C, C.T, rtol=1e-12)
    assert np.all(np.linalg.eigvalsh(C) > -1e-18)
    # a stiffer boom makes a stiffer tool: the compliance is J K^-1 J^T, not K itself
    J = exc.jacobian(q)
    np.testing.assert_allclose(C, J @ np.diag(1.0 / k) @ J.T, rtol=1e-12)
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
    assert (p.m_l, p.B_e) == (env.m_l, env.B_e)
    assert derived["K_env_N_m"] == env.K_e
    assert p.K_e == pytest.approx(1.0 / (1.0 / env.K_e + 1.0 / derived["K_machine_N_m"]))
    h = exc.spec.hydraulics
    assert (p.delay, p.tau) == (h.transport_delay, h.spool_time_constant)
    assert (p.K_vel, p.K_for) == (loop.scheme_params["K_vel"], loop.scheme_params["K_for"])
    # rate-derivative: its derivative gain and filter are the 1-D model's K_for and tau_f
    p_d, _ = closed_loop_params(exc, "rate-derivative", "block")
    assert (p_d.K_for, p_d.tau_f) == (loop.scheme_params["K_for_d"], loop.scheme_params["tau_d"])
    assert p_d.K_e == pytest.approx(derived["K_machine_N_m"])  # rigid: the machine alone


def test_the_verdicts_at_the_closed_loops_gains(exc: hh.Machine) -> None:
    """docs/closedloop.md's table: rate-force stable on the wall and not on the block,
    position-force unstable on both, rate-stiffness stable."""
    def margin(scheme: str, env: str) -> float:
        p, _ = closed_loop_params(exc, scheme, env)
        r = stability_report(p, scheme)
        return math.inf if r["max_gain"] is None else r["max_gain"] / r["gain"]

    assert margin("rate-force", "wall") > 2.0
    assert margin("rate-force", "block") < 1.0
    assert margin("position-force", "wall") < 0.5
    assert margin("position-force", "block") < 0.5
    assert margin("rate-stiffness", "block") > 1.0


@pytest.mark.parametrize(("args", "option"), [
    (["--env", "soil"], "--env"),
    (["--subject", "nobody"], "--subject"),
    (["--scheme", "position-impedance"], "--scheme"),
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
