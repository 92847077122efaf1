"""Closed-loop simulation: operator, master, scheme, link, controller, estimator, plant."""

from __future__ import annotations

import numpy as np
import pytest

import hydrohaptic as hh
from hydrohaptic.closedloop import (
    ClosedLoop,
    deadband_entry,
    impedance_matching_response,
    run_closed_loop,
)
from hydrohaptic.onedim import OneDimParams


@pytest.fixture(scope="module")
def exc() -> hh.Machine:
    return hh.load_machine("excavator-20t")


def _press(machine: hh.Machine, scheme: str, duration: float, **kw: object) -> ClosedLoop:
    loop = ClosedLoop(machine, scheme=scheme, operator="press", env="wall", window=2.0, **kw)
    return loop.run(duration)


def _unstable(loop: ClosedLoop) -> bool:
    o = loop.oscillation()
    return not (o["p2p_last_N"] <= 0.1 * abs(o["mean_last_N"]) and abs(o["mean_last_N"]) > 0)


# ------------------------------------------------------------------ behaviour


def test_force_target_rate_stiffness_reaches_target(exc: hh.Machine) -> None:
    loop = ClosedLoop(exc, scheme="rate-stiffness", operator="force-target", env="wall",
                      target_force=-1.0e4, K_r=0.05, seed=0)
    loop.run(10.0)
    s = loop.summary()
    assert s["first_contact_s"] is not None
    t = loop.trace.array("t")
    f = loop.trace.array("f_true")[:, 2]
    late = t > 6.0
    # the force is applied (pressing down: f_e_z < 0) and held around the target, within
    # the stiffness Weber fraction's reach (23 %) plus the machine's lag overshoot
    assert np.mean(f[late]) == pytest.approx(-1.0e4, rel=0.3)
    assert s["task"]["done"]
    assert s["task"]["achieved_force_N"] == pytest.approx(-1.0e4, rel=0.3)
    # the estimate it felt came from pressures and tracks the truth
    assert abs(s["task"]["estimated_force_N"] - s["task"]["achieved_force_N"]) < 1.5e3


@pytest.mark.parametrize("env", ["wall", "block"])
def test_force_target_rate_stiffness_converges_and_stops(exc: hh.Machine, env: str) -> None:
    """Issue 17, item 3: ``simulate excavator-20t --scheme rate-stiffness --operator
    force-target --env wall|block --duration 20`` stops by the subject's judgement and the
    force settles (no oscillation over the last 3 s). The continuous proportional-integral
    law cycled here (16.7 kN peak-to-peak on the wall, 26 kN on the block, never stopped),
    even fed the true force without noise: its loop gain is too high for the machine's
    0.4 s lag; a rate scheme's subject now moves and waits (``Subject.strategy="auto"``)."""
    loop = ClosedLoop(exc, scheme="rate-stiffness", operator="force-target", env=env, seed=0)
    assert loop.op.strategy == "move-and-wait"
    loop.run(20.0)
    s = loop.summary()
    assert s["task"]["done"] and loop.op.stop_reason == "judged"
    o = s["force_oscillation"]
    assert abs(o["mean_last_N"]) > 3e3  # pressing
    assert o["p2p_last_N"] < 0.05 * abs(o["mean_last_N"])
    # within the subject's stop band (the stiffness Weber fraction, 23 %) plus one SD of
    # one stiffness judgement (sigma 0.24 of the felt stiffness, K_nom included: 0.60 of
    # 10 kN at K_r 0.02), as tests/test_closedloop_convergence.py's BAND_STIFFNESS (the
    # block's seed 0 stops at -15.5 kN; with learn_dead_time at -16.7 kN)
    assert s["task"]["achieved_force_N"] == pytest.approx(-1.0e4, rel=0.83)


@pytest.mark.slow
@pytest.mark.parametrize("env", ["wall", "block"])
def test_the_continuous_law_on_the_same_runs_keeps_cycling(exc: hh.Machine, env: str) -> None:
    """The contrast of the test above: the same runs with the continuous law do not stop
    and keep cycling (tick by tick: the spans need the move-and-wait twin)."""
    cont = ClosedLoop(exc, scheme="rate-stiffness", operator="force-target", env=env, seed=0)
    cont.op.strategy = "continuous"
    cont.run(20.0)
    c = cont.summary()
    assert not c["task"]["done"]
    assert c["force_oscillation"]["p2p_last_N"] > 0.5 * abs(c["force_oscillation"]["mean_last_N"])


def test_rate_force_high_gain_oscillates_low_gain_settles(exc: hh.Machine) -> None:
    low = _press(exc, "rate-force", 8.0, K_for=2.0e-5, x_db=0.0)
    high = _press(exc, "rate-force", 8.0, K_for=3.0e-4, x_db=0.0)
    assert not _unstable(low)
    assert _unstable(high)
    # the settled force is the hand force over K_for (f_fb = f_hand at x_m = 0)
    assert low.oscillation()["mean_last_N"] == pytest.approx(-0.4 / 2.0e-5, rel=0.1)


def test_delay_changes_the_outcome(exc: hh.Machine) -> None:
    no_delay = _press(exc, "rate-force", 10.0, K_for=5.0e-5, x_db=0.0)
    delayed = _press(exc, "rate-force", 10.0, K_for=5.0e-5, x_db=0.0, delay=0.2)
    assert not _unstable(no_delay)
    assert _unstable(delayed)


def test_rate_stiffness_stable_where_rate_force_is_not(exc: hh.Machine) -> None:
    loop = _press(exc, "rate-stiffness", 10.0, K_r=0.05, delay=0.2)
    assert not _unstable(loop)
    t_db = deadband_entry(loop, tol=0.05)
    assert t_db is not None and t_db < 10.0


def test_deterministic_by_seed(exc: hh.Machine) -> None:
    kw = dict(scheme="rate-stiffness", operator="force-target", env="wall", duration=1.5,
              jitter=0.01, loss=0.05)
    a = ClosedLoop(exc, seed=3, **{k: v for k, v in kw.items() if k != "duration"})
    b = ClosedLoop(exc, seed=3, **{k: v for k, v in kw.items() if k != "duration"})
    c = ClosedLoop(exc, seed=4, **{k: v for k, v in kw.items() if k != "duration"})
    for loop in (a, b, c):
        loop.run(1.5)
    assert a.trace.x_m == b.trace.x_m and a.trace.f_est == b.trace.f_est
    assert a.link_stats() == b.link_stats() and a.link_stats()["uplink"]["lost"] > 0
    assert a.trace.x_m != c.trace.x_m


def test_reach_operator_moves_the_tip(exc: hh.Machine) -> None:
    loop = ClosedLoop(exc, scheme="rate-none", operator="reach", env="none",
                      reach_offset=(0.5, 0.0, 0.3))
    loop.run(4.0)
    d0 = float(np.hypot(0.5, 0.3))
    assert loop.summary()["task"]["distance_m"] < 0.7 * d0


def test_position_impedance_runs_and_renders_impedance(exc: hh.Machine) -> None:
    loop = ClosedLoop(exc, scheme="position-impedance", operator="reach", env="none",
                      reach_offset=(0.3, 0.0, 0.0))
    loop.run(2.0)
    s = loop.summary()
    # eq. 3.6 with the registry's environment: K_c = K_pos K_for K_e = 200 * 1e-4 * 1e5
    assert loop.master.stiffness[0] == pytest.approx(2000.0)
    assert s["rejected"]["plant"] == 0 and s["sim_time_s"] == 2.0


# ------------------------------------------------------------------ errors and rates


def test_bad_names_give_clear_errors(exc: hh.Machine) -> None:
    with pytest.raises(ValueError, match="unknown scheme 'rate-bogus'.*rate-stiffness"):
        run_closed_loop(exc, scheme="rate-bogus", duration=0.01)
    with pytest.raises(ValueError, match="unknown operator 'juggler'.*force-target"):
        run_closed_loop(exc, scheme="rate-none", operator="juggler", duration=0.01)
    with pytest.raises(ValueError, match="unknown option.*K_bogus"):
        run_closed_loop(exc, scheme="rate-none", duration=0.01, K_bogus=1.0)
    with pytest.raises(ValueError, match="duration"):
        run_closed_loop(exc, scheme="rate-none", duration=-1.0)


def test_periods_must_be_multiples_of_the_tick(exc: hh.Machine) -> None:
    with pytest.raises(ValueError, match="not an integer multiple"):
        ClosedLoop(exc, scheme="rate-none", controller_rate=300.0)
    with pytest.raises(ValueError, match="master"):
        ClosedLoop(exc, scheme="rate-none", master_rate=500.0)
    with pytest.raises(ValueError, match="not an integer multiple"):
        ClosedLoop(exc, scheme="rate-none").run(0.01, log_rate=300.0)
    with pytest.raises(ValueError, match="link must be one of memory, udp"):
        ClosedLoop(exc, scheme="rate-none", link="carrier-pigeon")


def test_link_loss_trips_the_stations_watchdog(exc: hh.Machine) -> None:
    """The closed loop's watchdog is the machine station's: with the uplink lost after
    pairing the valves go neutral (event ``watchdog``)."""
    loop = ClosedLoop(exc, scheme="rate-none", operator="hands-off", seed=1, watchdog=0.05)
    loop.run(0.3)
    assert loop.events().get("armed", 0) == 1
    loop.session.links[0].blackout(10.0)
    loop.run(0.3)
    assert loop.events().get("watchdog", 0) == 1
    assert not loop.session.machine.u.any()


# ------------------------------------------------------------------ fast paths vs reference


def test_estimate_from_pressures_tracks_truth_in_static_contact(exc: hh.Machine) -> None:
    loop = _press(exc, "rate-force", 8.0, K_for=2.0e-5, x_db=0.0)
    f_est = loop.trace.array("f_est")[-50:, 2]
    f_true = loop.trace.array("f_true")[-50:, 2]
    assert np.mean(f_true) < -1.0e4
    assert abs(np.mean(f_est) - np.mean(f_true)) < 0.1 * abs(np.mean(f_true))


def test_log_has_loop_topics(exc: hh.Machine, tmp_path: object) -> None:
    from pathlib import Path

    from hydrohaptic.datalog import read_log

    path = Path(str(tmp_path)) / "run.mcap"
    s = run_closed_loop(exc, scheme="rate-stiffness", operator="force-target", env="wall",
                        duration=0.3, log_path=path, log_rate=100.0)
    assert s["log"] == str(path)
    data = read_log(path)
    for topic in ("/master/state", "/operator/intent", "/estimate/endpoint_force",
                  "/machine/joint_state", "/machine/pressures", "/truth/endpoint_force"):
        assert topic in data.topics
    assert data.topic("/master/state")["stiffness"].shape == (30, 3)
    assert set(s) >= {"sim_time_s", "wall_time_s", "real_time_factor", "events", "task"}


# ------------------------------------------------------------------ 1-D impedance matching


def test_impedance_matching_flat_in_1d_model() -> None:
    ideal = impedance_matching_response(OneDimParams(machine="ideal", K_pos=1.0, K_for=1e-4))
    assert ideal["flat_5pct"] and ideal["ratio_0"] == pytest.approx(0.5)
    assert max(ideal["f_Hz"]) == pytest.approx(2.0, abs=0.06)
    lag = impedance_matching_response(OneDimParams(machine="first", K_pos=1.0, K_for=1e-4))
    assert not lag["flat_5pct"]


# ------------------------------------------------------------------ compiled machine side


# ------------------------------------------------------------------ recorded reference


def _reference_module():  # type: ignore[no-untyped-def]
    import importlib.util
    from pathlib import Path

    path = Path(__file__).parent / "teleop" / "reference_runs.py"
    spec = importlib.util.spec_from_file_location("_hh_reference_runs", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_seeded_runs_match_the_recorded_traces() -> None:
    """Seven seeded runs (six schemes, three operators, delay, jitter, loss) give the
    traces recorded by tests/teleop/reference_runs.py (see there), to 1e-9."""
    ref_mod = _reference_module()
    with np.load(ref_mod.LOOP_FILE) as f:
        ref = {k: f[k] for k in f.files}
    now = ref_mod.loop_runs()
    assert sorted(now) == sorted(ref)
    for k, a in ref.items():
        b = now[k]
        if a.dtype.kind in "fb":
            scale = max(1.0, float(np.nanmax(np.abs(a)))) if a.size else 1.0
            np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-9 * scale, err_msg=k)
        else:
            np.testing.assert_array_equal(b, a, err_msg=k)


@pytest.mark.slow
def test_passivity_option_stabilises_delayed_direct_force(exc: hh.Machine) -> None:
    """Rate + direct force past its stability limit with 0.1 s of link delay keeps an
    irregular force oscillation; the same scheme with the time-domain passivity controller
    at the master port (option ``passivity=True``) settles once it has bled the energy the
    delay injected (after ~12 s), and the port's observed energy never goes negative."""
    kw = {"scheme": "rate-force", "operator": "press", "env": "wall", "delay": 0.1,
          "K_for": 5e-5, "x_db": 0.0}

    def late_std(loop: ClosedLoop) -> float:
        t = loop.trace.array("t")
        return float(np.std(loop.trace.array("f_true")[t > 12.0, 2]))

    plain = ClosedLoop(exc, **kw).run(24.0)
    guarded = ClosedLoop(exc, passivity=True, **kw).run(24.0)
    assert late_std(plain) > 400.0  # N: no settling without the controller
    assert late_std(guarded) < 0.6 * late_std(plain)
    port = guarded.scheme.port
    assert port is not None and np.all(port.energy >= -1e-9)
    assert float(np.sum(port.dissipated)) > 0.0  # it had to act


@pytest.mark.slow
def test_identified_model_feeds_back_the_force(exc: hh.Machine, tmp_path: object) -> None:
    """``params``: the closed loop's estimate comes from the identified model (the machine
    station's IdentifiedForce); in steady contact on the plate it tracks the truth as the
    quasi-static estimate does (here within 5 %); the CLI takes --params only with
    --scheme and refuses a missing file before running."""
    from pathlib import Path

    from typer.testing import CliRunner

    from hydrohaptic.cli import app
    from hydrohaptic.estimation.params import params_toml
    from hydrohaptic.estimation.pipeline import identify_samples, load_samples
    from hydrohaptic.sim.run import run_open_loop

    d = Path(str(tmp_path))
    run_open_loop(exc, env="none", input_name="excite", duration=10.0, seed=1,
                  log_path=d / "excite.mcap")
    ident = identify_samples(load_samples(d / "excite.mcap"), "gravity", qd_static=0.03,
                             qdd_static=0.1)
    loop = ClosedLoop(exc, scheme="rate-stiffness", operator="press", env="wall", seed=5,
                      params=ident)
    loop.run(7.0)
    s = loop.summary()
    assert s["estimator"].startswith("identified gravity")
    t = np.array(loop.trace.t)
    f_est = np.array(loop.trace.f_est)[t > 5.0, 2]
    f_true = np.array(loop.trace.f_true)[t > 5.0, 2]
    assert np.mean(f_true) < -5e3  # pressing on the plate
    assert abs(np.mean(f_est) / np.mean(f_true) - 1.0) < 0.05
    params = d / "params.toml"
    params.write_text(params_toml(ident))
    runner = CliRunner()
    r = runner.invoke(app, ["simulate", "excavator-20t", "--params", str(params)])
    assert r.exit_code == 2 and "--params needs --scheme" in r.output
    r = runner.invoke(app, ["simulate", "excavator-20t", "--scheme", "rate-stiffness",
                            "--params", str(d / "missing.toml")])
    assert r.exit_code == 2 and "no such parameter file" in r.output
    r = runner.invoke(app, ["simulate", "excavator-20t", "--scheme", "rate-stiffness",
                            "--operator", "press", "--env", "wall", "--duration", "1",
                            "--params", str(params), "--json"])
    assert r.exit_code == 0, r.output
    assert "identified gravity" in r.output


def test_any_master_runs_the_loop_the_gimbal_joystick_too(exc: hh.Machine) -> None:
    """The loop takes any MasterDevice: seed 001's 2-axis gimbal (angles, rad; its own PD
    spring) drives reach (cabin x) and height (cabin z); with gains for its +-25 deg
    (full deflection 0.5 m/s, deadband 10 %) a reach by sight gets the tip to the target."""
    from hydrohaptic.master import GimbalJoystick, MaglevMaster

    gains = {"K_vel": 0.5 / 0.436, "x_db": 0.0436}
    loop = ClosedLoop(exc, scheme="rate-none", operator="reach", env="none", master="gimbal",
                      reach_offset=(0.5, 0.0, 0.3), **gains).run(4.0)
    s = loop.summary()
    assert isinstance(loop.master, GimbalJoystick) and loop.axes.axes == ((0, 1.0), (2, 1.0))
    assert s["task"]["distance_m"] < 0.1 < s["max_handle_excursion_m"]  # rad on the gimbal
    assert s["events"]["armed"] == 1
    own = GimbalJoystick(K_p=2.0, rate_hz=1000.0)
    assert ClosedLoop(exc, scheme="rate-none", operator="reach", master=own,
                      **gains).master is own
    with pytest.raises(ValueError, match="master: steps at 500 Hz"):
        ClosedLoop(exc, scheme="rate-none", master=GimbalJoystick(rate_hz=500.0))
    with pytest.raises(ValueError, match="axes: 2 master axes mapped, the master has 3"):
        ClosedLoop(exc, scheme="rate-none", master=MaglevMaster(3), axes=((0, 1.0), (2, 1.0)))
    with pytest.raises(ValueError, match="task_axis 1: no master axis drives cabin axis 1"):
        ClosedLoop(exc, scheme="rate-none", operator="press", master="gimbal", task_axis=1)
    with pytest.raises(ValueError, match="master must be"):
        ClosedLoop(exc, scheme="rate-none", master="haptic-glove")


@pytest.mark.slow
def test_learn_dead_time_learns_the_press_dead_time(exc: hh.Machine) -> None:
    """``ForceTargetOperator(learn_dead_time=True)``: on the wall, rate-force, seed 1, the
    subject's short presses change nothing, so it learns a press dead time of the size the
    machine's answer to one move shows (docs/experiments.md: nothing for the first ~0.25 s)
    and stops by its judgement; the default doubles instead, learns none, and hunts."""
    runs = {}
    for learn in (False, True):
        loop = ClosedLoop(exc, scheme="rate-force", operator="force-target", env="wall",
                          seed=1, target_force=-1.0e4)
        loop.op.learn_dead_time = learn
        loop.run(20.0)
        runs[learn] = loop
    default, learned = runs[False].op, runs[True].op
    assert default.dead_time_belief == [0.0, 0.0] and default.stop_reason is None
    assert 0.15 < learned.dead_time_belief[0] < 0.4
    assert learned.stop_reason == "judged"
    f = runs[True].summary()["task"]["achieved_force_N"]
    assert f == pytest.approx(-1.0e4, rel=0.2)
