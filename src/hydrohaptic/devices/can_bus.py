"""The machine over CAN: python-can for the bus, cantools for the frames (a DBC file).

The DBC shipped with the package (``hydrohaptic_machine.dbc``) describes the bus:

* ``VALVE_CMD_A/B`` (0x100/0x101, controller -> ECU): valve commands 0-3 / 4-7, -1..1;
* ``JOINTS_A/B`` (0x200/0x201): joint angles, rad; ``P_HEAD_A/B`` (0x210/0x211) and
  ``P_ROD_A/B`` (0x220/0x221): chamber pressures, Pa; ``ECU_STATUS`` (0x300).

Every frame carries a 4-bit rolling ``COUNTER`` and a ``CHECKSUM``: CRC-8 SAE J1850
(polynomial 0x1D, init 0xFF, final XOR 0xFF) over bytes 0-6 and the low byte of the frame
id. Receivers reject a frame with an unknown id, wrong length, bad checksum, or a counter
that did not advance (frozen) or jumped by more than ``COUNTER_MAX_STEP``.

:class:`CanMachine` is the station's :class:`~hydrohaptic.devices.base.MachineDevice`.
:class:`SimulatedEcu` is the machine end on python-can's virtual bus: it steps a
:class:`~hydrohaptic.sim.Plant`, takes valve frames, puts its valves neutral when no valid
valve frame came for ``watchdog`` s, and sends the sensor frames.

Example
-------
>>> import can
>>> ecu = SimulatedEcu("excavator-20t", can.Bus(interface="virtual", channel="doc"))
>>> dev = CanMachine("excavator-20t", bus=can.Bus(interface="virtual", channel="doc"),
...                  clock=lambda: ecu.plant.time)
>>> dev.open()
>>> for _ in range(20):
...     dev.write_valves(np.zeros(4)); ecu.step()
>>> r = dev.read(); r.fresh, r.q.shape
(True, (4,))
>>> dev.close(); ecu.close()
"""

from __future__ import annotations

import time
from collections.abc import Callable
from importlib import resources
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hydrohaptic.devices.base import DeviceError, MachineDevice, MachineReading, register_device

DBC_NAME = "hydrohaptic_machine.dbc"
COUNTER_MAX_STEP = 3
MAX_CHANNELS = 8
SENSOR_GROUPS = (("JOINTS", "Q_"), ("P_HEAD", "PH_"), ("P_ROD", "PR_"))


def _crc8_table() -> list[int]:
    table = []
    for byte in range(256):
        c = byte
        for _ in range(8):
            c = ((c << 1) ^ 0x1D) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        table.append(c)
    return table


_CRC8 = _crc8_table()


def crc8_j1850(data: bytes | bytearray, init: int = 0xFF) -> int:
    """CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xorout 0xFF).

    >>> hex(crc8_j1850(b"123456789"))
    '0x4b'
    """
    c = init
    for b in data:
        c = _CRC8[c ^ b]
    return c ^ 0xFF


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
    """Encode/decode the DBC's frames with rolling counter and checksum.

    Each instance keeps its own transmit counters and receive-counter history.
    """

    def __init__(self, db: Any | None = None) -> None:
        self.db = load_dbc() if db is None else db
        self._by_id = {m.frame_id: m for m in self.db.messages}
        self._tx: dict[int, int] = {}
        self._rx: dict[int, int] = {}

    def checksum(self, frame_id: int, data: bytes | bytearray) -> int:
        """CRC-8 over bytes 0-6 and the id's low byte."""
        return crc8_j1850(bytes(data[:7]) + bytes([frame_id & 0xFF]))

    def encode(self, name: str, values: dict[str, float]) -> tuple[int, bytes]:
        """(frame id, 8 data bytes) with the next counter value and the checksum."""
        m = self.db.get_message_by_name(name)
        c = (self._tx.get(m.frame_id, -1) + 1) & 0x0F
        self._tx[m.frame_id] = c
        data = bytearray(m.encode({**values, "COUNTER": c, "CHECKSUM": 0}, strict=True))
        data[7] = self.checksum(m.frame_id, data)
        return m.frame_id, bytes(data)

    def decode(self, frame_id: int, data: bytes | bytearray,
               is_extended: bool = False) -> tuple[str, dict[str, float]]:
        """Check and decode one frame.

        Raises
        ------
        CanFrameError
            ``unknown_id``, ``bad_dlc``, ``bad_checksum``, ``frozen_counter``,
            ``counter_jump`` or ``bad_payload``.
        """
        m = None if is_extended else self._by_id.get(frame_id)
        if m is None:
            raise CanFrameError("unknown_id", hex(frame_id))
        if len(data) != m.length:
            raise CanFrameError("bad_dlc", f"{m.name}: {len(data)} bytes")
        if data[7] != self.checksum(frame_id, data):
            raise CanFrameError("bad_checksum", m.name)
        c = (data[6] >> 4) & 0x0F
        last = self._rx.get(frame_id)
        if last is not None:
            step = (c - last) & 0x0F
            if step == 0:
                raise CanFrameError("frozen_counter", f"{m.name}: counter {c}")
            if step > COUNTER_MAX_STEP:
                self._rx[frame_id] = c
                raise CanFrameError("counter_jump", f"{m.name}: step {step}")
        self._rx[frame_id] = c
        try:
            values = m.decode(bytes(data), decode_choices=False, scaling=True)
        except Exception as exc:  # cantools raises several types
            raise CanFrameError("bad_payload", f"{m.name}: {exc}") from None
        return m.name, {k: float(v) for k, v in values.items()}


def _open_bus(interface: str, channel: str) -> Any:
    import can

    try:
        return can.Bus(interface=interface, channel=channel)
    except Exception as exc:
        raise DeviceError(f"cannot open CAN bus {interface}:{channel}: {exc}") from None


def _check_counts(n_joints: int, n_valves: int) -> None:
    if n_joints > MAX_CHANNELS or n_valves > MAX_CHANNELS:
        raise DeviceError(f"the DBC carries at most {MAX_CHANNELS} joints and valves, "
                          f"machine has {n_joints} and {n_valves}")


class _FrameReceiver:
    """Rejection counting and checked decoding shared by both ends of the bus."""

    codec: CanCodec
    counts: dict[str, int]
    rejected: int

    def _reject(self, reason: str) -> None:
        self.rejected += 1
        self.counts[reason] = self.counts.get(reason, 0) + 1

    def _decode(self, frame_id: int, data: bytes | bytearray,
                is_extended: bool) -> tuple[str, dict[str, float]] | None:
        """Decoded (message name, signals), or None after counting the rejection."""
        try:
            return self.codec.decode(frame_id, data, is_extended)
        except CanFrameError as exc:
            self._reject(exc.reason)
            return None


@register_device("can")
class CanMachine(_FrameReceiver, MachineDevice):
    """Machine device on a CAN bus.

    Parameters
    ----------
    machine : str
        Machine description name (joint and valve names and counts).
    bus : can.BusABC, optional
        An open bus; default one from ``interface`` and ``channel``.
    interface, channel : str
        python-can interface and channel (default the virtual bus ``hydrohaptic``).
    simulate_ecu : bool
        Start a :class:`SimulatedEcu` on the same virtual channel, stepped by
        :meth:`step` (only with ``interface="virtual"``).
    max_age : float
        Sensor frames older than this make the reading not fresh, s.
    clock : callable
        Time source, s.
    """

    def __init__(self, machine: str = "excavator-20t", bus: Any | None = None,
                 interface: str = "virtual", channel: str = "hydrohaptic",
                 simulate_ecu: bool = False, max_age: float = 0.05,
                 clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__()
        import hydrohaptic as hh

        self.machine = hh.load_machine(machine)
        self.joint_names = tuple(self.machine.joint_names)
        # valve order is joint order (as the plant), one valve per joint
        self.valve_names = self.joint_names
        _check_counts(len(self.joint_names), len(self.valve_names))
        if simulate_ecu and interface != "virtual":
            raise DeviceError("simulate_ecu needs the virtual interface")
        self._bus_args = (interface, channel)
        self.bus = bus
        self.ecu: SimulatedEcu | None = None
        self._simulate_ecu = simulate_ecu
        self.codec = CanCodec()
        self.max_age = max_age
        self.clock = clock
        n, k = len(self.joint_names), len(self.valve_names)
        self._q = np.zeros(n)
        self._ph = np.zeros(k)
        self._pr = np.zeros(k)
        self._u = np.zeros(k)
        self._stamp: dict[str, float] = {}
        self.counts: dict[str, int] = {}
        self.ecu_state = -1
        self.frames_in = 0

    def open(self) -> None:
        """Open the bus (and the simulated ECU)."""
        if self.is_open:
            return
        if self.bus is None:
            self.bus = _open_bus(*self._bus_args)
        if self._simulate_ecu:
            self.ecu = SimulatedEcu(self.machine.name, _open_bus(*self._bus_args))
        super().open()

    def close(self) -> None:
        """Valves neutral, then close."""
        if self.is_open and self.bus is not None:
            self.neutral()
            self.bus.shutdown()
            if self.ecu is not None:
                self.ecu.close()
        super().close()

    def handle_frame(self, frame_id: int, data: bytes | bytearray, is_extended: bool = False
                     ) -> bool:
        """Check and apply one received frame; False (counted) when rejected. Never raises."""
        decoded = self._decode(frame_id, data, is_extended)
        if decoded is None:
            return False
        name, vals = decoded
        now = self.clock()
        if name == "ECU_STATUS":
            self.ecu_state = int(vals["STATE"])
            self._stamp[name] = now
            return True
        group, part = name.rsplit("_", 1)
        base = 0 if part == "A" else 4
        target = {"JOINTS": self._q, "P_HEAD": self._ph, "P_ROD": self._pr}.get(group)
        if target is None:
            self._reject("unexpected_id")
            return False
        prefix = dict(SENSOR_GROUPS)[group]
        for i in range(4):
            j = base + i
            if j < target.size:
                target[j] = vals[f"{prefix}{j}"]
        self._stamp[name] = now
        return True

    def _drain(self) -> None:
        bus = self.bus
        if bus is None:
            return
        for _ in range(1000):
            msg = bus.recv(timeout=0.0)
            if msg is None:
                break
            self.frames_in += 1
            self.handle_frame(msg.arbitration_id, msg.data, msg.is_extended_id)

    def _needed(self) -> list[str]:
        names = []
        for group, _ in SENSOR_GROUPS:
            count = len(self.joint_names) if group == "JOINTS" else len(self.valve_names)
            names.append(f"{group}_A")
            if count > 4:
                names.append(f"{group}_B")
        return names

    def read(self) -> MachineReading:
        """Latest values; ``fresh`` only when every sensor frame is younger than max_age."""
        self._drain()
        now = self.clock()
        fresh = all(now - self._stamp.get(n, -np.inf) <= self.max_age for n in self._needed())
        return MachineReading(now, self._q.copy(), self._ph.copy(), self._pr.copy(),
                              self._u.copy(), fresh=fresh and self.ecu_state in (-1, 0))

    def write_valves(self, u: NDArray[np.float64]) -> None:
        """Send the valve frames; a bad command is replaced by neutral (counted)."""
        import can

        a = np.asarray(u, dtype=float)
        if a.shape != self._u.shape or not np.all(np.isfinite(a)) or np.any(np.abs(a) > 1.0):
            self._reject("bad_command")
            a = np.zeros_like(self._u)
        self._u[:] = a
        if self.bus is None:
            raise DeviceError("CAN machine not open")
        for part, base in (("A", 0), ("B", 4)):
            if base >= a.size:
                break
            vals = {f"VALVE_{base + i}": float(a[base + i]) if base + i < a.size else 0.0
                    for i in range(4)}
            fid, data = self.codec.encode(f"VALVE_CMD_{part}", vals)
            try:
                self.bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
            except can.CanError:
                self._reject("send_failed")

    def step(self) -> None:
        """Advance the simulated ECU, when there is one."""
        if self.ecu is not None:
            self.ecu.step()


class SimulatedEcu(_FrameReceiver):
    """Machine ECU on a CAN bus driving a simulated plant.

    Parameters
    ----------
    machine : str
    bus : can.BusABC
    env : str
        Plant environment.
    sensor_every : int
        Send the sensor frames every this many plant steps (10: 100 Hz).
    watchdog : float
        No valid valve frame for this long (plant time, s) -> valves neutral.
    seed : int
    """

    def __init__(self, machine: str, bus: Any, env: str = "none", sensor_every: int = 10,
                 watchdog: float = 0.1, seed: int = 0) -> None:
        import hydrohaptic as hh
        from hydrohaptic.sim import Plant

        self.bus = bus
        self.plant = Plant(hh.load_machine(machine), env=env)
        self.plant.reset(seed=seed)
        self.plant.step(np.zeros(self.plant.n_valves))  # compile the kernels now
        self.meas = self.plant.reset(seed=seed)
        self.codec = CanCodec()
        n = self.plant.n_valves
        _check_counts(self.plant.machine.n, n)
        self.u = np.zeros(n)
        self._pending = np.zeros(n)
        self.sensor_every = sensor_every
        self.watchdog = watchdog
        self.last_valid = 0.0
        self.neutral_by_watchdog = False
        self.counts: dict[str, int] = {}
        self.rejected = 0
        self._k = 0

    def handle_frame(self, frame_id: int, data: bytes | bytearray, is_extended: bool = False
                     ) -> bool:
        """Check and apply one frame from the controller; never raises."""
        decoded = self._decode(frame_id, data, is_extended)
        if decoded is None:
            return False
        name, vals = decoded
        if not name.startswith("VALVE_CMD_"):
            self._reject("unexpected_id")
            return False
        base = 0 if name.endswith("A") else 4
        for i in range(4):
            j = base + i
            if j < self.u.size:
                self._pending[j] = vals[f"VALVE_{j}"]
        if base + 4 >= self.u.size:  # last frame of the set: apply
            self.u[:] = self._pending
            self.last_valid = self.plant.time
            self.neutral_by_watchdog = False
        return True

    def step(self) -> None:
        """Read the bus, apply the watchdog, step the plant, send sensors when due."""
        import can

        for _ in range(1000):
            msg = self.bus.recv(timeout=0.0)
            if msg is None:
                break
            self.handle_frame(msg.arbitration_id, msg.data, msg.is_extended_id)
        if self.plant.time - self.last_valid > self.watchdog:
            if not self.neutral_by_watchdog:
                self.counts["watchdog"] = self.counts.get("watchdog", 0) + 1
            self.neutral_by_watchdog = True
            self.u[:] = 0.0
        self.meas = self.plant.step(self.u)
        self._k += 1
        if self._k % self.sensor_every:
            return
        m = self.meas
        frames = []
        for group, prefix in SENSOR_GROUPS:
            arr = m.q if group == "JOINTS" else m.p_head if group == "P_HEAD" else m.p_rod
            for part, base in (("A", 0), ("B", 4)):
                if base >= arr.size:
                    break
                vals = {f"{prefix}{base + i}": _fit(group, arr, base + i) for i in range(4)}
                frames.append(self.codec.encode(f"{group}_{part}", vals))
        state = 1 if self.neutral_by_watchdog else 0
        frames.append(self.codec.encode("ECU_STATUS", {"STATE": state,
                                                       "REJECTED": min(self.rejected, 65535)}))
        for fid, data in frames:
            self.bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))

    def close(self) -> None:
        """Shut the bus down."""
        self.bus.shutdown()


def _fit(group: str, arr: NDArray[np.float64], j: int) -> float:
    if j >= arr.size:
        return 0.0
    v = float(arr[j])
    if group == "JOINTS":
        return min(max(v, -4.096), 4.095)
    return min(max(v, 0.0), 81.91e6)
