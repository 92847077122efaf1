"""Both stations on loopback UDP, stepped together in simulated time, for tests.

:class:`StationPair` is a :class:`~hydrohaptic.runtime.session.SimulatedSession` of a
machine station on a :class:`RecordingMachine` (the simulated machine that records every
valve command reaching the plant) and an operator station, with helpers to read the
machine station's events. For tests, benchmarks (``bench/reliability.py``) and dry runs
of a configuration.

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

from typing import Any

import numpy as np

from hydrohaptic.devices.virtual import SimMachine, VirtualHandle
from hydrohaptic.runtime.link import Impairment
from hydrohaptic.runtime.machine_station import MachineStationConfig
from hydrohaptic.runtime.session import SimulatedSession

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


class StationPair(SimulatedSession):
    """A machine station on a :class:`RecordingMachine` and an operator station, on
    loopback UDP (or in memory), stepped in simulated time: a
    :class:`~hydrohaptic.runtime.session.SimulatedSession` with test helpers.

    Parameters
    ----------
    handle : HandleDevice, optional
        The operator's device (default a :class:`~hydrohaptic.devices.virtual.VirtualHandle`).
    impairment : Impairment, optional
        Loss, delay, blackouts of the operator's outgoing datagrams (timed by the
        simulated clock).
    scheme : str
        The operator station's teleoperation scheme.
    machine : str
        Machine of the simulated device.
    link : {"udp", "memory"}
    """

    def __init__(self, handle: Any | None = None, impairment: Impairment | None = None,
                 scheme: str = "rate-force", machine: str = "excavator-20t",
                 link: str = "udp") -> None:
        self.recorder = RecordingMachine(machine)
        super().__init__(self.recorder, handle if handle is not None else VirtualHandle(),
                         scheme=scheme, link=link, uplink=impairment,
                         machine_config=MachineStationConfig(machine=machine))

    def rearm(self) -> None:
        """A :class:`VirtualHandle` releases enable centred, presses it again in 0.05 s
        and moves from 0.1 s from now."""
        t = self.now()
        self.handle.t_enable = t + 0.05  # type: ignore[attr-defined]
        self.handle.t_move = t + 0.1  # type: ignore[attr-defined]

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
