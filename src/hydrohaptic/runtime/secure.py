"""The authenticated link: a shared secret, a handshake with fresh nonces, sealed frames.

Only a holder of the station's secret (``hydrohaptic keygen``) can pair with the machine
or send it a frame that is accepted.

Keys
    A 32-byte secret ``K``, shared by the operator and machine stations
    (:func:`write_key`, :func:`read_key`: a hex line in a file of mode 0600).

Handshake (two frames)
    The operator sends ``Hello`` with a fresh 16-byte nonce ``N_o``; the machine answers
    ``HelloAck`` with ``N_o`` echoed and its own fresh ``N_m``. Both are sealed with the
    *pairing key* ``K_p = HKDF-SHA256(K, info="hydrohaptic pairing v2")`` under a random
    96-bit AEAD nonce carried in the frame: only a key holder can make either. Both ends
    then derive the *session keys* of each direction,
    ``K_om, K_mo = HKDF-SHA256(K, salt=N_o || N_m, info="hydrohaptic session v2 o->m" /
    "m->o")``: fresh for every pairing, so frames of an old session never open in a new
    one. The operator accepts only the answer to its own ``N_o``.

    A hello proves nothing about its sender: it can be a copy (sniffed in this run, or in
    an earlier run of the machine station, whose memory a restart clears). So the machine
    answers it with an *offer* (:meth:`SecureChannel.offer`: one ``N_m`` per ``N_o``, the
    same answer to every copy, at most :data:`MAX_OFFERS` kept), and a pairing is
    confirmed only by a session frame that opens under an offer's keys, from whichever
    address it comes (:attr:`SecureChannel.confirmed`): only the holder of ``K`` that
    sent ``N_o`` can make one. Only then is ``N_o`` spent (:meth:`SecureChannel.spend`:
    the machine remembers every ``N_o`` it has paired with, and a hello replayed
    afterwards pairs nothing); the gate that uses this is
    :class:`~hydrohaptic.runtime.safety.MachineSafety`.

Frames
    Every later frame is sealed with ChaCha20-Poly1305 under the session key of its
    direction, the header as associated data, the nonce made of the direction and the
    frame's sequence number (a sender never repeats one). The receiver drops a frame
    that does not authenticate (``bad_auth``) or that it has seen (a 64-frame sliding
    window, ``replayed``) *before* any other state is touched: no sequence number, clock
    offset, counter or pairing moves for a frame that is not genuine.

Without a key (:class:`SecureChannel` with ``key=None``) frames carry the CRC-32 of
protocol version 1 and nothing is authenticated; the stations allow that only on
loopback (``--insecure``).

Example
-------
>>> from hydrohaptic.runtime.protocol import Command, Hello, HelloAck
>>> key = generate_key()
>>> op, mach = SecureChannel(key, "operator"), SecureChannel(key, "machine")
>>> hello = mach.open(op.seal(Hello("operator", op.start_pairing()), session=7, seq=1,
...                           t=0.0, counter=0))
>>> ack = mach.pair(hello.msg.nonce)
>>> back = op.open(mach.seal(HelloAck("excavator-20t", 4, 100.0, hello.msg.nonce, ack),
...                          session=7, seq=1, t=0.0, counter=0))
>>> op.finish_pairing(back.msg)
>>> mach.open(op.seal(Command(enable=True), session=7, seq=2, t=0.01, counter=1)).msg.enable
True
>>> SecureChannel(generate_key(), "machine").open(op.seal(Command(), session=7, seq=3,
...     t=0.02, counter=2))  # doctest: +IGNORE_EXCEPTION_DETAIL
Traceback (most recent call last):
...
hydrohaptic.runtime.protocol.ProtocolError: bad_auth
"""

from __future__ import annotations

import binascii
import os
import secrets
import stat
import struct
from pathlib import Path
from typing import Any

from hydrohaptic.runtime.protocol import (
    HEADER,
    MAGIC,
    T_HELLO,
    T_HELLO_ACK,
    VERSION,
    Frame,
    HelloAck,
    Message,
    ProtocolError,
    decode,
    decode_payload,
    encode,
    encode_payload,
    make_frame,
    read_header,
)

#: Bytes of a station secret.
KEY_BYTES = 32
#: Bytes of the handshake nonces N_o, N_m.
NONCE_BYTES = 16
#: Protocol version of sealed frames (version 1: CRC-32, unauthenticated).
SEALED_VERSION = 2
#: Bytes of the AEAD tag.
TAG_BYTES = 16
#: Frames of the replay window.
REPLAY_WINDOW = 64
#: Offers (hellos answered, not yet confirmed by a session frame) the machine keeps; the
#: oldest goes first.
MAX_OFFERS = 16

_ROLES = ("operator", "machine")
_AEAD_NONCE = struct.Struct("<B3xQ")  # direction, sequence number
_HEAD_BYTES = HEADER.size


class KeyFileError(ValueError):
    """A key file that cannot be used (missing, malformed, readable by others)."""


def generate_key() -> bytes:
    """A new random station secret (``secrets.token_bytes``), 32 bytes."""
    return secrets.token_bytes(KEY_BYTES)


def write_key(path: str | Path, key: bytes | None = None, *, force: bool = False) -> Path:
    """Write ``key`` (default a new one) to ``path`` as one hex line, mode 0600.

    Raises
    ------
    FileExistsError
        When ``path`` exists and ``force`` is not set (a key is never overwritten by
        accident).
    """
    p = Path(path)
    k = generate_key() if key is None else key
    if len(k) != KEY_BYTES:
        raise ValueError(f"a station key is {KEY_BYTES} bytes, got {len(k)}")
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if force else os.O_EXCL)
    fd = os.open(p, flags, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, (k.hex() + "\n").encode())
    finally:
        os.close(fd)
    return p


def read_key(path: str | Path) -> bytes:
    """The station secret in ``path`` (written by :func:`write_key`).

    Raises
    ------
    KeyFileError
        Naming the file: missing, readable or writable by group or others (the secret
        would not be one), not 64 hex digits.
    """
    p = Path(path)
    try:
        mode = p.stat().st_mode
        text = p.read_text(encoding="ascii").strip()
    except FileNotFoundError:
        raise KeyFileError(f"{p}: no such key file (make one with 'hydrohaptic keygen')") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise KeyFileError(f"{p}: cannot read the key file ({exc})") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise KeyFileError(f"{p}: the key file is open to other users (mode "
                        f"{stat.S_IMODE(mode):04o}); chmod 600 it")
    try:
        key = binascii.unhexlify(text)
    except binascii.Error:
        raise KeyFileError(f"{p}: not a key file ({KEY_BYTES * 2} hex digits expected)") from None
    if len(key) != KEY_BYTES:
        raise KeyFileError(f"{p}: a key is {KEY_BYTES * 2} hex digits, got {len(text)}")
    return key


def _hkdf(key: bytes, info: bytes, salt: bytes | None, length: int = KEY_BYTES) -> bytes:
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.kdf.hkdf import HKDF

    return HKDF(algorithm=hashes.SHA256(), length=length, salt=salt, info=info).derive(key)


class ReplayWindow:
    """Sliding window of the sequence numbers accepted (RFC 4303's, 64 frames).

    Example
    -------
    >>> w = ReplayWindow()
    >>> [w.check_and_accept(s) for s in (5, 3, 5, 70, 5, 6)]
    [True, True, False, True, False, False]
    """

    def __init__(self, size: int = REPLAY_WINDOW) -> None:
        self.size = size
        self.top = -1
        self.bits = 0

    def seen(self, seq: int) -> bool:
        """Whether ``seq`` was accepted before or is older than the window."""
        if seq > self.top:
            return False
        d = self.top - seq
        return d >= self.size or bool(self.bits >> d & 1)

    def accept(self, seq: int) -> None:
        """Record ``seq`` (call only for a frame that authenticated)."""
        if seq > self.top:
            shift = seq - self.top
            self.bits = 1 if shift >= self.size else (
                ((self.bits << shift) | 1) & ((1 << self.size) - 1))
            self.top = seq
        else:
            self.bits |= 1 << (self.top - seq)

    def check_and_accept(self, seq: int) -> bool:
        """:meth:`seen` then :meth:`accept`; True for a fresh ``seq``."""
        if self.seen(seq):
            return False
        self.accept(seq)
        return True


class SecureChannel:
    """One station's end of the authenticated link (see the module docstring).

    Parameters
    ----------
    key : bytes or None
        The 32-byte station secret; None: unauthenticated frames (CRC-32), loopback only.
    role : {"operator", "machine"}
    """

    def __init__(self, key: bytes | None, role: str) -> None:
        if role not in _ROLES:
            raise ValueError(f"role must be one of {_ROLES}, got {role!r}")
        if key is not None and len(key) != KEY_BYTES:
            raise ValueError(f"a station key is {KEY_BYTES} bytes, got {len(key)}")
        self.role = role
        self.authenticated = key is not None
        self._key = key
        self._pairing: Any = None
        self._send: Any = None
        self._recv: Any = None
        self._tx_dir = 0 if role == "operator" else 1
        self.window = ReplayWindow()
        self.nonce_o = b""
        self.nonce_m = b""
        self._seen_nonces: set[bytes] = set()
        #: Machine: hellos answered and not yet confirmed, by ``N_o``: (``N_m``, session
        #: id, send key, receive key, the caller's data).
        self._offers: dict[bytes, tuple[bytes, int, Any, Any, Any]] = {}
        #: Machine: the ``N_o`` of the offer whose keys opened the last frame
        #: (:meth:`open`), else None; the caller pairs with :meth:`promote`.
        self.confirmed: bytes | None = None
        self._invalid_tag: Any = None
        if key is not None:
            from cryptography.exceptions import InvalidTag
            from cryptography.hazmat.primitives.ciphers.aead import ChaCha20Poly1305

            self._invalid_tag = InvalidTag  # looked up once, not on every frame
            self._aead = ChaCha20Poly1305
            self._pairing = ChaCha20Poly1305(_hkdf(key, b"hydrohaptic pairing v2", None))

    @property
    def session_ready(self) -> bool:
        """Session keys are in place (after the handshake; always for no key)."""
        return not self.authenticated or self._send is not None

    # ------------------------------------------------------------------ handshake

    def start_pairing(self) -> bytes:
        """Operator: a fresh ``N_o`` for a ``Hello`` (b"" without a key)."""
        self.nonce_o = secrets.token_bytes(NONCE_BYTES) if self.authenticated else b""
        self._send = self._recv = None
        return self.nonce_o

    def pair(self, nonce_o: bytes) -> bytes:
        """Machine: pair with the operator's ``N_o`` (a ``Hello`` that authenticated):
        a fresh ``N_m`` and the session keys. Raises ProtocolError ``replayed`` for an
        ``N_o`` already paired with (a replayed hello), ``bad_pairing`` for a malformed
        one."""
        if not self.authenticated:
            return b""
        self._check_hello_nonce(nonce_o)
        self._seen_nonces.add(nonce_o)
        self._offers.pop(nonce_o, None)
        self.nonce_o, self.nonce_m = nonce_o, secrets.token_bytes(NONCE_BYTES)
        self._derive()
        return self.nonce_m

    def _check_hello_nonce(self, nonce_o: bytes) -> None:
        """Machine: raise ProtocolError ``bad_pairing`` for a malformed ``N_o``, ``replayed``
        for one already paired with."""
        if len(nonce_o) != NONCE_BYTES:
            raise ProtocolError("bad_pairing", f"nonce of {len(nonce_o)} bytes")
        if nonce_o in self._seen_nonces:
            raise ProtocolError("replayed", "hello nonce seen before")

    def offer(self, nonce_o: bytes, session: int, data: Any = None) -> bytes:
        """Machine: answer a ``Hello`` that authenticated, without spending its ``N_o``:
        the ``N_m`` of ``N_o`` (the same for every copy of that hello), its session keys
        kept for ``session`` until a session frame opens under them (:attr:`confirmed`)
        or :data:`MAX_OFFERS` newer offers push it out. ``data`` comes back from
        :meth:`offer_data`. b"" without a key.

        Raises
        ------
        ProtocolError
            ``replayed`` for an ``N_o`` already paired with (:meth:`spend`), ``bad_pairing``
            for a malformed one.
        """
        if not self.authenticated:
            return b""
        self._check_hello_nonce(nonce_o)
        got = self._offers.get(nonce_o)
        if got is not None:
            return got[0]
        nonce_m = secrets.token_bytes(NONCE_BYTES)
        send, recv = self._session_keys(nonce_o, nonce_m)
        self._offers[nonce_o] = (nonce_m, session & 0xFFFFFFFF, send, recv, data)
        while len(self._offers) > MAX_OFFERS:
            del self._offers[next(iter(self._offers))]
        return nonce_m

    def offer_data(self, nonce_o: bytes) -> Any:
        """The ``data`` given to :meth:`offer` for ``N_o`` (None when there is none)."""
        got = self._offers.get(nonce_o)
        return None if got is None else got[4]

    def install(self, nonce_o: bytes) -> None:
        """Machine: the keys of the offer of ``N_o`` become the session's (a fresh replay
        window); the offer stays (for another copy of its hello) and ``N_o`` unspent."""
        nonce_m, _, send, recv, _ = self._offers[nonce_o]
        self.nonce_o, self.nonce_m = nonce_o, nonce_m
        self._send, self._recv = send, recv
        self.window = ReplayWindow()
        self._installed = nonce_o

    def spend(self) -> None:
        """Machine: the session's keys are confirmed (a session frame opened under them):
        its ``N_o`` is spent (a later copy of its hello is ``replayed``), every offer
        dropped."""
        if self.nonce_o:
            self._seen_nonces.add(self.nonce_o)
        self._offers.clear()
        self._installed = None

    def promote(self, nonce_o: bytes) -> None:
        """Machine: pair with the offer of ``N_o`` (:attr:`confirmed` after :meth:`open`):
        :meth:`install`, the frame that confirmed it counted as received, :meth:`spend`."""
        self.install(nonce_o)
        if self._confirmed_seq is not None:
            self.window.accept(self._confirmed_seq)
        self.spend()
        self.confirmed = None

    _confirmed_seq: int | None = None
    _installed: bytes | None = None

    def finish_pairing(self, ack: HelloAck) -> None:
        """Operator: the machine's answer; raises ProtocolError ``bad_pairing`` unless it
        echoes this station's ``N_o``."""
        if not self.authenticated:
            return
        if not self.nonce_o or ack.nonce_o != self.nonce_o or len(ack.nonce_m) != NONCE_BYTES:
            raise ProtocolError("bad_pairing", "the answer is not to this station's hello")
        self.nonce_m = ack.nonce_m
        self._derive()

    def _session_keys(self, nonce_o: bytes, nonce_m: bytes) -> tuple[Any, Any]:
        """(send, receive) AEADs of the session of ``N_o``, ``N_m`` for this role."""
        assert self._key is not None
        salt = nonce_o + nonce_m
        k_om = _hkdf(self._key, b"hydrohaptic session v2 o->m", salt)
        k_mo = _hkdf(self._key, b"hydrohaptic session v2 m->o", salt)
        tx, rx = (k_om, k_mo) if self.role == "operator" else (k_mo, k_om)
        return self._aead(tx), self._aead(rx)

    def _derive(self) -> None:
        self._send, self._recv = self._session_keys(self.nonce_o, self.nonce_m)
        self.window = ReplayWindow()

    # ------------------------------------------------------------------ frames

    def seal(self, msg: Message, *, session: int, seq: int, t: float, counter: int) -> bytes:
        """One frame: sealed (key) or with its CRC-32 (no key).

        Raises
        ------
        ProtocolError
            ``no_session``: a frame other than a hello or its answer before the handshake;
            ``seq_exhausted``: a session frame with ``seq`` outside 0..2^32-1 (its AEAD
            nonce would repeat one of the session's).
        """
        if not self.authenticated:
            return encode(msg, session=session, seq=seq, t=t, counter=counter)
        kind, payload = encode_payload(msg)
        if kind == T_HELLO or kind == T_HELLO_ACK:  # pairing key, random nonce in the frame
            seq &= 0xFFFFFFFF
            extra = secrets.token_bytes(12)
            head = HEADER.pack(MAGIC, SEALED_VERSION, kind, session & 0xFFFFFFFF, seq,
                               float(t), counter & 0xFF, 12 + len(payload) + TAG_BYTES)
            return head + extra + self._pairing.encrypt(extra, payload, head)
        aead = self._send
        if aead is None:
            raise ProtocolError("no_session", "no session keys yet: pair first")
        if not 0 <= seq <= 0xFFFFFFFF:  # the AEAD nonce: never the same twice in a session
            raise ProtocolError("seq_exhausted", f"seq {seq} beyond 32 bits: pair again")
        head = HEADER.pack(MAGIC, SEALED_VERSION, kind, session & 0xFFFFFFFF, seq,
                           float(t), counter & 0xFF, len(payload) + TAG_BYTES)
        return head + aead.encrypt(_AEAD_NONCE.pack(self._tx_dir, seq), payload, head)

    def open(self, raw: bytes) -> Frame:
        """Check and open one frame; nothing of this channel changes unless it is genuine
        and fresh.

        Raises
        ------
        ProtocolError
            The reasons of :func:`~hydrohaptic.runtime.protocol.decode`, and
            ``not_authenticated`` (an unsealed frame to a keyed station), ``bad_auth``
            (does not open under the key), ``no_session`` (a session frame before the
            handshake), ``replayed`` (seen before).
        """
        if not self.authenticated:
            return decode(raw)
        self.confirmed = None
        _, version, kind, session, seq, t, counter, ln = read_header(raw, 0)
        if version == VERSION:
            raise ProtocolError("not_authenticated", "an unsealed frame to a keyed station")
        if version != SEALED_VERSION:
            raise ProtocolError("bad_version", f"version {version}")
        n = len(raw)
        if n < _HEAD_BYTES + TAG_BYTES:
            raise ProtocolError("too_short", f"{n} bytes")
        if n != _HEAD_BYTES + ln:
            raise ProtocolError("bad_length", f"{n} bytes for payload {ln}")
        head, body = raw[:_HEAD_BYTES], raw[_HEAD_BYTES:]
        if kind == T_HELLO or kind == T_HELLO_ACK:
            if len(body) < 12 + TAG_BYTES:
                raise ProtocolError("bad_length", f"pairing payload {len(body)} bytes")
            assert self._pairing is not None
            try:
                payload = self._pairing.decrypt(body[:12], body[12:], head)
            except self._invalid_tag:
                raise ProtocolError("bad_auth", "pairing frame") from None
        else:
            recv, window = self._recv, self.window
            nonce = _AEAD_NONCE.pack(1 - self._tx_dir, seq)
            if recv is None:
                err = ProtocolError("no_session", "a session frame before the handshake")
            elif window.seen(seq):
                err = ProtocolError("replayed", f"seq {seq}")
            else:
                try:
                    payload = recv.decrypt(nonce, body, head)
                except self._invalid_tag:
                    err = ProtocolError("bad_auth", f"seq {seq}")
                else:
                    window.accept(seq)
                    return make_frame(kind, session, seq, t, counter,
                                      decode_payload(kind, payload))
            # not the session's: the first frame of an offer's session (a new pairing)?
            for nonce_o, (_, o_session, _, o_recv, _) in self._offers.items():
                if o_session != session or nonce_o == self._installed:
                    continue
                try:
                    payload = o_recv.decrypt(nonce, body, head)
                except self._invalid_tag:
                    continue
                msg = decode_payload(kind, payload)
                self.confirmed, self._confirmed_seq = nonce_o, seq
                return make_frame(kind, session, seq, t, counter, msg)
            raise err
        return make_frame(kind, session, seq, t, counter, decode_payload(kind, payload))
