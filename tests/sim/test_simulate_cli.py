"""``hydrohaptic simulate``: JSON summary, MCAP log with the schema's topics, clear errors."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from hydrohaptic.cli import app
from hydrohaptic.datalog import read_log

runner = CliRunner()


def test_simulate_press_writes_log_and_summary(tmp_path: Path) -> None:
    log = tmp_path / "press.mcap"
    res = runner.invoke(app, ["simulate", "excavator-20t", "--duration", "2", "--env", "block",
                              "--input", "press", "--log", str(log), "--json"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    for key in ("sim_time_s", "wall_time_s", "real_time_factor", "events"):
        assert key in summary
    assert summary["sim_time_s"] == 2.0
    data = read_log(log)
    assert data.metadata["machine"] == "excavator-20t"
    assert data.metadata["machine_spec"]["name"] == "excavator-20t"
    for topic in ("/machine/joint_state", "/machine/pressures", "/machine/valve_cmd",
                  "/truth/endpoint_force"):
        assert topic in data.topics
    p = data.topic("/machine/pressures")
    assert p["p_head"].shape[1] == len(data.metadata["valve_names"]) == 4
    f = data.topic("/truth/endpoint_force")["f"]
    assert f.shape[1] == 3 and abs(f[-1, 2]) > 1e3  # pressing on the block by the end
    t = data.topic("/machine/joint_state")["t"]
    assert abs((t[1] - t[0]) - 0.005) < 1e-9  # 200 Hz default log rate


def test_simulate_rejects_bad_options(tmp_path: Path) -> None:
    res = runner.invoke(app, ["simulate", "excavator-20t", "--env", "moon"])
    assert res.exit_code == 2 and "--env must be one of" in res.output
    res = runner.invoke(app, ["simulate", "excavator-20t", "--input", "dance"])
    assert res.exit_code == 2 and "--input must be one of" in res.output
    res = runner.invoke(app, ["simulate", "excavator-20t", "--duration", "-1"])
    assert res.exit_code == 2
    res = runner.invoke(app, ["simulate", "excavator-20t", "--log",
                              str(tmp_path / "missing" / "x.mcap")])
    assert res.exit_code == 2 and "does not exist" in res.output


def test_simulate_refuses_options_of_the_other_mode_and_bad_values(tmp_path: Path) -> None:
    """Options a run would drop (the closed loop's without --scheme, --input with it), a
    negative seed and log rates the plant cannot sample: one line naming the option and
    the value, exit 2, no log written."""
    log = tmp_path / "x.mcap"
    cases = [
        (["--delay", "-1"], "--delay -1.0"),
        (["--operator", "bogus", "--link", "udp"], "--operator bogus, --link udp"),
        (["--scheme", "rate-force", "--input", "sine"], "--input sine"),
        (["--seed", "-1"], "--seed"),
        (["--log", str(log), "--log-rate", "inf"], "--log-rate"),
        (["--log", str(log), "--log-rate", "2000"], "--log-rate"),
        (["--scheme", "rate-force", "--log", str(log), "--log-rate", "300"], "--log-rate 300"),
    ]
    for args, named in cases:
        res = runner.invoke(app, ["simulate", "excavator-20t", "--duration", "0.05", *args])
        assert res.exit_code == 2, (args, res.output)
        assert named in res.output and res.output.strip().count("\n") == 0, (args, res.output)
        assert not log.exists(), args
    # the same values where they apply still run
    res = runner.invoke(app, ["simulate", "excavator-20t", "--duration", "0.05", "--scheme",
                              "rate-force", "--delay", "0.01", "--json"])
    assert res.exit_code == 0, res.output


def test_simulate_log_that_is_a_folder(tmp_path: Path) -> None:
    """A --log that is a folder: one line naming it (it was "[Errno 21] Is a directory")."""
    res = runner.invoke(app, ["simulate", "excavator-20t", "--duration", "0.05", "--log",
                              str(tmp_path)])
    assert res.exit_code == 2 and f"--log {tmp_path}: is a folder" in res.output
