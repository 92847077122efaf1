"""Helpers: a machine and an operator station on loopback, stepped in simulated time."""

from __future__ import annotations

import pytest

from hydrohaptic.runtime.harness import RecordingMachine, StationPair

__all__ = ["Pair", "RecordingMachine", "pair_factory"]


#: Both stations stepped in simulated time (the tests' name for the public harness).
Pair = StationPair


@pytest.fixture
def pair_factory():
    made: list[Pair] = []

    def make(**kw: object) -> Pair:
        p = Pair(**kw)  # type: ignore[arg-type]
        made.append(p)
        return p

    yield make
    for p in made:
        p.close()
