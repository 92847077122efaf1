"""Versioned binary messages between the operator and machine stations.

Every datagram is one frame::

    header  <2s B B I I d B H>   magic "HH", version, type, session id, sequence number,
                                 send time (s, sender's monotonic clock), rolling counter,
                                 payload length (bytes)
    payload (type-specific, little-endian)
    crc     <I>                  CRC-32 (zlib) of header and payload

The *sequence number* is incremented by the sender for every frame it sends (all types);
the receiver rejects a frame whose sequence is not above the last one it accepted
(duplicated or reordered). The *rolling counter* (0-255) is the alive counter of the
sender's control task: it advances once per control period, so a hung task whose last
frame keeps being re-sent is caught as a frozen counter.

Example
-------
>>> from hydrohaptic.runtime.protocol import Command, encode, decode
>>> raw = encode(Command(v=(0.1, 0.0, 0.0), handle=(0.2, 0.0, 0.0), enable=True),
...              session=7, seq=1, t=0.5, counter=3)
>>> frame = decode(raw)
>>> frame.session, frame.seq, frame.counter, frame.msg.enable
(7, 1, 3, True)
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field

from hydrohaptic.estimation.force import (  # noqa: F401 - the wire codes
    FORCE_ESTIMATOR,
    FORCE_NAMES,
    FORCE_PLACEHOLDER,
    FORCE_PRESSURE,
)

MAGIC = b"HH"
VERSION = 1

# message types
T_HELLO = 1
T_HELLO_ACK = 2
T_COMMAND = 3
T_FEEDBACK = 4
T_HEARTBEAT = 5

HEADER = struct.Struct("<2sBBIIdBH")
CRC = struct.Struct("<I")
MAX_AXES = 24
"""Largest joint/valve count a feedback frame carries."""
MAX_FRAME = 512
"""Largest frame accepted, bytes."""

# command flags
F_ENABLE = 0x01
F_ESTOP = 0x02
F_RESET = 0x04
F_POSITION = 0x08
F_TARE = 0x10

# machine state flags (feedback, heartbeat)
S_ACTIVE = 0x01
S_ESTOP = 0x02
S_WATCHDOG = 0x04
S_NEED_CENTRE = 0x08
S_NEED_ENABLE = 0x10

# force sources: the codes of hydrohaptic.estimation.force's estimators


class ProtocolError(ValueError):
    """A datagram is not a valid frame; ``reason`` names why (for the rejection counts)."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


@dataclass(frozen=True)
class Hello:
    """Operator -> machine: ask to pair (the session id is in the header).

    Attributes
    ----------
    name : str
    nonce : bytes
        The operator's fresh handshake nonce ``N_o`` (16 bytes on an authenticated link,
        empty without a key; :mod:`hydrohaptic.runtime.secure`).
    """

    name: str = "operator"
    nonce: bytes = b""

    _fmt = struct.Struct("<B")


@dataclass(frozen=True)
class HelloAck:
    """Machine -> operator: pairing accepted.

    Attributes
    ----------
    machine : str
        Machine description name.
    n_joints : int
    control_hz : float
        Rate of the machine-side controller, Hz.
    nonce_o, nonce_m : bytes
        The operator's handshake nonce echoed and the machine's own (16 bytes each on an
        authenticated link, empty without a key).
    """

    machine: str
    n_joints: int
    control_hz: float
    nonce_o: bytes = b""
    nonce_m: bytes = b""


@dataclass(frozen=True)
class Command:
    """Operator -> machine, once per operator control period.

    Attributes
    ----------
    v : tuple of 3 float
        Rate mode: tip velocity, cabin frame, m/s. Position mode: tip displacement
        reference from the pose where motion was enabled, cabin frame, m.
    handle : tuple of 3 float
        Handle position as a fraction of its range, -1..1 per axis (centring check).
    enable : bool
        Deadman / enable switch held.
    estop : bool
        Software emergency stop pressed.
    reset : bool
        Explicit e-stop reset requested.
    position : bool
        Position mode (else rate mode).
    tare : bool
        Re-tare of the endpoint-force estimate requested (the machine station acts on
        the rising edge, with the valves neutral).
    """

    v: tuple[float, float, float] = (0.0, 0.0, 0.0)
    handle: tuple[float, float, float] = (0.0, 0.0, 0.0)
    enable: bool = False
    estop: bool = False
    reset: bool = False
    position: bool = False
    tare: bool = False

    _fmt = struct.Struct("<B3d3d")


@dataclass(frozen=True)
class Feedback:
    """Machine -> operator, once per machine control period.

    Attributes
    ----------
    state : int
        ``S_*`` flags.
    f_e : tuple of 3 float
        Endpoint force (machine on environment), cabin frame, N.
    force_source : int
        ``FORCE_*``: where ``f_e`` comes from (a placeholder is flagged, never hidden).
    p_tip : tuple of 3 float
        Tip position, cabin-aligned base frame, m.
    q : tuple of float
        Joint angles, rad.
    u : tuple of float
        Valve commands applied, -1..1.
    echo_t : float
        Send time of the last accepted command (s, operator clock), for the round trip.
    """

    state: int
    f_e: tuple[float, float, float]
    force_source: int
    p_tip: tuple[float, float, float]
    q: tuple[float, ...] = field(default_factory=tuple)
    u: tuple[float, ...] = field(default_factory=tuple)
    echo_t: float = 0.0


@dataclass(frozen=True)
class Heartbeat:
    """Both ways, at a low rate, independent of the control traffic.

    Attributes
    ----------
    role : int
        0 operator, 1 machine.
    state : int
        ``S_*`` flags (machine) or 0.
    """

    role: int
    state: int = 0


Message = Hello | HelloAck | Command | Feedback | Heartbeat


@dataclass(frozen=True)
class Frame:
    """A decoded frame: header fields and the message."""

    type: int
    session: int
    seq: int
    t: float
    counter: int
    msg: Message


#: The frames' 100 Hz messages (a command, a feedback, the frame) are made without their
#: frozen dataclasses' generated ``__init__`` (which sets each field by
#: ``object.__setattr__``: 1.3-1.8 us for a command): ``_new(cls)`` and its ``__dict__``
#: filled with every field, in declaration order (0.39 us a frame; 0.56 us through a
#: helper taking ``**fields``). Only for classes with no ``__post_init__`` and no default
#: a frame does not carry; equal to the ``__init__``-made objects
#: (tests/runtime/test_frame_build.py).
_new = object.__new__


_FB_HEAD = struct.Struct("<BB3d3dBBd")
_FB_N_AT = struct.calcsize("<BB3d3d")  # offset of the joint count (then the valve count)
#: A whole feedback payload (``_FB_HEAD``, then ``n`` joint angles and ``k`` valve
#: commands), by (n, k): one ``pack``/``unpack`` instead of two and a concatenation or an
#: offset; little-endian standard sizes have no padding, so the bytes are those of the
#: head struct and the arrays' struct end to end (tests/runtime/test_frame_build.py).
_FB_PAYLOADS: dict[tuple[int, int], struct.Struct] = {}


def _fb_payload(n: int, k: int) -> struct.Struct:
    """The struct of a feedback payload with ``n`` joint angles and ``k`` valve commands
    (made once per size)."""
    s = _FB_PAYLOADS.get((n, k))
    if s is None:
        s = _FB_PAYLOADS[(n, k)] = struct.Struct(_FB_HEAD.format + f"{n}d{k}d")
    return s


def make_frame(kind: int, session: int, seq: int, t: float, counter: int,
               msg: Message) -> Frame:
    """``Frame(kind, session, seq, t, counter, msg)``, made as ``_new`` above."""
    frame: Frame = _new(Frame)
    frame.__dict__.update(type=kind, session=session, seq=seq, t=t, counter=counter, msg=msg)
    return frame


def make_command(v: tuple[float, float, float], handle: tuple[float, float, float],
                 enable: bool, estop: bool, reset: bool, position: bool,
                 tare: bool) -> Command:
    """``Command(v, handle, enable, estop, reset, position, tare)``, made as ``_new``
    above (a command frame's message, sent and received at 100 Hz: 0.4 us against
    1.3-1.8 us through ``__init__``); every field given, none converted."""
    cmd: Command = _new(Command)
    cmd.__dict__.update(v=v, handle=handle, enable=enable, estop=estop, reset=reset,
                        position=position, tare=tare)
    return cmd


def make_feedback(state: int, f_e: tuple[float, float, float], force_source: int,
                  p_tip: tuple[float, float, float], q: tuple[float, ...],
                  u: tuple[float, ...], echo_t: float) -> Feedback:
    """``Feedback(state, f_e, force_source, p_tip, q, u, echo_t)``, made as ``_new``
    above (the machine station's 100 Hz frame: 0.5 us against 1.6 us through
    ``__init__``); every field given, none converted."""
    fb: Feedback = _new(Feedback)
    fb.__dict__.update(state=state, f_e=f_e, force_source=force_source, p_tip=p_tip, q=q, u=u,
                       echo_t=echo_t)
    return fb


def encode_payload(msg: Message) -> tuple[int, bytes]:
    """(type, payload bytes) of a message (the frame's body before sealing)."""
    if isinstance(msg, Command):
        flags = ((F_ENABLE if msg.enable else 0) | (F_ESTOP if msg.estop else 0)
                 | (F_RESET if msg.reset else 0) | (F_POSITION if msg.position else 0)
                 | (F_TARE if msg.tare else 0))
        return T_COMMAND, Command._fmt.pack(flags, *msg.v, *msg.handle)
    if isinstance(msg, Feedback):
        q, u = msg.q, msg.u
        n, k = len(q), len(u)
        if n > MAX_AXES or k > MAX_AXES:
            raise ValueError(f"at most {MAX_AXES} joints/valves, got {n}/{k}")
        if len(msg.f_e) != 3 or len(msg.p_tip) != 3:  # one struct: a short one would shift
            raise ValueError(f"f_e and p_tip are 3 values each, got {msg.f_e}, {msg.p_tip}")
        return T_FEEDBACK, _fb_payload(n, k).pack(msg.state, msg.force_source, *msg.f_e,
                                                  *msg.p_tip, n, k, msg.echo_t, *q, *u)
    if isinstance(msg, Heartbeat):
        return T_HEARTBEAT, struct.pack("<BB", msg.role, msg.state)
    if isinstance(msg, HelloAck):
        name = msg.machine.encode()[:64]
        return T_HELLO_ACK, (struct.pack("<BBd", len(name), msg.n_joints, msg.control_hz)
                             + name + _bytes_field(msg.nonce_o) + _bytes_field(msg.nonce_m))
    if isinstance(msg, Hello):
        name = msg.name.encode()[:64]
        return T_HELLO, struct.pack("<B", len(name)) + name + _bytes_field(msg.nonce)
    raise TypeError(f"not a message: {msg!r}")


def encode(msg: Message, *, session: int, seq: int, t: float, counter: int) -> bytes:
    """Encode one frame.

    Parameters
    ----------
    msg : Message
    session : int
        Session id, 0..2^32-1.
    seq : int
        Sequence number, 0..2^32-1.
    t : float
        Send time, s.
    counter : int
        Rolling counter, taken modulo 256.
    """
    kind, payload = encode_payload(msg)
    head = HEADER.pack(MAGIC, VERSION, kind, session & 0xFFFFFFFF, seq & 0xFFFFFFFF,
                       float(t), counter & 0xFF, len(payload))
    body = head + payload
    return body + CRC.pack(zlib.crc32(body))


def _bytes_field(b: bytes) -> bytes:
    if len(b) > 32:
        raise ValueError(f"a nonce is at most 32 bytes, got {len(b)}")
    return struct.pack("<B", len(b)) + b


def _take_bytes(p: bytes, at: int) -> tuple[bytes, int]:
    """A length-prefixed field of ``p`` at ``at``: (bytes, next offset)."""
    if at >= len(p):
        raise ProtocolError("bad_length", "field missing")
    n = p[at]
    if n > 32 or at + 1 + n > len(p):
        raise ProtocolError("bad_length", f"field of {n} bytes")
    return bytes(p[at + 1: at + 1 + n]), at + 1 + n


def decode_payload(kind: int, p: bytes) -> Message:
    """The message of a frame's (opened) payload; ProtocolError for a malformed one."""
    try:
        if kind == T_COMMAND:
            if len(p) != Command._fmt.size:
                raise ProtocolError("bad_length", f"command payload {len(p)} bytes")
            flags, v0, v1, v2, h0, h1, h2 = Command._fmt.unpack(p)
            return make_command((v0, v1, v2), (h0, h1, h2), bool(flags & F_ENABLE),
                                bool(flags & F_ESTOP), bool(flags & F_RESET),
                                bool(flags & F_POSITION), bool(flags & F_TARE))
        if kind == T_FEEDBACK:
            if len(p) < _FB_HEAD.size:
                _FB_HEAD.unpack_from(p)  # raises the short payload's struct.error
            n, k = p[_FB_N_AT], p[_FB_N_AT + 1]  # the header's joint and valve counts
            if n > MAX_AXES or k > MAX_AXES or len(p) != _FB_HEAD.size + 8 * (n + k):
                raise ProtocolError("bad_length", f"feedback payload {len(p)} bytes")
            h = _fb_payload(n, k).unpack(p)  # header and arrays in one call
            return make_feedback(h[0], (h[2], h[3], h[4]), h[1], (h[5], h[6], h[7]),
                                 h[11:11 + n], h[11 + n:], h[10])
        if kind == T_HEARTBEAT:
            if len(p) != 2:
                raise ProtocolError("bad_length", f"heartbeat payload {len(p)} bytes")
            role, state = struct.unpack("<BB", p)
            return Heartbeat(role, state)
        if kind == T_HELLO_ACK:
            ln, nj, hz = struct.unpack_from("<BBd", p)
            name = p[10: 10 + ln].decode()
            nonce_o, at = _take_bytes(p, 10 + ln)
            nonce_m, at = _take_bytes(p, at)
            if at != len(p) or len(name.encode()) != ln:
                raise ProtocolError("bad_length", f"hello-ack payload {len(p)} bytes")
            return HelloAck(name, nj, hz, nonce_o, nonce_m)
        if kind == T_HELLO:
            (ln,) = struct.unpack_from("<B", p)
            name = p[1: 1 + ln].decode()
            nonce, at = _take_bytes(p, 1 + ln)
            if at != len(p) or len(name.encode()) != ln:
                raise ProtocolError("bad_length", f"hello payload {len(p)} bytes")
            return Hello(name, nonce)
    except (struct.error, UnicodeDecodeError) as exc:
        raise ProtocolError("bad_payload", str(exc)) from None
    raise ProtocolError("bad_type", f"type {kind}")


def read_header(raw: bytes, trailer: int) -> tuple[bytes, int, int, int, int, float, int, int]:
    """The header fields of a datagram of at least ``HEADER.size + trailer`` and at most
    :data:`MAX_FRAME` bytes with the magic; ProtocolError (``too_short``, ``too_long``,
    ``bad_magic``) otherwise."""
    if len(raw) < HEADER.size + trailer:
        raise ProtocolError("too_short", f"{len(raw)} bytes")
    if len(raw) > MAX_FRAME:
        raise ProtocolError("too_long", f"{len(raw)} bytes")
    fields = HEADER.unpack_from(raw)
    if fields[0] != MAGIC:
        raise ProtocolError("bad_magic", repr(fields[0]))
    return fields


def decode(raw: bytes) -> Frame:
    """Decode and check one frame.

    Raises
    ------
    ProtocolError
        With ``reason`` one of ``too_short``, ``too_long``, ``bad_magic``,
        ``bad_version``, ``bad_length``, ``bad_crc``, ``bad_type``, ``bad_payload``.
    """
    magic, version, kind, session, seq, t, counter, ln = read_header(raw, CRC.size)
    if len(raw) != HEADER.size + ln + CRC.size:
        raise ProtocolError("bad_length", f"{len(raw)} bytes for payload {ln}")
    (crc,) = CRC.unpack_from(raw, HEADER.size + ln)
    if crc != zlib.crc32(raw[: HEADER.size + ln]):
        raise ProtocolError("bad_crc")
    if version != VERSION:
        raise ProtocolError("bad_version", f"version {version}, this build speaks {VERSION}")
    msg = decode_payload(kind, raw[HEADER.size: HEADER.size + ln])
    return make_frame(kind, session, seq, t, counter, msg)


def message_table() -> list[tuple[str, str, str]]:
    """(field, type, meaning) rows of the header, for the docs."""
    return [
        ("magic", "2 bytes", '"HH"'),
        ("version", "uint8", f"protocol version ({VERSION})"),
        ("type", "uint8", "1 hello, 2 hello-ack, 3 command, 4 feedback, 5 heartbeat"),
        ("session", "uint32", "session id chosen by the operator station"),
        ("seq", "uint32", "sender's frame sequence number"),
        ("t", "float64", "send time, s (sender's monotonic clock)"),
        ("counter", "uint8", "rolling alive counter of the sender's control task"),
        ("length", "uint16", "payload length, bytes"),
        ("payload", "length bytes", "per type"),
        ("crc", "uint32", "CRC-32 of all preceding bytes"),
    ]
