"""Wall-clock multi-rate loop with spin-sleep pacing and overrun counting.

A :class:`MultiRateLoop` has a base tick (e.g. 1 ms) and tasks whose periods are integer
multiples of it; it refuses to start otherwise (:class:`LoopConfigError`, after
dm_control's ``compute_n_steps``). Each tick it sleeps until shortly before the deadline,
then spins on ``time.perf_counter`` to the deadline, and runs the tasks due at that tick
in declaration order. A tick that starts more than one base period late is an *overrun*:
the missed ticks are skipped and counted, never made up in a burst — the next deadline is
the next tick boundary in the future.

This is soft real time (a Python process on a general-purpose OS): see docs/runtime.md
for the measured period error.

Example
-------
>>> calls = []
>>> loop = MultiRateLoop(0.001, [Task("fast", 0.001, lambda t: calls.append(t)),
...                               Task("slow", 0.005, lambda t: None)])
>>> stats = loop.run(duration=0.02)
>>> stats.ticks > 0  # up to 20 (soft real time: fewer on a busy machine)
True
>>> MultiRateLoop(0.001, [Task("bad", 0.0015, lambda t: None)])  # doctest: +IGNORE_EXCEPTION_DETAIL
Traceback (most recent call last):
...
hydrohaptic.runtime.loop.LoopConfigError: task 'bad': period 0.0015 s is not ...
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray


class LoopConfigError(ValueError):
    """Periods that are not positive integer multiples of the base tick."""


@dataclass
class Task:
    """A periodic task.

    Attributes
    ----------
    name : str
    period : float
        Period, s; an integer multiple of the loop's base tick.
    fn : callable
        Called with the loop time (s since start) when due.
    reads_stations : bool
        An observer of a simulated session that reads the stations' state (the default):
        the session's compiled spans are written back to the Python objects before it
        runs. False for one that reads only what the spans keep current: the plant, the
        machine device, the simulated operator's intent (``handle.intent``).
    writes_stations : bool
        An observer that may change the stations' state (the default). False for one that
        only reads it (a trace): the session's spans then go on from their compiled
        arrays after it, without packing the Python objects again.
    """

    name: str
    period: float
    fn: Callable[[float], None]
    every: int = 0
    offset: int = 0
    """Phase in base ticks: due when (tick - offset) is a multiple of the period."""
    reads_stations: bool = True
    writes_stations: bool = True


def compute_n_ticks(period: float, base: float, tol: float = 1e-9) -> int:
    """Number of base ticks in ``period``; raises :class:`LoopConfigError` if not integer."""
    if not (math.isfinite(period) and period > 0.0 and math.isfinite(base) and base > 0.0):
        raise LoopConfigError(f"periods must be finite and > 0, got {period} and {base}")
    ratio = period / base
    n = round(ratio)
    if n < 1 or abs(ratio - n) > tol * max(1.0, ratio):
        raise LoopConfigError(f"period {period} s is not an integer multiple of the base tick "
                              f"{base} s (ratio {ratio:g})")
    return n


@dataclass
class LoopStats:
    """What a run measured.

    Attributes
    ----------
    ticks : int
        Ticks executed.
    overruns : int
        Ticks that started more than one base period late.
    skipped : int
        Ticks skipped because of overruns.
    errors : (ticks,) array
        Start time minus deadline for every executed tick, s.
    task_max : dict
        Longest execution per task, s.
    """

    ticks: int = 0
    overruns: int = 0
    skipped: int = 0
    errors: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    task_max: dict[str, float] = field(default_factory=dict)

    def summary(self) -> dict[str, float]:
        """p50/p99/max of |period error| (s), overruns and skipped ticks."""
        e = np.abs(self.errors)
        if e.size == 0:
            return {"ticks": 0, "overruns": self.overruns, "skipped": self.skipped}
        return {"ticks": self.ticks, "p50_s": float(np.percentile(e, 50)),
                "p99_s": float(np.percentile(e, 99)), "max_s": float(e.max()),
                "overruns": self.overruns, "skipped": self.skipped}


class MultiRateLoop:
    """Fixed-tick loop running tasks at integer multiples of the base tick.

    Parameters
    ----------
    base_period : float
        Base tick, s.
    tasks : list of Task
    spin : float
        How long before a deadline to stop sleeping and spin, s.
    clock : callable
        Monotonic time source, s.
    max_ticks_recorded : int
        Size of the period-error record.
    """

    def __init__(self, base_period: float, tasks: list[Task], *, spin: float = 3e-4,
                 clock: Callable[[], float] = time.perf_counter,
                 max_ticks_recorded: int = 1_000_000) -> None:
        if not tasks:
            raise LoopConfigError("a loop needs at least one task")
        errs = []
        for task in tasks:
            try:
                task.every = compute_n_ticks(task.period, base_period)
            except LoopConfigError as exc:
                errs.append(f"task {task.name!r}: {exc}")
        if errs:
            raise LoopConfigError("; ".join(errs))
        if not (0.0 <= spin < 1.0):
            raise LoopConfigError(f"spin must be in [0, 1) s, got {spin}")
        self.base = float(base_period)
        self.tasks = tasks
        self.spin = spin
        self.clock = clock
        self.stats = LoopStats()
        self._errors = np.zeros(max_ticks_recorded)
        self._stop = False

    def stop(self) -> None:
        """Ask the loop to return after the current tick (callable from a task)."""
        self._stop = True

    def run(self, duration: float | None = None, max_ticks: int | None = None) -> LoopStats:
        """Run until ``duration`` s, ``max_ticks`` ticks or :meth:`stop`.

        Returns
        -------
        LoopStats
        """
        clock, base, spin = self.clock, self.base, self.spin
        stats = self.stats
        tasks = [(t, t.every, t.offset) for t in self.tasks]
        task_max = {t.name: 0.0 for t in self.tasks}
        self._stop = False
        t0 = clock()
        k = 0  # tick index: deadline t0 + k base
        n_rec = 0
        end_tick = math.inf if duration is None else duration / base
        n_end = math.inf if duration is None else math.ceil(end_tick)  # ticks 0 .. n_end-1
        while not self._stop and k < end_tick and (max_ticks is None or stats.ticks < max_ticks):
            deadline = t0 + k * base
            now = clock()
            wait = deadline - now
            if wait > spin:
                time.sleep(wait - spin)
            while clock() < deadline:
                pass
            now = clock()
            late = now - deadline
            if late > base:
                # overrun: skip the missed ticks, resume at the next boundary
                missed = int(late // base)
                stats.overruns += 1
                if k + missed >= n_end:  # the stall ran past the end: the run is over
                    stats.skipped += int(n_end - k)
                    break
                stats.skipped += missed
                k += missed
                deadline = t0 + k * base
                late = now - deadline
            if n_rec < self._errors.size:
                self._errors[n_rec] = late
                n_rec += 1
            t_loop = k * base
            for task, every, offset in tasks:
                if (k - offset) % every == 0:
                    s = clock()
                    task.fn(t_loop)
                    d = clock() - s
                    if d > task_max[task.name]:
                        task_max[task.name] = d
            stats.ticks += 1
            k += 1
        stats.errors = self._errors[:n_rec].copy()
        stats.task_max = task_max
        return stats


def run_ticks(base_period: float, tasks: list[Task], n_ticks: int, start_tick: int = 0,
              before_tick: Callable[[float], None] | None = None) -> None:
    """Run tasks in simulated time (no sleeping): ticks ``start_tick .. start_tick+n-1``.

    The same tasks as :class:`MultiRateLoop`, deterministic, for tests and replays.
    ``before_tick(t)`` is called before each tick (e.g. to set a fake clock).
    """
    for task in tasks:
        task.every = compute_n_ticks(task.period, base_period)
    for k in range(start_tick, start_tick + n_ticks):
        t = k * base_period
        if before_tick is not None:
            before_tick(t)
        for task in tasks:
            if (k - task.offset) % task.every == 0:
                task.fn(t)
