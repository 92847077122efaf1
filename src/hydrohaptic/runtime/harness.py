"""Both stations on loopback UDP, stepped together in simulated time.

:class:`StationPair` runs a machine station (on a :class:`RecordingMachine`, the simulated
machine that records every valve command reaching the plant) and an operator station
tick by tick on a 1 ms base clock: the same tasks and offsets as the wall-clock
:class:`~hydrohaptic.runtime.loop.MultiRateLoop`, with real sockets on 127.0.0.1, but
deterministic and faster than real time. For tests, benchmarks (``bench/reliability.py``)
and dry runs of a configuration.

Example
-------
>>> from hydrohaptic.runtime.harness import StationPair
>>> pair = StationPair()
>>> pair.run(1.5)  # the virtual handle enables at 0.3 s and moves from 0.5 s
>>> any(abs(u).max() > 0.0 for _, u in pair.device.applied)
True
>>> pair.close()
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from hydrohaptic.devices.virtual import SimMachine, VirtualHandle
from hydrohaptic.runtime.link import Impairment
from hydrohaptic.runtime.loop import compute_n_ticks
from hydrohaptic.runtime.machine_station import MachineStation, MachineStationConfig
from hydrohaptic.runtime.operator_station import OperatorStation, OperatorStationConfig

#: Base tick of the pair, s.
BASE_TICK = 0.001


class RecordingMachine(SimMachine):
    """:class:`~hydrohaptic.devices.virtual.SimMachine` that records the valve command
    reaching the plant at every step: ``applied``, a list of (time s, command array)."""

    def __init__(self, machine: str = "excavator-20t", env: str = "none") -> None:
        super().__init__(machine, env=env)
        self.applied: list[tuple[float, np.ndarray]] = []

    def step(self) -> None:
        """Record the command, then step the plant."""
        self.applied.append((self.meas.t, self._u.copy()))
        super().step()


class StationPair:
    """A machine and an operator station on loopback, stepped in simulated time.

    Parameters
    ----------
    handle : HandleDevice, optional
        The operator's device (default a :class:`~hydrohaptic.devices.virtual.VirtualHandle`).
    impairment : Impairment, optional
        Loss, delay, blackouts of the operator's link.
    scheme : str
        The operator station's teleoperation scheme.
    simulated_link_clock : bool
        Time the operator link's impairments (delays, blackouts) by the pair's simulated
        clock instead of the wall clock.
    machine : str
        Machine of the simulated device.
    """

    def __init__(self, handle: Any | None = None, impairment: Impairment | None = None,
                 scheme: str = "rate-force", simulated_link_clock: bool = False,
                 machine: str = "excavator-20t") -> None:
        self.device = RecordingMachine(machine)
        self.machine = MachineStation(MachineStationConfig(machine=machine,
                                                           listen=("127.0.0.1", 0)),
                                      device=self.device)
        self.machine.open()
        assert self.machine.link is not None
        self.handle = handle if handle is not None else VirtualHandle()
        self.operator = OperatorStation(
            OperatorStationConfig(connect=self.machine.link.address, scheme=scheme),
            self.handle, impairment=impairment)
        self.operator.open()
        if simulated_link_clock:
            assert self.operator.link is not None
            self.operator.link.clock = self.now
        self.k = 0
        #: Set False to stop stepping the operator station (it "dies").
        self.operator_alive = True
        self._m = [(t, compute_n_ticks(t.period, BASE_TICK)) for t in self.machine.tasks()]
        self._o = [(t, compute_n_ticks(t.period, BASE_TICK)) for t in self.operator.tasks()]

    def now(self) -> float:
        """Simulated time, s."""
        return self.k * BASE_TICK

    def run(self, duration: float, before_machine: Callable[[float], None] | None = None,
            each: Callable[[float], None] | None = None) -> None:
        """Step both stations for ``duration`` s: each base tick the operator's due tasks,
        ``before_machine(t)``, the machine's due tasks, then ``each(t)``."""
        for _ in range(int(round(duration / BASE_TICK))):
            t = self.k * BASE_TICK
            if self.operator_alive:
                for task, every in self._o:
                    if (self.k - task.offset) % every == 0:
                        task.fn(t)
            if before_machine is not None:
                before_machine(t)
            for task, every in self._m:
                if (self.k - task.offset) % every == 0:
                    task.fn(t)
            if each is not None:
                each(t)
            self.k += 1

    def rearm(self) -> None:
        """A :class:`VirtualHandle` releases enable centred, presses it again in 0.05 s
        and moves from 0.1 s from now."""
        t = self.now()
        self.handle.t_enable = t + 0.05
        self.handle.t_move = t + 0.1

    def kinds(self) -> list[str]:
        """Kinds of the machine station's events, in order."""
        return [k for _, k, _ in self.machine.events]

    def first(self, kind: str) -> float:
        """Time of the machine station's first event of ``kind``, s (StopIteration if
        none)."""
        return next(t for t, k, _ in self.machine.events if k == kind)

    def count(self, kind: str) -> int:
        """Number of the machine station's events of ``kind``."""
        return sum(1 for _, k, _ in self.machine.events if k == kind)

    def close(self) -> None:
        """Close both stations (sockets, logs)."""
        self.operator.close()
        self.machine.close()
