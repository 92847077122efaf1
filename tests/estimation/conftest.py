"""Simulated logs shared by the estimation tests (made once per session)."""

from __future__ import annotations

from pathlib import Path

import pytest

import hydrohaptic as hh
from hydrohaptic.estimation.excitation import run_excitation
from hydrohaptic.sim.run import run_open_loop


@pytest.fixture(scope="session")
def excavator() -> hh.Machine:
    return hh.load_machine("excavator-20t")


@pytest.fixture(scope="session")
def logs(tmp_path_factory: pytest.TempPathFactory, excavator: hh.Machine) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("estimation_logs")
    ex = d / "excite.mcap"
    run_excitation(excavator, ex, duration=30.0, seed=1, iterations=150)
    press = d / "press.mcap"
    run_open_loop(excavator, env="block", input_name="press", duration=5.0, seed=2,
                  log_path=press)
    free = d / "free.mcap"
    run_excitation(excavator, free, duration=20.0, seed=3, iterations=60)
    return {"excite": ex, "press": press, "free": free}
