"""The authenticated link against an attacker on the network (loopback): without the key
nothing pairs, nothing moves a valve, nothing locks out or blinds the genuine peer, and
replayed genuine frames are dropped; the genuine operator still pairs, arms and moves."""

from __future__ import annotations

import random

import numpy as np
import pytest

from hydrohaptic.runtime.harness import StationPair
from hydrohaptic.runtime.link import TICK_DATAGRAMS, UdpLink
from hydrohaptic.runtime.protocol import Command, Feedback, Hello, HelloAck, encode
from hydrohaptic.runtime.secure import (
    ReplayWindow,
    SecureChannel,
    generate_key,
    read_key,
    write_key,
)


@pytest.fixture
def pair():  # type: ignore[no-untyped-def]
    p = StationPair()
    yield p
    p.close()


def _stranger() -> SecureChannel:
    """An attacker's channel: a key of its own, session keys made up."""
    ch = SecureChannel(generate_key(), "operator")
    ch.start_pairing()
    ch.finish_pairing(HelloAck("x", 4, 100.0, ch.nonce_o, b"m" * 16))
    return ch


def test_a_stranger_cannot_pair_first_or_drive(pair) -> None:  # type: ignore[no-untyped-def]
    ms = pair.machine
    evil = UdpLink()
    try:
        # before the operator: a hello in clear, one sealed with another key, commands
        evil.send(encode(Hello("evil"), session=99, seq=1, t=0.0, counter=0), ms.link.address)
        ch = SecureChannel(generate_key(), "operator")
        evil.send(ch.seal(Hello("evil", ch.start_pairing()), session=99, seq=2, t=0.0,
                          counter=0), ms.link.address)
        for k in range(50):
            evil.send(encode(Command(v=(0.5, 0, 0), enable=k > 0), session=99, seq=3 + k,
                             t=0.0, counter=k), ms.link.address)
        for _ in range(-(-52 // TICK_DATAGRAMS)):  # a tick takes TICK_DATAGRAMS of them
            ms.base_tick(0.0)
        assert ms.safety.session is None  # nobody paired
        c = ms.safety.counts
        assert c["rejected:not_authenticated"] == 51 and c["rejected:bad_auth"] == 1
        pair.run(1.5)  # the genuine operator pairs, arms (0.3 s) and moves (0.5 s)
        assert ms.safety.session == pair.operator.session and "armed" in pair.kinds()
        assert any(np.abs(u).max() > 0 for t, u in pair.device.applied if t > 1.0)
    finally:
        evil.close()


def test_replayed_and_forged_frames_move_nothing_and_lock_out_nobody(pair) -> None:  # type: ignore[no-untyped-def]
    """Sniffed genuine frames replayed, and frames forged with a future send time and the
    largest sequence number, from the operator's own address: all dropped before any
    state changes; the genuine operator keeps driving."""
    sniffed: list[bytes] = []
    link = pair.operator.link
    send = link._raw_send

    def tap(data: bytes, addr: tuple[str, int]) -> None:
        sniffed.append(data)
        send(data, addr)

    link._raw_send = tap  # type: ignore[method-assign]
    pair.run(1.5)
    ms = pair.machine
    assert "armed" in pair.kinds()
    state = (ms.safety.offset, ms.safety.last_seq, ms.safety.last_counter, ms.safety.session)
    pair.handle.amplitude = (0.0, 0.0, 0.0)  # the operator now holds still
    evil = _stranger()
    forged = [evil.seal(Command(v=(0.9, 0, 0), enable=True), session=pair.operator.session,
                        seq=0xFFFFFFFF, t=1e6, counter=1),
              evil.seal(Hello("evil", evil.nonce_o), session=pair.operator.session, seq=5,
                        t=1e6, counter=0)]
    link._raw_send = send  # type: ignore[method-assign]
    for raw in sniffed + forged:  # replayed from the operator's address itself
        link._raw_send(raw, ms.link.address)
    for _ in range(-(-len(sniffed + forged) // TICK_DATAGRAMS)):  # TICK_DATAGRAMS a tick
        ms.base_tick(pair.now())
    assert (ms.safety.offset, ms.safety.last_seq, ms.safety.last_counter,
            ms.safety.session) == state
    c = ms.safety.counts
    hellos = sum(1 for raw in sniffed if raw[3] == 1)  # a repeated hello is answered again
    assert hellos >= 1 and c["rejected:replayed"] == len(sniffed) - hellos
    assert c["rejected:bad_auth"] == 2
    n0 = len(pair.device.applied)
    pair.run(1.0)  # still paired and armed: the replays and forgeries changed nothing
    assert ms.safety.active and ms.safety.session == pair.operator.session
    assert max(float(np.abs(u).max()) for _, u in pair.device.applied[n0 + 50:]) < 0.2
    assert "watchdog" not in pair.kinds()


def test_forged_feedback_does_not_blind_the_operator(pair) -> None:  # type: ignore[no-untyped-def]
    pair.run(1.0)
    op = pair.operator
    f_before = list(op.f_e_C)
    evil = _stranger()
    fb = Feedback(state=0, f_e=(float("nan"), 0.0, 0.0), force_source=2, p_tip=(0, 0, 0))
    for seq in (10**6, 0xFFFFFFFF):
        for raw in (evil.seal(fb, session=op.session, seq=seq, t=1e6, counter=0),
                    encode(fb, session=op.session, seq=seq, t=1e6, counter=0)):
            pair.machine.link._raw_send(raw, op.link.address)  # from the machine's port
    op.base_tick(pair.now())
    assert op.counts["rejected:bad_auth"] == 2 and op.counts["rejected:not_authenticated"] == 2
    assert op.last_rx_seq < 10**6 and op.f_e_C == f_before
    pair.run(0.5)
    assert op.machine_active and not op.link_lost


def test_fuzzed_frames_are_never_accepted() -> None:
    """1e5 frames: random bytes, and genuine frames with random bit flips or truncation:
    none opens."""
    key = generate_key()
    op, mach = SecureChannel(key, "operator"), SecureChannel(key, "machine")
    nonce_m = mach.pair(op.start_pairing())
    op.finish_pairing(HelloAck("m", 4, 100.0, op.nonce_o, nonce_m))
    genuine = [op.seal(Command(v=(0.1 * i, 0, 0), enable=True), session=5, seq=i, t=0.01 * i,
                       counter=i) for i in range(1, 65)]
    genuine_set = set(genuine)
    rng = random.Random(1)
    accepted = 0
    for n in range(100_000):
        if n % 2:
            raw = bytes(rng.getrandbits(8) for _ in range(rng.randrange(0, 120)))
        else:
            b = bytearray(rng.choice(genuine))
            for _ in range(rng.randrange(1, 4)):
                b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
            raw = bytes(b[: rng.randrange(len(b) - 3, len(b) + 1)])
            if raw in genuine_set:  # two flips of one bit and no cut: the genuine frame
                continue
        try:
            mach.open(raw)
            accepted += 1
        except Exception as exc:  # noqa: BLE001 - only ProtocolError is allowed
            assert type(exc).__name__ == "ProtocolError", repr(exc)
    assert accepted == 0
    assert mach.open(genuine[0]).msg.v[0] == 0.1  # the genuine frame still opens
    with pytest.raises(Exception, match="replayed"):
        mach.open(genuine[0])


def test_replay_window_and_key_files(tmp_path) -> None:  # type: ignore[no-untyped-def]
    w = ReplayWindow(8)
    assert [w.check_and_accept(s) for s in (1, 3, 2, 3, 20, 12, 11, 13, 12)] == [
        True, True, True, False, True, False, False, True, False]  # 11, 12: out of window
    path = write_key(tmp_path / "k")
    assert len(read_key(path)) == 32 and (path.stat().st_mode & 0o777) == 0o600
    with pytest.raises(FileExistsError):
        write_key(path)
    path.write_text("zz\n")
    with pytest.raises(ValueError, match="hex digits"):
        read_key(path)
