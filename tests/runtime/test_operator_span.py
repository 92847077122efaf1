"""Spans of operator-station base ticks in one compiled call, against the tick-by-tick path.

:mod:`hydrohaptic.runtime.operator_span` runs the steady ticks of a simulated force task
(move-and-wait operator, compiled scheme-guard-hand-master path) several at a time; the
reference is the same session stepped one tick at a time through the Python operator
(``Session.spans = False``). Everything a user or a log sees must be the same to the bit:
the traces, the valve commands, the operator's moves and judgements, every counter. The
operator's compiled step is also checked alone against ``ForceTargetOperator.update`` on
channels and inputs the closed loop does not produce (a display, missing and non-finite
cues).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import random
import re
from typing import Any

import numpy as np
import pytest
from span_state import assert_same  # tests/runtime/span_state.py

import hydrohaptic as hh
from hydrohaptic.closedloop import ClosedLoop
from hydrohaptic.datalog import read_log
from hydrohaptic.operator import ForceTargetOperator, Observation, subject
from hydrohaptic.operator.force_target_kernel import (
    O_FULL,
    O_LAG_X,
    mw_step_kernel,
    mw_step_needs_python,
    pack_mw,
    unpack_mw,
)

TRACE = ("t", "x_m", "x_des", "f_fb", "stiffness", "f_est", "f_true", "p_tip", "u",
         "in_contact")


def _state(loop: ClosedLoop) -> dict[str, Any]:
    """What a user can read of a run: traces, the operator's trial, every counter."""
    s = loop.session
    op, st, dev = loop.op, s.operator, s.operator.device
    out: dict[str, Any] = {k: np.asarray(getattr(loop.trace, k), dtype=float) for k in TRACE}
    out.update(
        op=(op.t, op.f_believed, op.stop_reason, op.done, op.rejected, op.net_move,
            list(op.moves), op._timer, op._cue_n, op._cue_sum, op._hold, op._ff,
            op._noise.value, len(op._noise_rows), list(op._lag.x), list(op._lag.xd),
            op._delay.head, list(op._delay.ring_view)),
        station=(list(st.command), list(st.f_out), st.scheme.rejected, st.guard.limited,
                 st.guard.rejected, st.compiled.ticks, dev.state.t, dev.state.rejected,
                 list(dev.state.x), list(dev.state.xd), list(dev.master.stiffness),
                 list(dev.f_hand), list(dev._reading.x), list(dev._reading.xd),
                 dev._reading.enable,
                 st.reading is dev._reading, st._now, dev._t),
        # (the session id is random: a new one each session)
        events=[[re.sub(r"session \d+", "session N", str(e)) for e in evs]
                for evs in (st.events, s.machine.events, loop.plant.events)],
        links=loop.link_stats(),
        summary={k: v for k, v in loop.summary().items()
                 if k not in ("wall_time_s", "real_time_factor")},
    )
    return out


@pytest.mark.parametrize(("scheme", "env", "seed", "options"), [
    ("rate-stiffness", "wall", 0, {}),               # bench/loop.py's configuration
    ("rate-force", "block", 1, {}),                  # the force felt, with its feedforward
    ("rate-stiffness", "block", 3, {"subject": "expert", "target_force": -6.0e3}),
])
def test_spans_change_nothing(scheme: str, env: str, seed: int,
                              options: dict[str, Any]) -> None:
    m = hh.load_machine("excavator-20t")
    runs = []
    for spans in (True, False):
        loop = ClosedLoop(m, scheme=scheme, operator="force-target", env=env, seed=seed,
                          **options)
        loop.session.spans = spans
        loop.run(2.0)
        loop.run(2.5)  # a second run continues where the first stopped
        runs.append(_state(loop))
        if spans:
            runner = loop.session.operator._span[2]
            assert runner is not None
            # most ticks ran in spans (all but the command ticks, and those that judge)
            assert runner.ticks > 0.6 * loop.tick
            assert runner.spans > 100
        loop.close()
    fast, ref = runs
    assert_same(fast, ref)
    assert len(ref["op"][6]) > 0  # the operator moved: judgements ran in between


def test_spans_log_the_same_messages(tmp_path: Any) -> None:
    """The MCAP log of a run with spans holds the same messages, topic by topic, as
    without (valve commands, the operator's intent, the 200 Hz truth, the master)."""
    m = hh.load_machine("excavator-20t")
    logs = []
    for spans in (True, False):
        loop = ClosedLoop(m, scheme="rate-stiffness", operator="force-target", env="block",
                          seed=2)
        loop.session.spans = spans
        path = tmp_path / f"{spans}.mcap"
        loop.run(2.0, log_path=path)
        loop.close()
        logs.append(read_log(path))
    a, b = logs
    assert a.topics == b.topics and "/machine/valve_cmd" in a.topics
    for topic in a.topics:
        if topic == "/runtime/events":
            continue  # (their session numbers are random; the events are compared above)
        ta, tb = a.topic(topic), b.topic(topic)
        assert sorted(ta) == sorted(tb), topic
        for k in ta:
            assert len(ta[k]) > 0 or topic.startswith("/runtime"), (topic, k)
            np.testing.assert_array_equal(ta[k], tb[k], err_msg=f"{topic}.{k}")
    assert len(a.topic("/machine/valve_cmd")["u"]) >= 190


def _mw_operator(channel: str, delay: float) -> ForceTargetOperator:
    subj = dataclasses.replace(subject("trained"), reaction_delay=delay)
    op = ForceTargetOperator(subj, channel, 1.0 / 3.0e4 if channel == "stiffness" else 1.0,
                             cue_zero=500.0 if channel == "stiffness" else 0.0, axis=1,
                             n_axes=3, seed=5, strategy="move-and-wait", timeout=6.0)
    op.begin_trial(-8.0e3)
    return op


@pytest.mark.parametrize(("channel", "delay"), [("display", 0.15), ("force", 0.0),
                                                 ("stiffness", 0.2)])
def test_operator_step_twin(channel: str, delay: float) -> None:
    """The compiled move-and-wait step against ``update`` over a whole trial of synthetic
    cues (missing, non-finite, noisy), judgements and the time-out left to Python."""
    ref = _mw_operator(channel, delay)
    twin = copy.deepcopy(ref)
    rng = random.Random(3)
    O = np.zeros(O_FULL)
    buf = memoryview(O.data).cast("B")
    kernel_steps = trials = moves = stopped = 0
    f = 0.0
    for k in range(6500):
        # a machine that answers the handle: 1 kN/s a mm, with noise
        f += 1.0e3 * ref._lag.x[1] + rng.uniform(-20.0, 20.0)
        v = f if channel != "stiffness" else 500.0 + 3.0e4 * abs(f)
        cue: list[float] | None = [0.0, v, 0.0]
        if k % 97 == 5:
            cue = None
        elif k % 89 == 7:
            cue = [0.0, math.nan, 0.0]
        x_m = [0.0, rng.uniform(-2e-3, 2e-3), 0.0]
        obs = Observation(x_m, [0.0] * 3, f_felt=cue if channel == "force" else None,
                          stiffness_felt=cue if channel == "stiffness" else None,
                          display_force=cue if channel == "display" else None)
        ref.update(obs)
        pack_mw(twin, buf)
        if mw_step_needs_python(O) or not twin._noise_rows:
            twin.update(obs)
        else:  # (a stopped operator's steps too: it holds the handle)
            block = twin._noise_block
            assert block is not None
            i = block.shape[0] - len(twin._noise_rows)
            has = cue is not None
            mw_step_kernel(O, O[O_LAG_X:O_LAG_X + 3], O[O_LAG_X + 3:O_LAG_X + 6],
                           twin._delay.ring_view, block[i], cue[1] if has else 0.0, has,
                           x_m[1], np.empty(3))
            unpack_mw(twin, buf, 1)
            kernel_steps += 1
        for name in ("t", "f_believed", "_ff", "_phase_wait", "_timer", "_cue_sum",
                     "_cue_n", "_hold", "net_move", "rejected", "done", "stop_reason"):
            assert getattr(twin, name) == getattr(ref, name), (k, name)
        assert twin._lag.x == ref._lag.x and twin._lag.xd == ref._lag.xd, k
        assert twin._noise.value == ref._noise.value, k
        assert len(twin._noise_rows) == len(ref._noise_rows), k
        assert twin._delay.head == ref._delay.head, k
        stopped = stopped + 1 if ref.done else 0
        if stopped > 400:  # stopped for 0.4 s, told the result: the next trial
            stopped = 0
            trials += 1
            for op in (ref, twin):
                op.end_trial(f)
                op.begin_trial(-8.0e3 if trials % 2 else 5.0e3)
            moves += len(ref.moves)
            f = 0.0
    assert kernel_steps > 3000
    # a trial ended (judged or timed out) and its stopped steps ran compiled
    assert ref.rejected > 30 and trials >= 1


def test_the_watchdog_trips_at_the_same_tick_within_spans() -> None:
    """The operator station stops sending (``sending = False``) while both stations go on:
    the machine's watchdog trips and puts the valves to neutral at the same tick with spans
    as without (the machine's span stops short of the trip), and the rest matches."""
    m = hh.load_machine("excavator-20t")
    runs = []
    for spans in (True, False):
        loop = ClosedLoop(m, scheme="rate-stiffness", operator="force-target", env="wall",
                          seed=4)
        loop.session.spans = spans
        loop.run(1.5)
        loop.session.operator.sending = False
        loop.run(1.0)
        runs.append(_state(loop))
        trips = [e for e in loop.session.machine.events if "watchdog" in str(e)]
        assert len(trips) == 1, loop.session.machine.events
        loop.close()
    fast, ref = runs
    assert_same(fast, ref)
    assert np.all(ref["u"][-50:] == 0.0)  # neutral at the end


@pytest.mark.parametrize(("scheme", "env", "seed", "duration"), [
    ("rate-force", "block", 0, 5.0),      # issue 14's command: simulate --operator reach
    ("rate-stiffness", "wall", 3, 15.0),  # the reach ends at 13.3 s
])
def test_spans_of_the_reach_operator_change_nothing(scheme: str, env: str, seed: int,
                                                    duration: float) -> None:
    """The rate-mode reach operator's compiled step in spans (operator/reach_kernel.py):
    the same traces, counters, events and operator state as tick by tick, through the
    reach's end (in Python) and after it."""
    m = hh.load_machine("excavator-20t")
    runs = []
    for spans in (True, False):
        loop = ClosedLoop(m, scheme=scheme, operator="reach", env=env, seed=seed)
        loop.session.spans = spans
        loop.run(2.0)
        loop.run(duration - 2.0)
        op, st = loop.op, loop.session.operator
        state = {k: np.asarray(getattr(loop.trace, k), dtype=float) for k in TRACE}
        state.update(
            op=(op.t, op.distance, op._inside, op.rejected, op.done, list(op._i),
                list(op._lag.x), list(op._lag.xd), [n.value for n in op._noise],
                len(op._noise_rows), op._delay.head),
            station=(list(st.command), list(st.f_out), st.scheme.rejected, st.guard.limited,
                     st.compiled.ticks, st.device.state.t, list(st.device.state.x), st._now),
            events=[[re.sub(r"session \d+", "session N", str(e)) for e in evs]
                    for evs in (st.events, loop.session.machine.events, loop.plant.events)],
            summary={k: v for k, v in loop.summary().items()
                     if k not in ("wall_time_s", "real_time_factor")})
        runs.append(state)
        if spans:
            runner = st._span[2]
            assert runner is not None and runner.ticks > 0.5 * loop.tick
        loop.close()
    assert_same(*runs)
    assert runs[1]["op"][4] == (duration > 10.0)  # done: the end ran in Python
