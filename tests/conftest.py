"""Shared fixtures: the bundled machines, loaded once per session; a test that loads every
CPU on purpose runs alone among the timed (slow) tests of every pytest process here."""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

try:
    import fcntl
except ImportError:  # pragma: no cover - not on Windows
    fcntl = None  # type: ignore[assignment]

# Bytecode is written: this host's shell sets PYTHONDONTWRITEBYTECODE=1, and on a fresh
# clone (CI) every process of the suite (the xdist workers, the command-line processes the
# tests start) then compiled each hydrohaptic module it imported from source, 0.1-0.3 s of
# CPU a process start (docs/performance.md, "The test suite"). Before the workers start
# (this file is loaded first), so they and their children inherit it.
sys.dont_write_bytecode = False
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)

import hydrohaptic as hh  # noqa: E402

MACHINES = hh.available_machines()


@pytest.fixture(scope="session", params=MACHINES)
def machine(request: pytest.FixtureRequest) -> hh.Machine:
    """Each bundled machine in turn."""
    return hh.load_machine(request.param)


@pytest.fixture(scope="session")
def excavator() -> hh.Machine:
    """The 20 t excavator."""
    return hh.load_machine("excavator-20t")


#: One lock for every pytest process of this user on this host (xdist workers, other
#: clones' runs): CPU hogs hold it exclusively, the slow tests (live processes, timed
#: watchdogs) shared. The slow step's CI run once failed a live CAN station beside the
#: ECU's CPU-hog test on the other worker (43 arms refused, a sensor fault; passes alone).
CPU_LOCK = Path(tempfile.gettempdir()) / f"hydrohaptic-tests-cpu-{os.getuid()}.lock"


@contextlib.contextmanager
def _cpu_lock(mode: int) -> Iterator[None]:
    if fcntl is None:
        yield
        return
    fd = os.open(CPU_LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, mode)
        yield
    finally:
        os.close(fd)  # releases the lock


@pytest.fixture
def every_cpu_busy_alone() -> Iterator[None]:
    """For a test that loads every CPU on purpose: no slow test runs beside it."""
    with _cpu_lock(fcntl.LOCK_EX if fcntl else 0):
        yield


@pytest.fixture(autouse=True)
def _no_cpu_hog_beside(request: pytest.FixtureRequest) -> Iterator[None]:
    """A slow test waits while a CPU-hog test runs elsewhere (and holds it off)."""
    if (request.node.get_closest_marker("slow") is None
            or "every_cpu_busy_alone" in request.fixturenames):
        yield
        return
    with _cpu_lock(fcntl.LOCK_SH if fcntl else 0):
        yield
