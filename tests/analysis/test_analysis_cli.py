"""``hydrohaptic stability``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from hydrohaptic.analysis.bounds import pc_boundary, routh_bound
from hydrohaptic.cli import app
from hydrohaptic.onedim import OneDimParams

runner = CliRunner()
NAMES = ("m_m", "B_c", "K_c", "B_h", "K_h", "m_l", "B_e", "K_e", "delay")


def _run(*args: str) -> dict[str, object]:
    res = runner.invoke(app, ["stability", *args, "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert isinstance(doc, dict)
    return doc


def test_rate_force_max_gain_is_routh_and_python_control_boundary() -> None:
    doc = _run("--scheme", "rate-force", "--set", "m_l=3000", "--set", "B_e=2e5")
    params = doc["params"]
    assert isinstance(params, dict)
    assert set(NAMES) <= set(params)
    assert params["m_l"] == 3000.0 and params["B_e"] == 2e5 and params["delay"] == 0.0
    p = OneDimParams(m_l=3000.0, B_e=2e5)
    g = doc["max_gain"]
    assert isinstance(g, float)
    assert g == pytest.approx(float(routh_bound(p, "rate-force")), rel=1e-12)
    assert pc_boundary(p, "rate-force", 0.9 * g, 1.1 * g, rtol=1e-9) == pytest.approx(g, rel=1e-6)


def test_delay_option_shrinks_max_gain(tmp_path: Path) -> None:
    free = _run("--scheme", "rate-force")
    out = tmp_path / "map.png"
    delayed = _run("--scheme", "rate-force", "--delay", "0.4", "--plot", str(out))
    assert delayed["params"]["delay"] == 0.4  # type: ignore[index]
    assert delayed["max_gain"] < 0.2 * free["max_gain"]  # type: ignore[operator]
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("scheme", ["position-force", "rate-derivative", "rate-stiffness"])
def test_other_schemes_report_a_bound(scheme: str) -> None:
    doc = _run("--scheme", scheme, "--delay", "0.4")
    assert doc["scheme"] == scheme
    assert isinstance(doc["max_gain"], float) and doc["max_gain"] > 0


@pytest.mark.parametrize(("setting", "needle"), [("foo=1", "'foo'"), ("m_l=heavy", "'m_l'"),
                                                 ("K_e=-1", "'K_e'"), ("m_m", "NAME=VALUE")])
def test_bad_set_names_the_parameter(setting: str, needle: str) -> None:
    res = runner.invoke(app, ["stability", "--set", setting, "--json"])
    assert res.exit_code == 2
    assert needle in res.output


def test_bad_scheme_exit_2() -> None:
    res = runner.invoke(app, ["stability", "--scheme", "rate-magic"])
    assert res.exit_code == 2
    assert "rate-magic" in res.output
