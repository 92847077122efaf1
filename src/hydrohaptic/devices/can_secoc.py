"""Secured CAN frames in the manner of AUTOSAR SecOC: a truncated MAC and a freshness value.

Every frame of the machine bus (the DBC ``hydrohaptic_machine.dbc``) is a CAN FD frame of
24 bytes::

    bytes 0-7    authentic PDU: the DBC's signals (valve commands, joint angles, pressures,
                 ECU status); unused bits zero
    bytes 8-15   FRESHNESS: uint64 little-endian, the sender's counter of this data id
                 (+1 per frame, first frame 1)
    bytes 16-23  MAC: the first 8 bytes of HMAC-SHA256(K_bus, id || bytes 0-15),
                 id = the arbitration id as uint32 little-endian

Bus key
    ``K_bus = HKDF-SHA256(K, salt=run nonce, info="hydrohaptic can bus v1")`` from the
    station secret ``K`` (``--key``, :func:`hydrohaptic.runtime.secure.read_key`): its own
    info string, so no key of the network link is ever used on the bus and back. The run
    nonce (16 random bytes) is chosen by the controller when it opens the bus and handed to
    the ECU it starts; frames of an earlier run never authenticate in a later one, though
    every counter starts again at 1.

Receiver
    A frame is accepted only with a known standard id, 24 bytes, the MAC of the bus key
    (compared in constant time) and a freshness value ``f`` with
    ``last < f <= last + FRESHNESS_WINDOW`` for its id; only then does ``last`` move. A
    replayed or reordered genuine frame fails ``f > last`` (``stale_freshness``). A frame
    that fails changes nothing and raises :class:`CanFrameError` naming the reason.

Example
-------
>>> key = bytes(32)
>>> tx, rx = CanCodec(key, session=b"run"), CanCodec(key, session=b"run")
>>> fid, data = tx.encode("VALVE_CMD_A", {f"VALVE_{i}": 0.0 for i in range(4)})
>>> len(data), rx.decode(fid, data)[0]
(24, 'VALVE_CMD_A')
>>> rx.decode(fid, data)  # doctest: +IGNORE_EXCEPTION_DETAIL
Traceback (most recent call last):
...
hydrohaptic.devices.can_secoc.CanFrameError: stale_freshness
"""

from __future__ import annotations

import hmac
import struct
from importlib import resources
from typing import Any

DBC_NAME = "hydrohaptic_machine.dbc"
#: Bytes of a frame: PDU, freshness, MAC.
PDU_BYTES, FRESHNESS_BYTES, MAC_BYTES = 8, 8, 8
FRAME_BYTES = PDU_BYTES + FRESHNESS_BYTES + MAC_BYTES
#: A receiver accepts a freshness value at most this far ahead of the last accepted one
#: (frames lost on the way: 65536 frames of one id are 11 min at 100 Hz).
FRESHNESS_WINDOW = 1 << 16
#: HKDF info string of the bus key.
BUS_INFO = b"hydrohaptic can bus v1"
#: Bytes of the run nonce.
SESSION_BYTES = 16
_ID = struct.Struct("<I")
_SIGNALS_NOT_IN_PDU = ("FRESHNESS", "MAC")


def bus_key(secret: bytes, session: bytes = b"") -> bytes:
    """``HKDF-SHA256(secret, salt=session, info=BUS_INFO)``, 32 bytes."""
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.kdf.hkdf import HKDF

    if len(secret) < 16:
        raise ValueError(f"a bus needs a secret of at least 16 bytes, got {len(secret)}")
    return HKDF(algorithm=hashes.SHA256(), length=32, salt=session or None,
                info=BUS_INFO).derive(secret)


def load_dbc() -> Any:
    """The package's DBC as a cantools database."""
    import cantools

    text = resources.files("hydrohaptic.devices").joinpath(DBC_NAME).read_text()
    return cantools.database.load_string(text, database_format="dbc")


class CanFrameError(ValueError):
    """A CAN frame failed a check; ``reason`` names which."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


class CanCodec:
    """Encode/decode the DBC's frames with freshness value and MAC.

    Parameters
    ----------
    key : bytes
        The station secret; the codec keeps only the derived bus key.
    session : bytes
        The run nonce (HKDF salt); both ends of a bus use the same.
    db : cantools database, optional

    Each instance keeps its own transmit counters and last accepted freshness per id.
    """

    def __init__(self, key: bytes, session: bytes = b"", db: Any | None = None) -> None:
        self.db = load_dbc() if db is None else db
        self._by_id = {m.frame_id: m for m in self.db.messages}
        self._key = bus_key(key, session)
        self._tx: dict[int, int] = {}
        self._rx: dict[int, int] = {}

    def mac(self, frame_id: int, body: bytes | bytearray) -> bytes:
        """The truncated MAC of a frame id and its PDU and freshness (bytes 0-15)."""
        return hmac.digest(self._key, _ID.pack(frame_id) + bytes(body[:PDU_BYTES
                                                                       + FRESHNESS_BYTES]),
                           "sha256")[:MAC_BYTES]

    def encode(self, name: str, values: dict[str, float]) -> tuple[int, bytes]:
        """(frame id, 24 data bytes) with the next freshness value and the MAC."""
        m = self.db.get_message_by_name(name)
        fv = self._tx.get(m.frame_id, 0) + 1
        self._tx[m.frame_id] = fv
        data = bytearray(m.encode({**values, "FRESHNESS": 0, "MAC": 0}, strict=True))
        data[PDU_BYTES:PDU_BYTES + FRESHNESS_BYTES] = fv.to_bytes(FRESHNESS_BYTES, "little")
        data[PDU_BYTES + FRESHNESS_BYTES:] = self.mac(m.frame_id, data)
        return m.frame_id, bytes(data)

    def last_freshness(self, frame_id: int) -> int:
        """The last accepted freshness value of ``frame_id`` (0: none yet)."""
        return self._rx.get(frame_id, 0)

    def decode(self, frame_id: int, data: bytes | bytearray,
               is_extended: bool = False) -> tuple[str, dict[str, float]]:
        """Check and decode one frame; the freshness of its id moves only when it passes.

        Raises
        ------
        CanFrameError
            ``unknown_id``, ``bad_dlc``, ``bad_mac``, ``stale_freshness`` (replayed,
            reordered), ``freshness_ahead`` (beyond the window) or ``bad_payload``.
        """
        m = None if is_extended else self._by_id.get(frame_id)
        if m is None:
            raise CanFrameError("unknown_id", hex(frame_id))
        if len(data) != FRAME_BYTES:
            raise CanFrameError("bad_dlc", f"{m.name}: {len(data)} bytes")
        if not hmac.compare_digest(bytes(data[PDU_BYTES + FRESHNESS_BYTES:]),
                                   self.mac(frame_id, data)):
            raise CanFrameError("bad_mac", m.name)
        fv = int.from_bytes(data[PDU_BYTES:PDU_BYTES + FRESHNESS_BYTES], "little")
        last = self._rx.get(frame_id, 0)
        if fv <= last:
            raise CanFrameError("stale_freshness", f"{m.name}: {fv} <= {last}")
        if fv - last > FRESHNESS_WINDOW:
            raise CanFrameError("freshness_ahead", f"{m.name}: {fv} - {last}")
        try:
            values = m.decode(bytes(data), decode_choices=False, scaling=True)
        except Exception as exc:  # cantools raises several types
            raise CanFrameError("bad_payload", f"{m.name}: {exc}") from None
        self._rx[frame_id] = fv
        return m.name, {k: float(v) for k, v in values.items()
                        if k not in _SIGNALS_NOT_IN_PDU}
