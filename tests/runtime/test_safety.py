"""Machine-side gate and operator-side force guard, frame by frame."""

from __future__ import annotations

import math
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hydrohaptic.runtime.protocol import Command, Heartbeat, Hello, encode
from hydrohaptic.runtime.safety import ForceGuard, MachineSafety, SafetyConfig

A = ("127.0.0.1", 5000)


class Op:
    """A scripted operator speaking to a MachineSafety."""

    def __init__(self, s: MachineSafety, session: int = 9) -> None:
        self.s, self.session, self.seq, self.counter = s, session, 0, 0
        self.events: list[str] = []

    def hello(self, t: float) -> object:
        self.seq += 1
        return self.s.receive(encode(Hello(), session=self.session, seq=self.seq, t=t,
                                     counter=0), A, t)

    def cmd(self, t: float, counter_step: int = 1, **kw: object) -> object:
        self.seq += 1
        self.counter = (self.counter + counter_step) & 0xFF
        return self.s.receive(encode(Command(**kw), session=self.session, seq=self.seq, t=t,
                                     counter=self.counter), A, t)


def armed() -> tuple[MachineSafety, Op, list[tuple[float, str, str]]]:
    ev: list[tuple[float, str, str]] = []
    s = MachineSafety(SafetyConfig(), lambda t, k, d: ev.append((t, k, d)))
    op = Op(s)
    op.hello(0.0)
    op.cmd(0.01, enable=False)
    op.cmd(0.02, enable=True, v=(0.1, 0.0, 0.0))
    assert s.active
    return s, op, ev


def test_watchdog_trips_after_200ms_and_needs_reenable():
    s, op, ev = armed()
    assert s.tick(0.2) and s.tick(0.22)
    assert not s.tick(0.2201)
    assert [k for _, k, _ in ev].count("watchdog") == 1
    op.cmd(0.3, enable=True, v=(0.1, 0, 0))
    assert not s.active and s.motion(0.3) is None
    op.cmd(0.31, enable=False)
    op.cmd(0.32, enable=True, v=(0.1, 0, 0))
    assert s.motion(0.32) == ("rate", (0.1, 0.0, 0.0))


def test_duplicate_reordered_frozen_and_jump_rejected():
    s, op, _ = armed()
    raw = encode(Command(enable=True), session=9, seq=op.seq + 1, t=0.03,
                 counter=op.counter + 1)
    assert s.receive(raw, A, 0.03) is not None
    assert s.receive(raw, A, 0.031) is None
    assert s.counts["rejected:duplicate"] == 1
    old = encode(Command(enable=True), session=9, seq=2, t=0.03, counter=50)
    assert s.receive(old, A, 0.032) is None and s.counts["rejected:reordered"] == 1
    op.seq = 100
    op.counter = (op.counter + 1) & 0xFF
    assert op.cmd(0.04, counter_step=0, enable=True) is None
    assert s.counts["rejected:frozen_counter"] == 1
    assert op.cmd(0.05, counter_step=100, enable=True) is None
    assert s.counts["rejected:counter_jump"] == 1
    assert op.cmd(0.06, enable=True) is not None  # resynchronised


def test_frozen_counter_alone_trips_the_watchdog():
    s, op, _ = armed()
    for k in range(30):  # a hung sender re-sends with fresh seq, same counter
        op.cmd(0.03 + 0.01 * k, counter_step=0, enable=True, v=(0.1, 0, 0))
        s.tick(0.03 + 0.01 * k)
    assert "watchdog" in s.counts and not s.active


def test_stale_frame_rejected():
    s, op, _ = armed()
    assert op.cmd(0.5, enable=True) is not None  # 0 delay
    op.seq += 1
    op.counter += 1
    raw = encode(Command(enable=True), session=9, seq=op.seq, t=0.4, counter=op.counter)
    assert s.receive(raw, A, 0.6) is None and s.counts["rejected:stale"] == 1


@pytest.mark.parametrize("v", [(math.nan, 0, 0), (0, math.inf, 0), (0, 0, -math.inf),
                               (1.0001, 0, 0), (0, -7.0, 0)])
def test_bad_values_neutral_never_clamped(v):
    s, op, _ = armed()
    assert s.motion(0.025) is not None
    assert op.cmd(0.03, enable=True, v=v) is None
    assert s.motion(0.03) is None
    assert s.counts["rejected"] == 1


def test_deadman_release_stops_motion():
    s, op, ev = armed()
    op.cmd(0.03, enable=False, v=(0.1, 0, 0))
    assert s.motion(0.03) is None and "deadman" in [k for _, k, _ in ev]


def test_not_centred_refuses_to_arm():
    s = MachineSafety()
    op = Op(s)
    op.hello(0.0)
    op.cmd(0.01, enable=False, handle=(0.3, 0, 0))
    op.cmd(0.02, enable=True, handle=(0.3, 0, 0))
    assert not s.active
    op.cmd(0.03, enable=True, handle=(0.0, 0, 0))  # centred but no new edge
    assert not s.active


def test_estop_latched_reset_rules():
    s, op, ev = armed()
    op.cmd(0.03, enable=True, estop=True)
    assert s.estop_latched and not s.active
    op.cmd(0.04, enable=False)
    op.cmd(0.05, enable=True)
    assert not s.active  # latched
    op.cmd(0.06, enable=True, reset=True)
    assert s.estop_latched and "reset_refused" in [k for _, k, _ in ev]
    op.cmd(0.07, enable=False, reset=True, handle=(0.5, 0, 0))
    assert s.estop_latched
    op.cmd(0.08, enable=False, reset=True)
    assert not s.estop_latched
    op.cmd(0.09, enable=True)
    assert s.active


def test_pairing_only_one_operator():
    s, op, _ = armed()
    other = Op(s, session=77)
    assert other.hello(0.05) is None and s.counts["rejected:pairing_refused"] == 1
    assert other.cmd(0.06, enable=True) is None and s.counts["rejected:wrong_session"] == 1
    s.tick(0.5)
    # lost long enough and not moving: another operator may pair
    assert other.hello(3.0) is not None and s.session == 77 and not s.active


def test_heartbeat_does_not_feed_watchdog():
    s, op, _ = armed()
    for k in range(1, 40):
        op.seq += 1
        s.receive(encode(Heartbeat(0), session=9, seq=op.seq, t=0.02 + 0.01 * k, counter=0),
                  A, 0.02 + 0.01 * k)
        s.tick(0.02 + 0.01 * k)
    assert s.counts.get("watchdog") == 1


def test_fuzzed_datagrams_counted_exactly():
    s, op, _ = armed()
    rng = random.Random(5)
    good = encode(Command(enable=True), session=9, seq=10**6, t=0.03, counter=op.counter + 1)
    n = 20000
    n_rej = 0
    for i in range(n):
        if i % 2:
            raw = bytes(rng.getrandbits(8) for _ in range(rng.randrange(0, 80)))
        else:
            b = bytearray(good)
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
            raw = bytes(b)
        if s.receive(raw, A, 0.03) is None:
            n_rej += 1
    assert n_rej == n  # a single bit flip never passes the CRC; random bytes never decode
    assert s.counts["rejected"] == n
    assert s.active  # garbage neither stops nor moves anything by itself


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=600))
def test_receive_never_raises(raw):
    s = MachineSafety()
    s.receive(raw, A, 0.0)
    assert s.counts.get("rejected", 0) == 1


def test_force_guard_bounds_and_ramp():
    g = ForceGuard(10.0, 3)
    assert g.apply([20.0, -30.0, 1.0], 0.0) == [10.0, -10.0, 1.0]
    half = g.apply([10.0, 0.0, 0.0], 0.03 + 0.035)[0]
    assert 4.9 < half < 5.1
    assert g.apply([10.0, 10.0, 10.0], 0.1) == [0.0, 0.0, 0.0]
    assert g.apply([math.nan, 0.0, 0.0], 0.0) == [0.0, 0.0, 0.0]
    ages = [i * 0.001 for i in range(200)]
    scales = [g.scale(a) for a in ages]
    assert all(b <= a for a, b in zip(scales, scales[1:], strict=False))  # monotone
