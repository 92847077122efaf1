"""The machine's plant steps put off to the span's last tick (``MachineStation.
base_tick_after``): where the operator sends in a span's last tick, the machine's quiet
ticks before it step with that tick's step, after its receive. What a user reads must be
what the tick-by-tick session (``session.spans = False``) gives, to the bit, also where the
frame received in that tick puts the valves to neutral (the steps put off must keep the
command they had), and the steps must in fact be put off (one call, not a Python tick).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest
from span_state import assert_same  # tests/runtime/span_state.py
from test_span_edges import FT, _seen  # tests/runtime/test_span_edges.py

import hydrohaptic as hh
from hydrohaptic.closedloop import ClosedLoop
from hydrohaptic.runtime.machine_station import MachineStation
from hydrohaptic.runtime.operator_station import OperatorStation


def _estop_from(monkeypatch: pytest.MonkeyPatch, t_estop: float) -> None:
    """The operator presses its e-stop from ``t_estop`` s: every command frame sent from
    then on carries it (the machine latches it and puts the valves to neutral at the
    tick that frame arrives, the last tick of a span)."""
    orig = OperatorStation.command_tick

    def command_tick(self: OperatorStation, t: float) -> None:
        if t >= t_estop and self.reading is not None:
            self.reading = dataclasses.replace(self.reading, estop=True)
        orig(self, t)

    monkeypatch.setattr(OperatorStation, "command_tick", command_tick)


def _count_base_ticks(monkeypatch: pytest.MonkeyPatch) -> dict[str, int]:
    """Counts of the machine station's Python base ticks."""
    calls = {"base_tick": 0}
    orig = MachineStation.base_tick

    def base_tick(self: MachineStation, t: float) -> None:
        calls["base_tick"] += 1
        orig(self, t)

    monkeypatch.setattr(MachineStation, "base_tick", base_tick)
    return calls


def _run(spans: bool, duration: float) -> tuple[dict[str, Any], ClosedLoop]:
    loop = ClosedLoop(hh.load_machine("excavator-20t"), **FT)
    loop.session.spans = spans
    loop.run(duration)
    seen = _seen(loop)
    loop.close()
    return seen, loop


def test_the_machine_s_steps_wait_for_the_last_tick_s_receive(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Steady state: the machine's base ticks of a period all run in the plant's
    ``step_n`` (a Python base tick only before the steady state and at a noise refill),
    and the run is the tick-by-tick one."""
    calls = _count_base_ticks(monkeypatch)
    fast, _ = _run(True, 1.5)
    n_fast = calls["base_tick"]
    calls["base_tick"] = 0
    ref, _ = _run(False, 1.5)
    assert_same(fast, ref)
    assert calls["base_tick"] == 1500  # every tick in Python without spans
    # with: the first ticks (pairing, arming) and the noise refills, not one a period
    # (150 periods; 184 before the steps were put off)
    assert n_fast < 60


@pytest.mark.parametrize("t_estop", [0.8, 1.2])
def test_a_neutral_at_the_receive_keeps_the_steps_before_it_on_the_old_command(
        monkeypatch: pytest.MonkeyPatch, t_estop: float) -> None:
    """The command frame of a span's last tick latches the e-stop: the valves go neutral
    at that tick, and the steps of the ticks before it (put off until its receive) ran
    with the command they had, as tick by tick."""
    _estop_from(monkeypatch, t_estop)
    fast, _ = _run(True, t_estop + 0.3)
    ref, loop = _run(False, t_estop + 0.3)
    assert_same(fast, ref)
    neutral = [e for e in ref["events"][1] if "valves_neutral" in e]
    assert len(neutral) == 1 and abs(float(neutral[0].split(",")[0].strip("(")) - t_estop) < 0.02
    u = ref["u"]
    i = int(np.searchsorted(ref["t"], t_estop))
    assert np.abs(u[i - 1]).max() > 0.0  # the valves were open before
    assert not np.abs(u[-1]).any()  # and neutral after
