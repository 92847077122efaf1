"""Which operator tasks a span's arrays may outlive (``OperatorStation.span_view``): only the
station's own command, heartbeat and log tasks as defined. One replaced on the instance (a
lambda, a partial: no ``__name__`` of the class's) or on the class (a patch that may write
the station) gets the full write-back, and the run is the tick-by-tick one to the bit; the
check of "own" crashed on the first (AttributeError) and lost the second's writes.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import pytest
from span_state import assert_same  # tests/runtime/span_state.py
from test_span_edges import FT, _seen  # tests/runtime/test_span_edges.py

import hydrohaptic as hh
from hydrohaptic.closedloop import ClosedLoop
from hydrohaptic.runtime.operator_station import OperatorStation


def _run(spans: bool, setup: Callable[[ClosedLoop], None] = lambda loop: None,
         duration: float = 1.2) -> dict[str, Any]:
    loop = ClosedLoop(hh.load_machine("excavator-20t"), **FT)
    loop.session.spans = spans
    setup(loop)
    loop.run(duration)
    seen = _seen(loop)
    span = loop.session.operator.span_runner()
    seen["spans_ran"] = spans and span is not None and span.spans > 0
    loop.close()
    return seen


@pytest.mark.parametrize("wrap", ["lambda", "partial"])
def test_a_task_replaced_on_the_instance_runs_the_reference(wrap: str) -> None:
    """The station's log task replaced on the instance by one that does the same: the run
    goes on (spans where they apply) and equals the tick-by-tick one."""

    def setup(loop: ClosedLoop) -> None:
        st = loop.session.operator
        orig = st.log_tick
        st.log_tick = (lambda t: orig(t)) if wrap == "lambda" else functools.partial(orig)

    fast, ref = _run(True, setup), _run(False, setup)
    assert fast.pop("spans_ran")
    ref.pop("spans_ran")
    assert_same(fast, ref)


def test_a_patched_command_task_that_writes_gets_the_full_write_back(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A command task patched on the class that moves the master (3 mm down a command from
    0.5 to 0.8 s): the spans after it start from the moved master, as tick by tick."""
    orig = OperatorStation.command_tick

    def command_tick(self: OperatorStation, t: float) -> None:
        orig(self, t)
        if 0.5 <= t < 0.8:
            self.device.state.x[2] -= 3e-3

    plain = _run(False)
    monkeypatch.setattr(OperatorStation, "command_tick", command_tick)
    fast, ref = _run(True), _run(False)
    assert fast.pop("spans_ran")
    ref.pop("spans_ran")
    assert (ref["x_m"] != plain["x_m"]).any()  # the patch does move the master
    assert_same(fast, ref)
