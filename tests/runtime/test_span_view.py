"""The operator's span arrays kept as the state of record across a period
(``OperatorStation.span_view``): where only readers run between two spans (the station's
command, heartbeat and log tasks, an observer declared ``writes_stations=False``) the
Python objects are written back for them and the next span goes on from the arrays
without packing them again. What a user reads must be what the tick-by-tick session
(``session.spans = False``) gives, to the bit: the counters written back at each view (a
guard that limits every tick in contact), what a reading observer sees of the simulated
operator at each sample, and an observer that writes (the default) still gets the full
write-back and the packing after it.
"""

from __future__ import annotations

from typing import Any

import pytest
from span_state import assert_same  # tests/runtime/span_state.py
from test_span_edges import FT, _seen  # tests/runtime/test_span_edges.py

import hydrohaptic as hh
from hydrohaptic.closedloop import ClosedLoop
from hydrohaptic.runtime.loop import Task
from hydrohaptic.runtime.operator_kernel import CompiledOperatorPath
from hydrohaptic.runtime.safety import ForceGuard


def _counters(loop: ClosedLoop) -> tuple[Any, ...]:
    st = loop.session.operator
    op = loop.op
    assert isinstance(op, hh.operator.ForceTargetOperator)
    return (st.guard.limited, st.guard.rejected, st.scheme.rejected, st.compiled.ticks,
            st.device.state.rejected, st.device.state.t, op.rejected, op.t,
            len(op._noise_rows), list(op._lag.x), op._timer, op._cue_sum)


def _count_packs(monkeypatch: pytest.MonkeyPatch) -> dict[str, int]:
    calls = {"pack": 0}
    orig = CompiledOperatorPath.pack

    def pack(self: CompiledOperatorPath, *args: Any) -> Any:
        calls["pack"] += 1
        return orig(self, *args)

    monkeypatch.setattr(CompiledOperatorPath, "pack", pack)
    return calls


def test_counters_written_back_at_each_view_count_once(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A force guard of 0.3 N on the force-feedback scheme limits most ticks in contact:
    the counts written back at each period's view start again in the arrays (not counted
    twice), and the arrays are packed a few times in the run, not once a period."""
    calls = _count_packs(monkeypatch)
    runs = []
    for spans in (True, False):
        loop = ClosedLoop(hh.load_machine("excavator-20t"), **{**FT, "scheme": "rate-force"})
        st = loop.session.operator
        st.guard = ForceGuard(0.3, st.scheme.n)
        loop.session.spans = spans
        calls["pack"] = 0
        loop.run(2.0)
        loop.run(0.37)
        runs.append((_seen(loop), _counters(loop), calls["pack"]))
        loop.close()
    (fast, c_fast, packs), (ref, c_ref, _) = runs
    assert c_ref[0] > 100  # the guard limited the feedback, tick after tick
    assert_same(fast, ref)
    assert c_fast == c_ref
    assert packs < 80  # 237 periods; 277 packs before the arrays were kept


def test_an_observer_that_reads_sees_the_operator_of_its_tick() -> None:
    """A reading observer (``writes_stations=False``) every 10 ms records the simulated
    operator's own state (its time, timer, cue sum, noise rows left, lag): the values of
    the tick-by-tick session at each sample."""
    runs = []
    for spans in (True, False):
        loop = ClosedLoop(hh.load_machine("excavator-20t"), **FT)
        loop.session.spans = spans
        seen: list[tuple[Any, ...]] = []
        s = loop.session
        def look(t: float, seen: list[tuple[Any, ...]] = seen,
                 loop: ClosedLoop = loop) -> None:
            seen.append((t, *_counters(loop)))

        task = Task("look", 0.01, look, writes_stations=False)
        s.run(1.5, observers=[task])
        runs.append((seen, _counters(loop)))
        loop.close()
    assert len(runs[0][0]) == 150
    assert runs[0] == runs[1]


def test_an_observer_that_writes_gets_the_full_write_back() -> None:
    """An observer that changes the simulated operator (its belief of the gain, every
    10 ms; declared as the default ``writes_stations=True``): the spans after it start
    from the objects, as tick by tick."""
    runs = []
    for spans in (True, False):
        loop = ClosedLoop(hh.load_machine("excavator-20t"), **FT)
        loop.session.spans = spans
        op = loop.op
        assert isinstance(op, hh.operator.ForceTargetOperator)

        def nudge(t: float, op: Any = op) -> None:
            op.gain_belief *= 1.01

        loop.session.run(2.5, observers=[Task("nudge", 0.01, nudge)])
        runs.append((_seen(loop), _counters(loop), op.gain_belief, op.f_believed))
        loop.close()
    assert_same(runs[0][0], runs[1][0])
    assert runs[0][1:] == runs[1][1:]
