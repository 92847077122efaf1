"""The machine over CAN: python-can for the bus, cantools for the frames (a DBC file).

The DBC shipped with the package (``hydrohaptic_machine.dbc``) describes the bus:

* ``VALVE_CMD_A/B`` (0x100/0x101, controller -> ECU): valve commands 0-3 / 4-7, -1..1;
* ``JOINTS_A/B`` (0x200/0x201): joint angles, rad; ``P_HEAD_A/B`` (0x210/0x211) and
  ``P_ROD_A/B`` (0x220/0x221): chamber pressures, Pa; ``ECU_STATUS`` (0x300).

Every frame is secured (:mod:`hydrohaptic.devices.can_secoc`): a CAN FD frame of 24 bytes,
the PDU, a 64-bit freshness value per id and a 64-bit truncated HMAC-SHA256 under a bus
key derived from the station secret. Receivers reject (and count) a frame with an unknown
id, wrong length, bad MAC, or a freshness value not ahead of the last accepted one; a
rejected frame changes no state. Frames of the ids a receiver sends itself are ignored
(``ignored``: a multicast bus echoes them).

:class:`CanMachine` is the station's :class:`~hydrohaptic.devices.base.MachineDevice`.
:class:`SimulatedEcu` is the machine end: it steps a :class:`~hydrohaptic.sim.Plant`, takes
authentic valve frames for valves that exist, puts its valves neutral when none came for
``watchdog`` s (its own clock), and sends the sensor frames. ``CanMachine(simulate_ecu=True)``
runs it in a process of its own (:mod:`hydrohaptic.devices.can_ecu`) on a multicast bus;
``simulate_ecu="inline"`` steps it in the caller's process on the virtual bus.

Example
-------
>>> import can
>>> key = bytes(range(32))
>>> ecu = SimulatedEcu("excavator-20t", can.Bus(interface="virtual", channel="doc"), key)
>>> dev = CanMachine("excavator-20t", bus=can.Bus(interface="virtual", channel="doc"),
...                  clock=lambda: ecu.plant.time, key=key)
>>> dev.open()
>>> for _ in range(20):
...     dev.write_valves(np.zeros(4)); ecu.step()
>>> r = dev.read(); r.fresh, r.q.shape
(True, (4,))
>>> dev.close(); ecu.close()
"""

from __future__ import annotations

import secrets
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hydrohaptic.devices.base import DeviceError, MachineDevice, MachineReading, register_device
from hydrohaptic.devices.can_secoc import (
    SESSION_BYTES,
    CanCodec,
    CanFrameError,
    load_dbc,
)

__all__ = ["CanCodec", "CanFrameError", "CanMachine", "SimulatedEcu", "load_dbc"]

MAX_CHANNELS = 8
SENSOR_GROUPS = (("JOINTS", "Q_"), ("P_HEAD", "PH_"), ("P_ROD", "PR_"))
VALVE_IDS = frozenset((0x100, 0x101))
ECU_IDS = frozenset((0x200, 0x201, 0x210, 0x211, 0x220, 0x221, 0x300))
#: The ECU's watchdog: no authentic, fresh valve command for this long -> neutral, s.
ECU_WATCHDOG = 0.2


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
    ignored: int
    own_ids: frozenset[int]

    def _reject(self, reason: str) -> None:
        self.rejected += 1
        self.counts[reason] = self.counts.get(reason, 0) + 1

    def _decode(self, frame_id: int, data: bytes | bytearray,
                is_extended: bool) -> tuple[str, dict[str, float]] | None:
        """Decoded (message name, signals), or None after counting the rejection (or the
        ignored frame of an id this end sends itself)."""
        if not is_extended and frame_id in self.own_ids:
            self.ignored += 1
            return None
        try:
            return self.codec.decode(frame_id, data, is_extended)
        except CanFrameError as exc:
            self._reject(exc.reason)
            return None


def _send(bus: Any, frame_id: int, data: bytes) -> None:
    import can

    bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False,
                         is_fd=True))


@register_device("can")
class CanMachine(_FrameReceiver, MachineDevice):
    """Machine device on a secured CAN bus.

    Parameters
    ----------
    machine : str
        Machine description name (joint and valve names and counts).
    bus : can.BusABC, optional
        An open bus; default one from ``interface`` and ``channel``.
    interface, channel : str
        python-can interface and channel (default the virtual bus ``hydrohaptic``).
    simulate_ecu : bool or {"process", "inline"}
        ``True``/``"process"``: start a :class:`SimulatedEcu` in a process of its own
        (:class:`~hydrohaptic.devices.can_ecu.EcuProcess`, its own clock and watchdog) on
        a ``udp_multicast`` bus of a random port; ``"inline"``: one on the same virtual
        channel in this process, stepped by :meth:`step`.
    max_age : float
        Sensor frames older than this make the reading not fresh, s.
    clock : callable
        Time source, s.
    key : bytes, optional
        The station secret; the bus key is derived from it. Without one a simulated ECU
        gets an ephemeral random key; a real bus needs the key.
    session : bytes, optional
        The run nonce of the bus key (default: random with a simulated ECU, else empty).
    ecu_options : dict, optional
        More keyword arguments of :class:`~hydrohaptic.devices.can_ecu.EcuProcess`.
    """

    def __init__(self, machine: str = "excavator-20t", bus: Any | None = None,
                 interface: str = "virtual", channel: str = "hydrohaptic",
                 simulate_ecu: bool | str = False, max_age: float = 0.05,
                 clock: Callable[[], float] = time.monotonic, key: bytes | None = None,
                 session: bytes | None = None,
                 ecu_options: dict[str, Any] | None = None) -> None:
        super().__init__()
        import hydrohaptic as hh

        self.machine = hh.load_machine(machine)
        self.joint_names = tuple(self.machine.joint_names)
        # valve order is joint order (as the plant), one valve per joint
        self.valve_names = self.joint_names
        _check_counts(len(self.joint_names), len(self.valve_names))
        mode = "process" if simulate_ecu is True else None if simulate_ecu is False \
            else simulate_ecu
        if mode not in (None, "process", "inline"):
            raise DeviceError(f"simulate_ecu must be True, False, 'process' or 'inline', "
                              f"got {simulate_ecu!r}")
        if mode == "inline" and interface != "virtual":
            raise DeviceError("an inline simulated ECU needs the virtual interface")
        if key is None:
            if mode is None:
                raise DeviceError("a CAN bus to an ECU needs the station key (--key)")
            key = secrets.token_bytes(32)  # both ends are ours: an ephemeral key
        if session is None:
            session = secrets.token_bytes(SESSION_BYTES) if mode is not None else b""
        self._key, self._session = key, session
        self._bus_args = (interface, channel)
        self.bus = bus
        self.ecu: SimulatedEcu | None = None
        self.ecu_process: Any = None
        self._mode = mode
        self._ecu_options = dict(ecu_options or {})
        self.codec = CanCodec(key, session)
        self.max_age = max_age
        self.clock = clock
        n, k = len(self.joint_names), len(self.valve_names)
        self._q = np.zeros(n)
        self._ph = np.zeros(k)
        self._pr = np.zeros(k)
        self._u = np.zeros(k)
        self._stamp: dict[str, float] = {}
        self.counts: dict[str, int] = {}
        self.own_ids = VALVE_IDS
        self.ignored = 0
        self.ecu_state = -1
        self.frames_in = 0

    def open(self) -> None:
        """Open the bus (and start the simulated ECU)."""
        if self.is_open:
            return
        if self._mode == "process":
            from hydrohaptic.devices.can_ecu import EcuProcess

            self.ecu_process = EcuProcess(self.machine.name, self._key, self._session,
                                          **self._ecu_options)
            self.ecu_process.start()
            if self.bus is None:
                self.bus = self.ecu_process.open_bus()
        else:
            if self.bus is None:
                self.bus = _open_bus(*self._bus_args)
            if self._mode == "inline":
                self.ecu = SimulatedEcu(self.machine.name, _open_bus(*self._bus_args),
                                        self._key, self._session)
        super().open()

    def close(self) -> None:
        """Valves neutral, then close (and stop the simulated ECU)."""
        if self.is_open and self.bus is not None:
            self.neutral()
            self.bus.shutdown()
            if self.ecu is not None:
                self.ecu.close()
            if self.ecu_process is not None:
                self.ecu_process.stop()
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
        names = ["ECU_STATUS"]
        for group, _ in SENSOR_GROUPS:
            count = len(self.joint_names) if group == "JOINTS" else len(self.valve_names)
            names.append(f"{group}_A")
            if count > 4:
                names.append(f"{group}_B")
        return names

    def read(self) -> MachineReading:
        """Latest values; ``fresh`` only when every sensor frame and the ECU's status are
        younger than max_age and the ECU reports running."""
        self._drain()
        now = self.clock()
        fresh = all(now - self._stamp.get(n, -np.inf) <= self.max_age for n in self._needed())
        return MachineReading(now, self._q.copy(), self._ph.copy(), self._pr.copy(),
                              self._u.copy(), fresh=fresh and self.ecu_state == 0)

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
                _send(self.bus, fid, data)
            except can.CanError:
                self._reject("send_failed")

    def step(self) -> None:
        """Advance the inline simulated ECU, when there is one (a process ECU keeps its
        own clock)."""
        if self.ecu is not None:
            self.ecu.step()


class SimulatedEcu(_FrameReceiver):
    """Machine ECU on a secured CAN bus driving a simulated plant.

    Parameters
    ----------
    machine : str
    bus : can.BusABC
    key : bytes
        The station secret (the bus key is derived from it).
    session : bytes
        The run nonce of the bus key.
    env : str
        Plant environment.
    sensor_every : int
        Send the sensor frames every this many plant steps (10: 100 Hz).
    watchdog : float
        No authentic, fresh valve command for this long (on ``clock``) -> valves neutral, s.
    seed : int
    clock : callable, optional
        The ECU's clock, s; default the plant's time (stepped, for tests).

    The watchdog is fed only by a complete, authentic, fresh command set for the valves
    that exist: ``VALVE_CMD_A`` (and ``VALVE_CMD_B`` after it, for more than four valves).
    A ``VALVE_CMD_B`` for a machine of four valves or fewer, or a non-zero command for a
    valve that does not exist, is rejected (``no_such_valve``).
    """

    def __init__(self, machine: str, bus: Any, key: bytes, session: bytes = b"",
                 env: str = "none", sensor_every: int = 10, watchdog: float = ECU_WATCHDOG,
                 seed: int = 0, clock: Callable[[], float] | None = None) -> None:
        import hydrohaptic as hh
        from hydrohaptic.sim import Plant

        self.bus = bus
        self.plant = Plant(hh.load_machine(machine), env=env)
        self.plant.reset(seed=seed)
        self.plant.step(np.zeros(self.plant.n_valves))  # compile the kernels now
        self.meas = self.plant.reset(seed=seed)
        self.codec = CanCodec(key, session)
        n = self.plant.n_valves
        _check_counts(self.plant.machine.n, n)
        self.clock: Callable[[], float] = clock if clock is not None else (
            lambda: self.plant.time)
        self.u = np.zeros(n)
        self._pending = np.zeros(n)
        self._have_a = False
        self.sensor_every = sensor_every
        self.watchdog = watchdog
        self.last_valid = self.clock()
        self.neutral_by_watchdog = False
        #: (trip time, time of the last valid command) of every watchdog trip, ECU clock.
        self.trips: list[tuple[float, float]] = []
        self.counts: dict[str, int] = {}
        self.own_ids = ECU_IDS
        self.ignored = 0
        self.rejected = 0
        self.accepted = 0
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
        n = self.u.size
        base = 0 if name.endswith("A") else 4
        if base >= n or any(vals[f"VALVE_{j}"] != 0.0 for j in range(max(base, n), base + 4)):
            self._reject("no_such_valve")
            return False
        if base and not self._have_a:
            self._reject("incomplete_set")
            return False
        for j in range(base, min(base + 4, n)):
            self._pending[j] = min(max(vals[f"VALVE_{j}"], -1.0), 1.0)
        self.accepted += 1
        if base + 4 < n:  # frame A of a set of two: wait for B
            self._have_a = True
            return True
        self._have_a = False
        self.u[:] = self._pending
        self.last_valid = self.clock()
        self.neutral_by_watchdog = False
        return True

    def poll(self) -> None:
        """Read the bus and apply the watchdog (on the ECU's clock)."""
        for _ in range(1000):
            msg = self.bus.recv(timeout=0.0)
            if msg is None:
                break
            self.handle_frame(msg.arbitration_id, msg.data, msg.is_extended_id)
        now = self.clock()
        if now - self.last_valid > self.watchdog:
            if not self.neutral_by_watchdog:
                self.counts["watchdog"] = self.counts.get("watchdog", 0) + 1
                self.trips.append((now, self.last_valid))
            self.neutral_by_watchdog = True
            self.u[:] = 0.0

    def step(self) -> None:
        """Read the bus, apply the watchdog, step the plant, send sensors when due."""
        self.poll()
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
            _send(self.bus, fid, data)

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
