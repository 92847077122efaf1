"""The hydrohaptic command line: JSON outputs and clear errors."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from hydrohaptic.cli import app

runner = CliRunner()


def test_machines_json_lists_names() -> None:
    res = runner.invoke(app, ["machines", "--json"])
    assert res.exit_code == 0, res.output
    rows = json.loads(res.stdout)
    assert [r["name"] for r in rows] == ["excavator-20t", "feller-buncher", "log-loader-215"]


def test_info_json(tmp_path: Path) -> None:
    res = runner.invoke(app, ["info", "excavator-20t", "--json"])
    assert res.exit_code == 0, res.output
    info = json.loads(res.stdout)
    assert [j["name"] for j in info["joints"]] == ["swing", "boom", "stick", "bucket"]
    assert {c["name"] for c in info["cylinders"]} == {"boom", "stick", "bucket"}
    assert 9.0 < info["envelope_m"]["max_reach"] < 11.0


def test_info_unknown_machine_fails_clearly() -> None:
    res = runner.invoke(app, ["info", "bulldozer"])
    assert res.exit_code == 2
    assert "unknown machine 'bulldozer'" in res.output


def test_demo_writes_report_and_summary(tmp_path: Path) -> None:
    res = runner.invoke(app, ["demo", "--out", str(tmp_path), "--quick", "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads((tmp_path / "summary.json").read_text())
    assert len(doc["machines"]) == 3
    for m in doc["machines"]:
        assert m["model_check"]["rnea_vs_pinocchio_rel"] < 1e-9
        assert m["model_check"]["fk_vs_mujoco_m"] < 1e-9
    assert 0.3 < doc["plant"]["boom_step_lag_s"] < 0.5
    st = doc["stability"]
    assert st["rate_force_max_gain_delay_0.4s"] < st["rate_force_max_gain_no_delay"]
    assert doc["sweep"]["stable_fraction"]["rate-stiffness"] == 1.0
    page = (tmp_path / "report.html").read_text()
    assert "Every number in this report comes from simulation" in page
    assert page.count("<figure>") >= 3 and "data:image/png;base64," in page
    assert "http://" not in page.replace("http://www.w3.org", "")  # self-contained
    assert set(doc["schemes"]) == {"rate-none", "rate-force", "rate-force+passivity",
                                   "rate-derivative", "rate-stiffness"}
    for s in doc["schemes"].values():
        assert {"mean_error_N", "sd_N", "ci95"} <= set(s)
    assert doc["compensation"]["endpoint_rms_N"] < 0.05 * doc["compensation"]["endpoint_peak_N"]
    assert list((tmp_path / "logs").glob("*.mcap"))


def test_bench_json() -> None:
    res = runner.invoke(app, ["bench", "plant", "--json"])
    assert res.exit_code == 0, res.output
    p = json.loads(res.stdout)["plant"]
    assert p["ratio_plant_to_mj_step"] > 1.0 and p["real_time_factor"] > 10.0
    res = runner.invoke(app, ["bench", "everything"])
    assert res.exit_code == 2 and "plant, loop or all" in res.output
