"""Shared fixtures: the bundled machines, loaded once per session."""

from __future__ import annotations

import pytest

import hydrohaptic as hh

MACHINES = hh.available_machines()


@pytest.fixture(scope="session", params=MACHINES)
def machine(request: pytest.FixtureRequest) -> hh.Machine:
    """Each bundled machine in turn."""
    return hh.load_machine(request.param)


@pytest.fixture(scope="session")
def excavator() -> hh.Machine:
    """The 20 t excavator."""
    return hh.load_machine("excavator-20t")
