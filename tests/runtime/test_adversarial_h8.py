"""Adversarial review of the live link (H8): replays across a restart, a sniffed hello
raced from another address, frames reflected back to their sender. Each test failed on
the code before its fix (the commit that adds it says what it allowed)."""

from __future__ import annotations

import random
import statistics
import time
from collections.abc import Callable

import numpy as np

from hydrohaptic.devices.virtual import VirtualHandle
from hydrohaptic.runtime.harness import RecordingMachine
from hydrohaptic.runtime.link import TICK_DATAGRAMS, Impairment, UdpLink
from hydrohaptic.runtime.protocol import (
    HEADER,
    MAGIC,
    T_HELLO,
    Command,
    Hello,
    HelloAck,
    ProtocolError,
)
from hydrohaptic.runtime.safety import MachineSafety
from hydrohaptic.runtime.secure import SecureChannel, generate_key
from hydrohaptic.runtime.session import SimulatedSession


def _session(key: bytes) -> SimulatedSession:
    """Both stations over loopback UDP with the station key ``key`` (a virtual handle:
    enable at 0.3 s, motion from 0.5 s)."""
    return SimulatedSession(RecordingMachine(), VirtualHandle(), scheme="rate-force",
                            link="udp", key=key)


def _tap_hellos(s: SimulatedSession, into: list[bytes],
                before: Callable[[bytes, tuple[str, int]], None] | None = None) -> None:
    """Record every hello the operator sends (what a sniffer sees); ``before`` runs on
    each one before it leaves."""
    link = s.operator.link
    assert link is not None
    send = link.send  # before the link's impairment: what leaves the host

    def tap(data: bytes, addr: tuple[str, int]) -> None:
        if data[3] == T_HELLO:
            into.append(data)
            if before is not None:
                before(data, addr)
        send(data, addr)

    link.send = tap  # type: ignore[method-assign]


def _genuine_drives(s: SimulatedSession) -> bool:
    ms, op = s.machine, s.operator
    assert op.link is not None
    return (ms.safety.session == op.session and ms.safety.peer == op.link.address
            and any(k == "armed" for _, k, _ in ms.events)
            and any(float(np.abs(u).max()) > 0.0 for _, u in s.device.applied))  # type: ignore[attr-defined]


def test_hello_of_an_earlier_run_does_not_pair_after_a_restart() -> None:
    """The machine station restarts (same key file): a hello sniffed in the earlier run,
    replayed from the attacker's port before the operator's, must not take the pairing.
    Before: the machine paired with the attacker's address and refused the genuine
    operator (``pairing_refused``) for ``unpair_after`` (2 s) per stored hello."""
    key = generate_key()
    old: list[bytes] = []
    first = _session(key)
    try:
        _tap_hellos(first, old)
        first.run(0.3)
        assert old and first.machine.safety.session == first.operator.session
    finally:
        first.close()
    second = _session(key)  # both stations restarted, a new operator session
    evil = UdpLink()
    try:
        ms = second.machine
        assert ms.link is not None
        evil.send(old[0], ms.link.address)  # waits in the socket before the operator's
        second.run(1.5)
        assert ms.safety.peer != evil.address
        assert _genuine_drives(second)
        assert ms.safety.counts.get("rejected:pairing_refused", 0) == 0
    finally:
        evil.close()
        second.close()


def test_sniffed_hello_raced_from_another_address_does_not_lock_out_the_operator() -> None:
    """The operator's hello (the same nonce until it is answered) copied by an on-path
    attacker and delivered from another address just before the genuine one. Before: the
    machine paired with the attacker's address, refused the operator for 2 s, and then
    answered its hellos ``replayed`` for good (its nonce was spent): the operator's
    session never paired."""
    s = _session(generate_key())
    evil = UdpLink()
    try:
        raced: list[bytes] = []
        _tap_hellos(s, [], before=lambda data, addr: (raced.append(data),
                                                      evil.send(data, addr)))
        s.run(3.0)
        assert raced
        assert s.machine.safety.peer != evil.address
        assert _genuine_drives(s)
    finally:
        evil.close()
        s.close()


def test_operator_hello_reflected_back_does_not_delay_pairing() -> None:
    """The operator's own hello (sealed under the pairing key, its own session id) sent
    back to it from the machine's port. Before: the operator took it for a machine frame,
    moved its last received sequence number to the hello's and then refused the
    machine's answers as ``reordered`` until the machine's sequence caught up (here
    5 s of hellos to an unreachable machine: 0.5 s of refused answers)."""
    s = _session(generate_key())
    try:
        op, ms = s.operator, s.machine
        assert op.link is not None and ms.link is not None
        sent: list[bytes] = []
        _tap_hellos(s, sent)
        op.link.blackout(5.0)  # the machine unreachable for 5 s: 50 hellos
        s.run(5.0)
        assert op.paired is None and op.seq >= 50
        ms.link._raw_send(sent[-1], op.link.address)  # reflected, from the machine's port
        s.run(0.2)  # the next hello (0.1 s) is answered at once
        assert op.paired is not None
        assert op.counts.get("rejected:reordered", 0) == 0
        assert op.counts.get("rejected:unexpected_type", 0) == 1
    finally:
        s.close()


class _Op:
    """A key holder's operator end speaking straight to a :class:`MachineSafety`."""

    def __init__(self, key: bytes, session: int, addr: tuple[str, int]) -> None:
        self.ch = SecureChannel(key, "operator")
        self.session, self.addr, self.seq, self.counter = session, addr, 0, 0
        self.hello_raw = b""

    def hello(self, m: MachineSafety, t: float) -> bool:
        """Say hello and take the machine's answer (what the station sends back)."""
        self.seq += 1
        self.hello_raw = self.ch.seal(Hello("operator", self.ch.start_pairing()),
                                      session=self.session, seq=self.seq, t=t, counter=0)
        acc = m.receive(self.hello_raw, self.addr, t)
        if acc is None or acc.reply is None:
            return False
        session, to, nonce_o, nonce_m = acc.reply
        assert (session, to) == (self.session, self.addr)
        self.ch.finish_pairing(HelloAck("m", 4, 100.0, nonce_o, nonce_m))
        return True

    def cmd(self, m: MachineSafety, t: float, **kw: object) -> bool:
        self.seq += 1
        self.counter = (self.counter + 1) & 0xFF
        raw = self.ch.seal(Command(**kw), session=self.session, seq=self.seq,  # type: ignore[arg-type]
                           t=t, counter=self.counter)
        return m.receive(raw, self.addr, t) is not None


def _armed(m: MachineSafety, op: _Op, t: float) -> None:
    assert op.hello(m, t)
    assert op.cmd(m, t + 0.01, enable=False)
    assert op.cmd(m, t + 0.02, enable=True, v=(0.1, 0.0, 0.0))
    assert m.active and m.session == op.session and not m.provisional


def test_hello_of_an_earlier_run_does_not_end_a_session_whose_link_was_lost() -> None:
    """After a restart of the machine station, the confirmed operator's link lost for
    2.5 s (watchdog, machine still): a hello of the earlier run, replayed from another
    address, must not replace the session. Before: it paired the attacker's address and
    every frame of the returning operator was refused (``bad_auth``: the session keys
    were the replayed hello's)."""
    key = generate_key()
    earlier = _Op(key, 11, ("10.0.0.2", 5000))
    assert earlier.hello(MachineSafety(channel=SecureChannel(key, "machine")), 0.0)
    m = MachineSafety(channel=SecureChannel(key, "machine"))  # restarted
    op = _Op(key, 22, ("10.0.0.2", 5001))
    _armed(m, op, 10.0)
    assert not m.tick(10.3) and m.watchdog_tripped  # the link lost, valves neutral
    evil = ("10.0.0.66", 6666)
    m.receive(earlier.hello_raw, evil, 12.6)  # lost for 2.58 s > unpair_after
    assert m.session == op.session and m.peer == op.addr
    assert op.cmd(m, 12.61, enable=False) and op.cmd(m, 12.62, enable=True, v=(0.1, 0, 0))
    assert m.motion(12.62) == ("rate", (0.1, 0.0, 0.0))


def test_another_operator_still_pairs_after_the_link_was_lost() -> None:
    """What must still work: a second key holder pairs once the first operator's link has
    been lost for ``unpair_after`` with the machine still, at its first command; the first
    operator's frames are then refused; before the loss it was refused."""
    key = generate_key()
    m = MachineSafety(channel=SecureChannel(key, "machine"))
    a, b = _Op(key, 1, ("10.0.0.2", 5000)), _Op(key, 2, ("10.0.0.3", 5000))
    _armed(m, a, 0.0)
    assert not b.hello(m, 0.05) and m.counts["rejected:pairing_refused"] == 1
    m.tick(0.3)
    assert b.hello(m, 2.5)  # answered; a's session stands until b proves the key
    assert m.session == a.session
    assert b.cmd(m, 2.51, enable=False)
    assert m.session == b.session and m.peer == b.addr and not m.provisional
    assert not a.cmd(m, 2.52, enable=True, v=(0.1, 0, 0))
    assert b.cmd(m, 2.53, enable=True, v=(0.1, 0, 0)) and m.motion(2.53) is not None


def _junk(session: int, n: int, seed: int) -> list[bytes]:
    """Sealed-looking frames of ``session`` (a command's header and length, random body):
    each costs the receiver an AEAD check (about 10 us) before ``bad_auth``."""
    rng = random.Random(seed)
    return [HEADER.pack(MAGIC, 2, 3, session, 10**6 + i, 0.0, 1, 65)
            + rng.randbytes(65) for i in range(n)]


def _flooded_ticks(s: SimulatedSession, station: str, per_tick: int = 1000
                   ) -> tuple[list[int], list[float]]:
    """Five base ticks of ``station`` with ``per_tick`` junk frames queued before each:
    (rejections handled a tick, CPU s a tick)."""
    st = s.machine if station == "machine" else s.operator
    assert s.network is not None and st.link is not None
    src = s.operator.link if station == "machine" else s.machine.link
    assert src is not None
    session = s.operator.session
    handled, cpu = [], []
    for k in range(5):
        for raw in _junk(session, per_tick, k):
            s.network.deliver(raw, src.address, st.link.address)
        before = (s.machine.safety.rejected_total if station == "machine"
                  else s.operator.counts.get("rejected", 0))
        t = s.now() + 0.001 * k
        c0 = time.process_time()
        st.base_tick(t)
        cpu.append(time.process_time() - c0)
        after = (s.machine.safety.rejected_total if station == "machine"
                 else s.operator.counts.get("rejected", 0))
        handled.append(after - before)
    return handled, cpu


def test_a_flood_of_bad_frames_does_not_stall_either_stations_1khz_tick() -> None:
    """1000 sealed-looking junk frames queued at each base tick of a paired station (the
    machine's, then the operator's haptic loop). Before: a tick opened 256 of them, about
    2.6 ms of CPU in a 1 ms tick, so a sustained flood ran the loop at under 400 Hz (the
    machine's control task skipped, the operator's force render frozen with its last
    force); now at most ``TICK_DATAGRAMS`` a tick (0.3 ms), the rest wait or the kernel
    drops them."""
    s = SimulatedSession(RecordingMachine(), VirtualHandle(), scheme="rate-force",
                         link="memory", key=generate_key())
    try:
        s.run(0.6)
        assert s.machine.safety.active
        for station in ("machine", "operator"):
            handled, cpu = _flooded_ticks(s, station)
            assert max(handled) <= TICK_DATAGRAMS, (station, handled)
            assert statistics.median(cpu) < 1e-3, (station, cpu)  # the base period
        assert s.machine.safety.counts.get("paired") == 1  # the junk moved nothing
    finally:
        s.close()


def test_a_copy_of_a_genuine_frame_from_another_address_takes_no_pairing() -> None:
    """An on-path attacker copies the operator's first command after the handshake (the
    one that confirms the pairing) and delivers the copy first from its own address: the
    copy is the operator's own frame (fresh, authentic), so the gate accepts it, but the
    address it came from must not become a lock: the operator's later frames from its
    own address are accepted. (A source address is not authenticated; with a key the
    replies go to the address of the latest accepted frame.)"""
    s = _session(generate_key())
    evil = UdpLink()
    try:
        link = s.operator.link
        ms = s.machine
        assert link is not None and ms.link is not None
        send = link.send
        raced: list[bytes] = []

        def tap(data: bytes, addr: tuple[str, int]) -> None:
            if data[3] == 3 and not raced:  # the first command
                raced.append(data)
                evil.send(data, addr)
            send(data, addr)

        link.send = tap  # type: ignore[method-assign]
        s.run(1.5)
        assert raced
        assert _genuine_drives(s)
        assert ms.safety.counts.get("rejected:wrong_source", 0) == 0
    finally:
        evil.close()
        s.close()


def test_feedback_held_back_half_a_second_is_not_rendered() -> None:
    """An on-path attacker holds every machine-to-operator frame back 0.5 s (in order,
    nothing dropped: sequence numbers and tags pass) while the machine moves. Before: the
    operator accepted them as they came, so after the 0.5 s gap it rendered forces half a
    second old for as long as the attack lasted, with no link loss reported. Now the
    operator rejects a frame older than ``max_age`` (0.1 s) above the smallest one-way
    delay seen (``stale``, as the machine does for commands): the link reads lost and the
    force is ramped to zero."""
    s = _session(generate_key())
    try:
        op, ms = s.operator, s.machine
        assert ms.link is not None
        s.run(1.2)
        assert ms.safety.active and not op.link_lost
        op.guard.f_max = [1e9] * 3
        s.machine.force_source = type("F", (), {  # type: ignore[assignment]
            "code": 2, "__call__": lambda self, q, ph, pr, u: [5e4, 0.0, 0.0]})()
        ms.link.impairment = Impairment(delay=0.5)  # the attacker's hold, from now
        t0 = s.now()
        forces: list[tuple[float, float]] = []
        s.run(1.0, each=lambda t: forces.append((t, abs(op.f_out[0]))))
        late = [f for t, f in forces if t >= t0 + 0.6]
        assert op.counts.get("rejected:stale", 0) > 0
        assert op.link_lost and max(late) == 0.0
    finally:
        s.close()


def test_a_sequence_number_past_32_bits_never_reuses_an_aead_nonce() -> None:
    """The AEAD nonce of a sealed frame is its direction and its 32-bit sequence number.
    Before: ``seal`` took the sequence modulo 2^32, so frame 2^32 of a session (448 days
    of a station at about 111 frames/s) was sealed under the nonce of frame 0: the same
    keystream twice (XOR of two plaintexts) and Poly1305 forgeable. Now it is refused
    (``seq_exhausted``) and the station counts it instead of sending."""
    key = generate_key()
    m = MachineSafety(channel=SecureChannel(key, "machine"))
    op = _Op(key, 7, ("10.0.0.2", 5000))
    assert op.hello(m, 0.0)
    frames = {}
    for seq in (0, 1 << 32):
        try:
            frames[seq] = op.ch.seal(Command(), session=7, seq=seq, t=0.0, counter=0)
        except ProtocolError as exc:
            assert exc.reason == "seq_exhausted" and seq == 1 << 32
    assert len(frames) == 1
    ms = _session(key)
    try:
        ms.run(0.05)
        ms.machine.seq = (1 << 32) - 1  # the machine's next frame would wrap
        ms.run(0.05)
        assert ms.machine.safety.counts.get("rejected:seq_exhausted", 0) > 0
    finally:
        ms.close()


def test_alternating_copied_hellos_do_not_flood_the_event_log() -> None:
    """Two hellos of an earlier run (after a restart) sent alternately, 2000 in 1 s, to a
    machine that nobody has paired with: each replaces the provisional pairing of the
    other. The counts stay exact, but the events (the station's log and its stderr
    lines) are rate-limited as rejections are (20 a second and reason), so the flood
    cannot stall the loop with logging."""
    key = generate_key()
    old = [_Op(key, 100 + i, ("10.0.0.2", 5000 + i)) for i in range(2)]
    first = MachineSafety(channel=SecureChannel(key, "machine"))
    for o in old:
        assert o.hello(first, 0.0)
    events: list[str] = []
    m = MachineSafety(channel=SecureChannel(key, "machine"),
                      on_event=lambda t, k, d: events.append(k))
    evil = ("10.0.0.66", 6666)
    for i in range(2000):
        m.receive(old[i % 2].hello_raw, evil, 5.0 + i * 5e-4)
    assert m.counts["paired"] == 2000 and m.provisional
    assert events.count("paired") <= 20 + 1
    op = _Op(key, 7, ("10.0.0.3", 5000))  # the genuine operator still pairs and drives
    _armed(m, op, 6.1)
