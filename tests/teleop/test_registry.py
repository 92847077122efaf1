"""The scheme registry: specs of the built-in schemes, registration rules, and the commands
that say when a scheme has no model for them."""

from __future__ import annotations

import dataclasses

import pytest
from typer.testing import CliRunner

from hydrohaptic.cli import app
from hydrohaptic.teleop import (
    SCHEME_NAMES,
    Cue,
    Gain,
    NoFeedback,
    SchemeSpec,
    available_schemes,
    make_scheme,
    register_scheme,
    scheme_spec,
    schemes,
    unregister_scheme,
)
from hydrohaptic.teleop.registry import DEFAULTS, K_FOR, rate_command

runner = CliRunner()


def test_builtin_specs_give_the_old_names_defaults_and_cues() -> None:
    assert SCHEME_NAMES == tuple(s.name for s in schemes(load=False))[:6] == (
        "position-force", "rate-none", "rate-force", "rate-derivative", "rate-stiffness",
        "position-impedance")
    assert sorted(DEFAULTS) == sorted([
        "K_pos", "K_vel", "x_db", "v_max", "K_for", "K_for_d", "tau_d", "f_max", "K_nom",
        "K_r", "K_min", "K_max", "Kdot_max", "magnitude", "env", "mass_min", "passivity",
        "alpha_max"])
    assert DEFAULTS["K_for"] == 1e-4 and DEFAULTS["K_r"] == 0.02 and DEFAULTS["K_nom"] == 300.0
    p = dict(DEFAULTS)
    # what closedloop._channel returned for each scheme
    expected = {"position-force": ("force", 1e4, 0.0), "rate-none": ("display", 1.0, 0.0),
                "rate-force": ("force", 1e4, 0.0),
                "rate-derivative": ("force", 0.05 / 2e-5, 0.0),
                "rate-stiffness": ("stiffness", 50.0, 300.0),
                "position-impedance": ("force", 1e4, 0.0)}
    for name, (channel, gain, zero) in expected.items():
        spec = scheme_spec(name)
        cue = spec.perceived(p)
        assert cue.channel == channel and cue.gain == pytest.approx(gain) and cue.zero == zero
        s = make_scheme(name)
        assert s.mode == spec.mode == name.split("-")[0]
        # every gain a spec declares has a unit and is a known default
        for g in spec.gains:
            assert g.unit and DEFAULTS[g.name] == g.default
    with_1d = {s.name for s in schemes() if s.oned is not None}
    linear = {s.name for s in schemes() if s.linear is not None}
    assert {"position-force", "rate-force", "rate-derivative", "rate-stiffness"} <= with_1d
    assert {"position-force", "rate-force", "rate-derivative"} <= linear
    assert scheme_spec("rate-stiffness").linear is None  # nonlinear: studied by simulation
    assert scheme_spec("rate-stiffness").oned.gain == "K_r"  # type: ignore[union-attr]


def _spec(name: str, *gains: Gain) -> SchemeSpec:
    return SchemeSpec(name, "rate", rate_command, lambda p: NoFeedback(),
                      lambda p: Cue("display", 1.0, 0.0), gains=gains)


def test_registration_rules() -> None:
    with pytest.raises(ValueError, match="already registered"):
        register_scheme(_spec("rate-force"))
    with pytest.raises(ValueError, match="gain 'K_for'.*differs"):
        register_scheme(_spec("rate-test", dataclasses.replace(K_FOR, default=1.0)))
    with pytest.raises(ValueError, match="keyword of make_scheme"):
        register_scheme(_spec("rate-test", Gain("rate_hz", 1.0, "Hz", "no")))
    with pytest.raises(TypeError, match="SchemeSpec"):
        register_scheme("rate-test")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="mode"):
        SchemeSpec("x", "velocity", rate_command, lambda p: None,  # type: ignore[arg-type]
                   lambda p: Cue("display", 1.0, 0.0))
    spec = register_scheme(_spec("rate-test", Gain("k_test", 2.0, "N/m", "a test gain")))
    try:
        assert register_scheme(spec) is spec  # the same object again: nothing happens
        assert "rate-test" in available_schemes() and DEFAULTS["k_test"] == 2.0
        assert make_scheme("rate-test", k_test=3.0).mode == "rate"
        bad = dataclasses.replace(spec, cue=lambda p: Cue("smell", 1.0, 0.0))
        register_scheme(bad, replace=True)
        with pytest.raises(ValueError, match="cue channel"):
            scheme_spec("rate-test").perceived(DEFAULTS)
    finally:
        unregister_scheme("rate-test")
    assert "rate-test" not in available_schemes() and "k_test" not in DEFAULTS
    with pytest.raises(ValueError, match="unknown scheme 'rate-test'; named schemes"):
        make_scheme("rate-test")
    with pytest.raises(KeyError):
        unregister_scheme("rate-test")


def test_commands_say_when_a_scheme_has_no_model_for_them() -> None:
    from hydrohaptic.analysis.models import loop_polys
    from hydrohaptic.experiments.sweep import grid
    from hydrohaptic.onedim import OneDimParams, simulate

    res = runner.invoke(app, ["stability", "--scheme", "rate-none", "--json"])
    assert res.exit_code == 2
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:")
    assert "'rate-none' has no linear model and no 1-D law" in lines[0]
    with pytest.raises(ValueError, match="'position-impedance' has no 1-D law"):
        simulate(OneDimParams(), "position-impedance", duration=1.0)
    with pytest.raises(ValueError, match="'rate-none' has no 1-D law"):
        grid(["rate-none"], [1.0], [0.0], ["nominal"])
    with pytest.raises(ValueError, match="no linear model for scheme 'rate-stiffness' "
                                         r"\(its 1-D law is studied by simulation"):
        loop_polys(OneDimParams(), "rate-stiffness")
