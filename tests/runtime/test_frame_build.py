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
    make_feedback,
    make_frame,
)
from hydrohaptic.runtime.safety import _within, all_finite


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

    from hydrohaptic.runtime.protocol import _FB_HEAD, _fb_arrays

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
        two = (_FB_HEAD.pack(s, src, *f_e, *p, n, k, echo) + _fb_arrays(n, k).pack(*q, *u))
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
