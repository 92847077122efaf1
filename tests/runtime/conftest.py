"""Helpers: a machine and an operator station on loopback, stepped in simulated time."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from hydrohaptic.devices.virtual import SimMachine, VirtualHandle
from hydrohaptic.runtime.loop import compute_n_ticks
from hydrohaptic.runtime.machine_station import MachineStation, MachineStationConfig
from hydrohaptic.runtime.operator_station import OperatorStation, OperatorStationConfig


class RecordingMachine(SimMachine):
    """SimMachine that records every command that reaches the plant."""

    def __init__(self) -> None:
        super().__init__("excavator-20t", env="none")
        self.applied: list[tuple[float, np.ndarray]] = []

    def step(self) -> None:
        self.applied.append((self.meas.t, self._u.copy()))
        super().step()


class Pair:
    """Both stations, one tick at a time (real UDP sockets on 127.0.0.1)."""

    def __init__(self, handle: object | None = None, impairment: object | None = None,
                 scheme: str = "rate-force") -> None:
        self.device = RecordingMachine()
        self.machine = MachineStation(MachineStationConfig(listen=("127.0.0.1", 0)),
                                      device=self.device)
        self.machine.open()
        self.operator = OperatorStation(
            OperatorStationConfig(connect=self.machine.link.address, scheme=scheme),
            handle if handle is not None else VirtualHandle(), impairment=impairment)
        self.operator.open()
        self.k = 0
        self.operator_alive = True
        self._tasks_m = [(t, compute_n_ticks(t.period, 0.001)) for t in self.machine.tasks()]
        self._tasks_o = [(t, compute_n_ticks(t.period, 0.001)) for t in self.operator.tasks()]

    def run(self, duration: float, each: Callable[[float], None] | None = None) -> None:
        for _ in range(int(round(duration / 0.001))):
            t = self.k * 0.001
            if self.operator_alive:
                for task, every in self._tasks_o:
                    if (self.k - task.offset) % every == 0:
                        task.fn(t)
            for task, every in self._tasks_m:
                if (self.k - task.offset) % every == 0:
                    task.fn(t)
            if each is not None:
                each(t)
            self.k += 1

    def close(self) -> None:
        self.operator.close()
        self.machine.close()

    def kinds(self) -> list[str]:
        return [k for _, k, _ in self.machine.events]

    def first(self, kind: str) -> float:
        return next(t for t, k, _ in self.machine.events if k == kind)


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
