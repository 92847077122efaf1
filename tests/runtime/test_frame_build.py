"""Frames and messages built without the dataclasses' ``__init__`` (protocol.make_frame,
decode_payload) equal those built by it, and the safety gate's plain-loop checks agree
with the generator expressions they replace."""

from __future__ import annotations

import dataclasses
import math
import random

from hydrohaptic.runtime.protocol import (
    Command,
    Feedback,
    Frame,
    decode_payload,
    encode_payload,
    make_command,
    make_feedback,
    make_frame,
)
from hydrohaptic.runtime.safety import (
    VALUES_NOT_FINITE,
    VALUES_OK,
    VALUES_OUT_OF_RANGE,
    _within,
    all_finite,
    command_values,
)


def _same(a: object, b: object) -> None:
    assert type(a) is type(b)
    assert a == b and hash(a) == hash(b) and repr(a) == repr(b)
    assert dataclasses.asdict(a) == dataclasses.asdict(b)  # type: ignore[call-overload]


def test_decoded_messages_equal_init_built() -> None:
    rng = random.Random(3)
    for _ in range(200):
        v = tuple(rng.uniform(-2, 2) for _ in range(3))
        h = tuple(rng.uniform(-1, 1) for _ in range(3))
        flags = [rng.random() < 0.5 for _ in range(5)]
        cmd = Command(v, h, *flags)  # type: ignore[arg-type]
        _same(decode_payload(*encode_payload(cmd)), cmd)
        _same(make_command(v, h, *flags), cmd)  # type: ignore[arg-type]
        n, k = rng.randint(0, 6), rng.randint(0, 6)
        fb = Feedback(state=rng.randint(0, 255), f_e=v, force_source=rng.randint(0, 3),
                      p_tip=h, q=tuple(rng.gauss(0, 1) for _ in range(n)),
                      u=tuple(rng.uniform(-1, 1) for _ in range(k)), echo_t=rng.random())
        _same(decode_payload(*encode_payload(fb)), fb)
        fr = make_frame(3, 7, 11, 0.25, 9, cmd)
        _same(fr, Frame(3, 7, 11, 0.25, 9, cmd))
        try:
            fr.seq = 12  # type: ignore[misc]
        except dataclasses.FrozenInstanceError:
            pass
        else:
            raise AssertionError("a built frame must stay frozen")


def test_feedback_built_and_packed_as_by_init_and_two_structs() -> None:
    """make_feedback equals Feedback(...), and the one-struct payload has the bytes of the
    header struct and the arrays' struct end to end (the encoding before)."""
    import struct

    import pytest

    from hydrohaptic.runtime.protocol import _FB_HEAD

    rng = random.Random(4)
    for _ in range(300):
        n, k = rng.randint(0, 24), rng.randint(0, 24)
        args = (rng.randint(0, 31), tuple(rng.gauss(0, 1e4) for _ in range(3)),
                rng.randint(0, 2), tuple(rng.uniform(-9, 9) for _ in range(3)),
                tuple(rng.gauss(0, 1) for _ in range(n)),
                tuple(rng.uniform(-1, 1) for _ in range(k)), rng.random())
        fb = make_feedback(*args)
        _same(fb, Feedback(*args))  # type: ignore[arg-type]
        s, f_e, src, p, q, u, echo = args
        two = (_FB_HEAD.pack(s, src, *f_e, *p, n, k, echo)
               + struct.Struct(f"<{n}d{k}d").pack(*q, *u))
        assert encode_payload(fb)[1] == two
    with pytest.raises(ValueError, match="f_e and p_tip"):  # would shift into one struct
        encode_payload(make_feedback(0, (1.0, 2.0), 0, (1.0, 2.0, 3.0, 4.0), (), (), 0.0))
    with pytest.raises(struct.error):
        encode_payload(make_feedback(0, (1.0, 2.0, 3.0), 0, (1.0, 2.0, 3.0), ("x",), (), 0.0))


def test_plain_loop_checks_match_generators() -> None:
    rng = random.Random(5)
    pool = [0.0, -0.0, 1.0, -1.0, 1.5, -1.5, 1e308, -1e308, math.inf, -math.inf, math.nan]
    for _ in range(2000):
        v = [rng.choice(pool) if rng.random() < 0.5 else rng.uniform(-2, 2)
             for _ in range(rng.randint(0, 4))]
        lim = rng.choice([1.0, 0.5, 1e308])
        assert all_finite(v) == all(math.isfinite(x) for x in v)
        assert _within(v, lim) == (not any(abs(x) > lim for x in v))


def test_command_values_is_the_gates_two_checks_in_one() -> None:
    """command_values answers what the gate's ``all_finite`` pair then ``_within`` pair
    answered (not finite first, then out of range), on values at and around the limits."""
    rng = random.Random(9)
    pool = [0.0, -0.0, 1.0, -1.0, 1.0000000000000002, -1.0000000000000002, 0.05, 5.0,
            5.000000000000001, 1e308, -1e308, math.inf, -math.inf, math.nan]
    seen = set()
    for _ in range(20000):
        v, h = ([rng.choice(pool) if rng.random() < 0.4 else rng.uniform(-6, 6)
                 for _ in range(3)] for _ in range(2))
        lim = rng.choice([1.0, 5.0])
        if not (all_finite(v) and all_finite(h)):
            want = VALUES_NOT_FINITE
        elif not (_within(v, lim) and _within(h, 1.0)):
            want = VALUES_OUT_OF_RANGE
        else:
            want = VALUES_OK
        assert command_values(v, h, lim) == want, (v, h, lim)
        seen.add(want)
    assert seen == {VALUES_OK, VALUES_NOT_FINITE, VALUES_OUT_OF_RANGE}


def _feedback_two_structs(p: bytes) -> Feedback:
    """The feedback decoder before the one-struct unpack (the head, then the arrays at
    their offset), the reference of the test below."""
    import struct

    from hydrohaptic.runtime.protocol import _FB_HEAD, MAX_AXES, ProtocolError

    try:
        h = _FB_HEAD.unpack_from(p)
        n, k = h[8], h[9]
        if n > MAX_AXES or k > MAX_AXES or len(p) != _FB_HEAD.size + 8 * (n + k):
            raise ProtocolError("bad_length", f"feedback payload {len(p)} bytes")
        arr = struct.Struct(f"<{n}d{k}d").unpack_from(p, _FB_HEAD.size)
    except struct.error as exc:
        raise ProtocolError("bad_payload", str(exc)) from None
    return Feedback(state=h[0], f_e=(h[2], h[3], h[4]), force_source=h[1],
                    p_tip=(h[5], h[6], h[7]), q=arr[:n], u=arr[n:], echo_t=h[10])


def test_feedback_decoded_as_by_two_structs_good_and_bad_payloads() -> None:
    """The one-struct decoder gives the two-struct decoder's message, or its rejection
    with the same reason and text: short, long, truncated, too many axes, random bytes."""
    from hydrohaptic.runtime.protocol import T_FEEDBACK, ProtocolError

    rng = random.Random(6)
    reasons = set()
    for _ in range(3000):
        n, k = rng.randint(0, 26), rng.randint(0, 26)
        fb = Feedback(state=rng.randint(0, 255), f_e=(1.5, -2.0, 3e4),
                      force_source=rng.randint(0, 2), p_tip=(0.1, 0.2, -0.3),
                      q=tuple(rng.gauss(0, 1) for _ in range(n)),
                      u=tuple(rng.uniform(-1, 1) for _ in range(k)), echo_t=rng.random())
        if n <= 24 and k <= 24:
            p = encode_payload(fb)[1]
        else:  # more axes than a frame may carry: the encoder refuses, build by hand
            p = b"\x01\x00" + bytes(48) + bytes([n, k]) + bytes(8 + 8 * (n + k))
        cut = rng.random()
        if cut < 0.2:
            p = p[: rng.randint(0, len(p))]
        elif cut < 0.3:
            p = p + bytes(rng.randint(1, 9))
        elif cut < 0.4:
            p = bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 90)))
        try:
            want: object = _feedback_two_structs(p)
        except ProtocolError as exc:
            want = (exc.reason, str(exc))
        try:
            got: object = decode_payload(T_FEEDBACK, p)
        except ProtocolError as exc:
            got = (exc.reason, str(exc))
        if isinstance(want, Feedback):
            _same(got, want)
        else:
            assert got == want, (p, got, want)
            reasons.add(want[0])
    assert reasons == {"bad_length", "bad_payload"}
