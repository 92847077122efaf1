"""The machine station: UDP commands in, valve commands out, feedback back.

Tasks of the wall-clock loop (base tick 1 ms):

* every tick: receive and check datagrams (:class:`~hydrohaptic.runtime.safety.MachineSafety`),
  run the watchdog, put the valves neutral at once when motion is not allowed, step a
  simulated machine;
* every control period (10 ms): read the sensors, coordinated control of the accepted
  command (:class:`~hydrohaptic.teleop.CoordinatedController`), endpoint force from the
  force source, feedback to the operator, log;
* every heartbeat period (100 ms): heartbeat to the paired operator.

Bad input never reaches a valve: rejected frames leave the last *valid* command only
until the watchdog; a frame with bad values makes the command neutral at once; every
valve command passes a finite/range check before the device, which neutralises it again.

Example
-------
>>> st = MachineStation(MachineStationConfig(listen=("127.0.0.1", 0)))
>>> st.open(); st.run_simulated(0.05); st.close()
>>> st.safety.session is None, float(abs(st.u).max())
(True, 0.0)
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hydrohaptic.datalog.sink import Recorders
from hydrohaptic.devices.base import MachineDevice, MachineReading
from hydrohaptic.estimation.force import ForceEstimator, QuasiStaticForce
from hydrohaptic.estimation.identified_force import IdentifiedForce
from hydrohaptic.machine import Machine
from hydrohaptic.runtime.link import (
    TICK_DATAGRAMS,
    Address,
    DatagramLink,
    UdpLink,
    is_loopback,
)
from hydrohaptic.runtime.loop import LoopStats, MultiRateLoop, Task, compute_n_ticks, run_ticks
from hydrohaptic.runtime.protocol import (
    MAX_AXES,
    Heartbeat,
    HelloAck,
    Message,
    ProtocolError,
    make_feedback,
)
from hydrohaptic.runtime.safety import MachineSafety, SafetyConfig
from hydrohaptic.runtime.secure import SecureChannel
from hydrohaptic.teleop.coordinated import tip_servo


@dataclass
class MachineStationConfig:
    """Machine station settings.

    Attributes
    ----------
    machine : str
        Machine description.
    plant : {"sim", "can", "j1939", "j1939:MAPPING.toml"}
        Machine backend.
    listen : (str, int)
        UDP address, loopback by default.
    base_period, control_period, heartbeat_period : float
        s; control and heartbeat integer multiples of the base tick.
    env : str
        Environment of the simulated plant.
    safety : SafetyConfig
    v_tip_max : float
        Tip-speed clip of coordinated control, m/s.
    K_servo : float
        Tip position servo gain for position schemes, 1/s.
    params : str or Path, optional
        PARAMS.toml of ``hydrohaptic identify``: the force estimator is then
        :class:`~hydrohaptic.estimation.identified_force.IdentifiedForce` (else
        :class:`~hydrohaptic.estimation.force.QuasiStaticForce`).
    tare_s : float
        Tare window of :class:`IdentifiedForce`, s.
    rows : tuple of int, optional
        Cabin rows (0 x, 1 y, 2 z) coordinated control commands; default all three.
    estimator_cutoff : float
        Low-pass cut-off of the quasi-static force estimate, Hz.
    tare : bool
        Zero the force estimate at the start (the arm in free air, at rest).
    key : bytes, optional
        The station secret (:func:`hydrohaptic.runtime.secure.read_key`): only its holder
        can pair and drive. Without one frames are not authenticated, which is allowed
        only on a loopback ``listen`` address.
    """

    machine: str = "excavator-20t"
    plant: str = "sim"
    listen: Address = ("127.0.0.1", 47800)
    base_period: float = 0.001
    control_period: float = 0.01
    heartbeat_period: float = 0.1
    env: str = "block"
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    v_tip_max: float = 1.0
    K_servo: float = 1.0
    params: str | Path | None = None
    tare_s: float = 0.2
    rows: tuple[int, ...] | None = None
    estimator_cutoff: float = 20.0
    tare: bool = True
    key: bytes | None = field(default=None, repr=False)

    def validate(self, machine: Machine | None = None) -> None:
        """Raise ValueError naming the first bad setting (before any bus is opened)."""
        if self.key is None and not is_loopback(self.listen[0]):
            raise ValueError(f"listening on {self.listen[0]} without a key: anyone who can "
                             "reach it could drive the machine; give a key (hydrohaptic "
                             "keygen, --key FILE) or listen on 127.0.0.1")
        import hydrohaptic as hh

        if self.plant not in ("sim", "can") and self.plant.partition(":")[0] != "j1939":
            raise ValueError(f"--plant must be 'sim', 'can' or 'j1939[:MAPPING.toml]', "
                             f"got {self.plant!r}")
        if machine is None:
            machine = hh.load_machine(self.machine)  # MachineError (a ValueError) names it
        if self.plant.startswith("j1939"):
            self.j1939_mapping(machine.name)
        if self.rows is not None and (not self.rows or len(set(self.rows)) != len(self.rows)
                                      or any(r not in (0, 1, 2) for r in self.rows)):
            raise ValueError(f"rows must be distinct cabin rows 0, 1, 2, got {self.rows!r}")
        if not self.estimator_cutoff > 0.0:
            raise ValueError(f"estimator_cutoff must be > 0 Hz, got {self.estimator_cutoff!r}")
        if self.params is not None:
            self.identification(machine)
        if not (math.isfinite(self.tare_s) and self.tare_s >= 0.0):
            raise ValueError(f"tare_s must be finite and >= 0 s, got {self.tare_s!r}")
        compute_n_ticks(self.control_period, self.base_period)
        compute_n_ticks(self.heartbeat_period, self.base_period)
        if self.control_period > self.safety.watchdog / 2:
            raise ValueError("control period must be at most half the watchdog")
        host, port = self.listen
        if not (0 <= port <= 65535) or not host:
            raise ValueError(f"bad listen address {self.listen}")


    def j1939_mapping(self, machine: str) -> Any:
        """The J1939 mapping of ``--plant j1939[:FILE]`` (default the bundled one of the
        machine, a simulated valve controller), checked against ``machine``.

        Raises
        ------
        ValueError
            One line naming the file and the field.
        """
        from hydrohaptic.devices.j1939_mapping import bundled_mapping, load_valve_mapping

        arg = self.plant.partition(":")[2]
        mapping = load_valve_mapping(arg if arg else bundled_mapping(machine))
        if mapping.machine != machine:
            raise ValueError(f"{mapping.path}: machine: the mapping is for "
                             f"{mapping.machine!r}, the station runs {machine!r}")
        return mapping

    def identification(self, machine: Any) -> Any:
        """The identified model of :attr:`params`, checked against ``machine``
        (:func:`~hydrohaptic.runtime.force_source.check_identification`); None without.

        Raises
        ------
        ValueError
            Naming the file and the field (unreadable file, missing field, another
            machine, other actuators, parameter names, non-finite values).
        """
        if self.params is None:
            return None
        from hydrohaptic.estimation.identified_force import check_identification
        from hydrohaptic.estimation.params import read_params

        path = Path(self.params)
        ident = read_params(path)  # ValueError naming the file and the field
        try:
            check_identification(machine, ident)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None
        return ident


def make_machine_device(cfg: MachineStationConfig) -> MachineDevice:
    """The backend for ``cfg.plant``: ``can`` is the authenticated bus (bus key from
    ``cfg.key``, an ephemeral one without) to a simulated ECU in a process of its own;
    ``j1939[:FILE]`` the J1939 valve sections of the mapping file (default the machine's
    bundled mapping: a simulated valve controller in a process of its own)."""
    from hydrohaptic.devices.can_bus import CanMachine
    from hydrohaptic.devices.virtual import SimMachine

    if cfg.plant == "sim":
        return SimMachine(cfg.machine, env=cfg.env)
    if cfg.plant.startswith("j1939"):
        from hydrohaptic.devices.j1939_valves import J1939Machine

        mapping = cfg.j1939_mapping(cfg.machine)  # simulated: the controller's own process
        return J1939Machine(mapping, simulate="process" if mapping.bus.simulate else False)
    return CanMachine(cfg.machine, simulate_ecu=True, key=cfg.key)


class MachineStation:
    """Machine-side runtime.

    Parameters
    ----------
    config : MachineStationConfig
    device : MachineDevice, optional
        Default :func:`make_machine_device`.
    log : LogWriter, optional
    force_source : ForceEstimator, optional
        Default :class:`~hydrohaptic.estimation.identified_force.IdentifiedForce` when
        ``config.params`` is set, else :class:`~hydrohaptic.estimation.force.QuasiStaticForce`.
        An estimator with an ``on_event`` attribute that is None gets the station's event
        hook (``(kind, detail)``, logged at the station's time).
    on_event : callable(t, kind, detail), optional
        Also receives every event.
    machine : Machine, optional
        The machine description already loaded (e.g. from a TOML file); default
        ``load_machine(config.machine)``.
    """

    def __init__(self, config: MachineStationConfig, device: MachineDevice | None = None,
                 log: Any | None = None, force_source: ForceEstimator | None = None,
                 on_event: Callable[[float, str, str], None] | None = None,
                 machine: Machine | None = None) -> None:
        import hydrohaptic as hh
        from hydrohaptic.kinematics_fast import FastPose
        from hydrohaptic.teleop import CoordinatedController, default_valves
        from hydrohaptic.teleop.coordinated import FastCoordinated

        self.machine = machine if machine is not None else hh.load_machine(config.machine)
        config.validate(self.machine)
        self.cfg = config
        self.device = device if device is not None else make_machine_device(config)
        self.log = log
        self._recs = Recorders()  # the log's writers of this station's topics
        self._user_event = on_event
        self.echo = False
        self.events: deque[tuple[float, str, str]] = deque(maxlen=10000)
        self.safety = MachineSafety(config.safety, self._event,
                                    SecureChannel(config.key, "machine"))
        # the inverse flow model knows the valves' spool overlap (the machine's figure)
        overlap = float(self.machine.spec.hydraulics.spool_overlap)
        valves = {k: dataclasses.replace(v, u_deadband=overlap)
                  for k, v in default_valves(self.machine).items()}
        self.ctl = CoordinatedController(self.machine, valves, rows=config.rows or (0, 1, 2),
                                         v_tip_max=config.v_tip_max)
        names = self.device.valve_names
        if self.machine.n > MAX_AXES or len(names) > MAX_AXES:
            raise ValueError(f"machine {self.machine.name!r}: {self.machine.n} joints and "
                             f"{len(names)} valves; a feedback frame carries at most "
                             f"{MAX_AXES} of each")
        # the same controller compiled (tables of the moment arms; equal to the reference to
        # 1e-6 m/rad, tests/teleop): a 100 Hz tick of tens of microseconds, not 0.3-0.7 ms
        from hydrohaptic.estimation.endpoint import Actuators

        self._fast_ctl = FastCoordinated(self.ctl, names, Actuators.from_machine(self.machine))
        self._pose = FastPose(self.machine)
        if force_source is None:
            ident = config.identification(self.machine)
            force_source = (
                QuasiStaticForce(self.machine, names, config.control_period,
                                 config.estimator_cutoff, tare=config.tare)
                if ident is None else
                IdentifiedForce(self.machine, names, ident,
                                config.tare_s if config.tare else 0.0,
                                dt=config.control_period))
        self.force_source: ForceEstimator = force_source
        self._tare_held = False  # the last command's tare request (rising edge acts)
        if getattr(force_source, "on_event", False) is None:  # end stops, tare -> events
            force_source.on_event = (  # type: ignore[attr-defined]
                lambda kind, detail: self._event(self._now, kind, detail))
        self.n_valves = len(names)
        self.u = np.zeros(self.n_valves)          # command applied to the valves
        self._u_nonzero = False  # the last command written to the device moves a valve
        self._u_new = np.zeros(self.n_valves)     # work array of the control tick
        self.link: DatagramLink | None = None
        self.seq = 0
        self.counter = 0
        self.anchor: list[float] | None = None
        self.p_tip_C = np.zeros(3)
        self.f_e_C = np.zeros(3)
        self._f_e_list = [0.0, 0.0, 0.0]  # the same, as Python floats
        self._F_e_B = np.zeros(3)  # the logged estimate: environment on tool, base frame, N
        self._qd_none = np.zeros(0)  # the log's joint rates (none measured): zeros
        self.last_cmd_t = 0.0
        self.reading: MachineReading | None = None
        self.loop: MultiRateLoop | None = None
        self.neutral_since: float | None = 0.0
        self.moved = False

    # ------------------------------------------------------------------ plumbing

    def _event(self, t: float, kind: str, detail: str) -> None:
        self.events.append((t, kind, detail))
        if self.echo:
            sys.stderr.write(f"[machine {t:9.3f}] {kind}: {detail}\n")
        if self.log is not None:
            self.log.write("/runtime/events", t, kind=kind, detail=detail)
        if self._user_event is not None:
            self._user_event(t, kind, detail)

    def open(self, link: DatagramLink | None = None) -> None:
        """Open the device and bind the socket (or take ``link``, e.g. a
        :class:`~hydrohaptic.runtime.link.MemoryLink` of a simulated session)."""
        self.device.open()
        self.device.neutral()
        self.link = link if link is not None else UdpLink(self.cfg.listen)
        self.reading = self.device.read()
        self._warm_up(self.reading)
        self._event(0.0, "station_start",
                    f"machine {self.cfg.machine} plant {self.cfg.plant} on "
                    f"{self.link.address[0]}:{self.link.address[1]}; force source "
                    f"{type(self.force_source).__name__}")

    def _warm_up(self, r: MachineReading) -> None:
        """Compile, before the loop starts, the kernels its first ticks call (the
        controller, the pose, the force estimator's): on a cold numba cache the first
        call takes seconds, which in the wall-clock loop would trip the watchdog. Changes
        no state (the controller writes into a scratch array, the estimator's
        ``warm_up`` is pure)."""
        q = np.ascontiguousarray(r.q, dtype=float)
        if not np.all(np.isfinite(q)):
            return
        self._fast_ctl.step_into(q, [0.0, 0.0, 0.0], np.zeros(self.n_valves))
        self._pose.tip_cabin(q)
        warm = getattr(self.force_source, "warm_up", None)
        if callable(warm):
            warm(q, r.p_head, r.p_rod)

    def close(self) -> None:
        """Valves neutral, close everything (idempotent)."""
        try:
            self.u[:] = 0.0
            self._u_nonzero = False
            self.device.neutral()
        finally:
            self.device.close()
            if self.link is not None:
                self.link.close()
                self.link = None

    def _send(self, msg: Message, session: int | None = None,
              to: Address | None = None) -> None:
        """Seal and send ``msg`` to ``to`` in ``session`` (default the paired operator's)."""
        if to is None:
            session, to = self.safety.session, self.safety.peer
        if self.link is None or to is None or session is None:
            return
        self.seq += 1
        try:
            raw = self.safety.channel.seal(msg, session=session, seq=self.seq, t=self._now,
                                           counter=self.counter)
        except ProtocolError as exc:  # seq_exhausted: counted, nothing sent
            self.safety.reject(self._now, exc.reason, str(exc))
            return
        self.link.send(raw, to)

    _now = 0.0

    # ------------------------------------------------------------------ tasks

    def tasks(self) -> list[Task]:
        """The loop's tasks (base, control, feedback, heartbeat)."""
        c = self.cfg
        return [Task("base", c.base_period, self.base_tick),
                Task("control", c.control_period, self.control_tick),
                Task("feedback", c.control_period, self.feedback_tick,
                     offset=compute_n_ticks(c.control_period, c.base_period) // 2),
                Task("heartbeat", c.heartbeat_period, self.heartbeat_tick)]

    def base_tick(self, t: float) -> None:
        """Receive, watchdog, neutral if needed, step a simulated machine."""
        self._now = t
        link = self.link
        if link is not None and link.maybe_pending():
            self._receive(link, t)
        self._gate(t)
        self.device.step()

    def _receive(self, link: DatagramLink, t: float) -> None:
        """The datagrams due at ``t`` (s) through the safety gate; hello answered,
        command time and tare taken."""
        for raw, addr in link.receive(TICK_DATAGRAMS):  # a flood cannot stall the tick
            acc = self.safety.receive(raw, addr, t)
            if acc is not None:
                if acc.reply is not None:
                    session, to, nonce_o, nonce_m = acc.reply  # an offer, or paired
                    self._send(HelloAck(self.cfg.machine, self.machine.n,
                                        1.0 / self.cfg.control_period, nonce_o,
                                        nonce_m), session, to)
                if acc.frame.type == 3:
                    self.last_cmd_t = acc.frame.t
                    self._tare_request(t, acc.frame.msg)

    def _gate(self, t: float, before: int = 0) -> int:
        """The watchdog at ``t`` (s), then the valves to neutral where motion is not
        allowed; the ``before`` plant steps of quiet ticks put off until now
        (:meth:`base_tick_after`) run first where it is, with the command they had.
        Returns the steps put off still to run."""
        safety = self.safety
        if not (safety.tick(t) and safety.command is not None):  # motion not allowed
            if self._u_nonzero:  # self.u.any(), kept by the writes (no numpy call a tick)
                if before:
                    self._quiet_steps(before)
                    before = 0
                self.u[:] = 0.0
                self._u_nonzero = False
                self.device.write_valves(self.u)
                self.neutral_since = t
                self._event(t, "valves_neutral", "motion not allowed")
        return before

    def span_quiet(self, k: int, n: int, base: float) -> bool:
        """Whether base ticks ``k .. k + n - 1`` (at ``k * base`` s), with nothing
        reaching the station in them, are the device's steps and nothing else: a device
        with ``step_n``, the watchdog quiet through them, no neutral due."""
        if getattr(self.device, "step_n", None) is None:
            return False
        if n <= 0:
            return True
        safety = self.safety
        if (safety.session is not None and not safety.watchdog_tripped
                and (k + n - 1) * base - safety.last_valid > safety.config.watchdog):
            return False  # the watchdog trips in these ticks: one at a time
        return not (self._u_nonzero and not (safety.active and not safety.estop_latched
                                             and safety.command is not None))

    def base_span(self, k: int, n: int, base: float) -> int:
        """Base ticks ``k .. k + n - 1`` (at ``k * base`` s) for a simulated session that
        has made sure nothing reaches the station in them (:meth:`SimulatedSession.run
        <hydrohaptic.runtime.session.SimulatedSession.run>`): where the watchdog stays quiet
        through them and the valves need no neutral (:meth:`span_quiet`), the device's
        steps in one call (``step_n``, :class:`~hydrohaptic.devices.virtual.SimMachine`).
        Returns the ticks run; 0: tick ``k`` is to run by :meth:`base_tick`."""
        if not self.span_quiet(k, n, base):
            return 0
        j = int(self.device.step_n(n))  # type: ignore[attr-defined]
        if j:
            self._now = (k + j - 1) * base
        return j

    def base_tick_after(self, k: int, n: int, base: float) -> None:
        """Base tick ``k`` (at ``k * base`` s) with the plant steps of the ``n`` ticks
        before it, ``k - n .. k - 1``, which :meth:`span_quiet` found quiet before anything
        was sent to the station in tick ``k``, and which a simulated session put off until
        now: tick ``k``'s datagrams are received, the watchdog and the neutral checked
        (the steps put off run before a neutral, with the command they had), then all
        ``n + 1`` steps in as few calls as the device can (the same steps, in the same
        order, as base ticks ``k - n .. k``: a received datagram does not touch the
        plant, a plant step not the safety gate)."""
        t = k * base
        self._now = t
        link = self.link
        if link is not None and link.maybe_pending():
            self._receive(link, t)
        self._quiet_steps(self._gate(t, n) + 1)
        self._now = t

    def _quiet_steps(self, n: int) -> None:
        """``n`` device steps of quiet ticks: ``step_n`` as far as it goes, one
        :meth:`~hydrohaptic.devices.base.MachineDevice.step` where it declines (a noise
        refill, a subclass's own step)."""
        dev = self.device
        step_n = dev.step_n  # type: ignore[attr-defined]
        while n > 0:
            j = int(step_n(n))
            if j == 0:
                dev.step()
                j = 1
            n -= j

    def _tare_request(self, t: float, cmd: Any) -> None:
        """On the rising edge of a command's ``tare``: re-tare the force source if it has
        one (:meth:`IdentifiedForce.retare`), else log that it cannot."""
        want = bool(getattr(cmd, "tare", False))
        if want and not self._tare_held:
            retare = getattr(self.force_source, "retare", None)
            if retare is None:
                self._event(t, "retare_unsupported",
                            f"{type(self.force_source).__name__} has no tare")
            else:
                retare()
        self._tare_held = want

    def control_tick(self, t: float) -> None:
        """Sensors, coordinated control of the accepted command, feedback, log."""
        self._now = t
        self.counter = (self.counter + 1) & 0xFF
        r = self.device.read()
        self.reading = r
        q = r.q
        # NaN or inf anywhere makes the sum non-finite (Python floats: a few values)
        chk = sum(q.tolist()) + sum(r.p_head.tolist()) + sum(r.p_rod.tolist())
        sensors_ok = r.fresh and chk - chk == 0.0
        if not sensors_ok:
            self.safety.fault(t, "sensor_fault", "stale or non-finite sensor data")
        u = self._u_new
        u.fill(0.0)
        motion = self.safety.motion(t) if sensors_ok else None
        if sensors_ok:
            p_tip = self._pose.tip_cabin(q)
            p_tip_C = self.p_tip_C  # element by element: a list into a slice costs 3x
            p_tip_C[0], p_tip_C[1], p_tip_C[2] = p_tip
        if motion is None:
            self.anchor = None
        else:
            mode, vec = motion
            v: Sequence[float]
            if mode == "position":
                if self.anchor is None:
                    self.anchor = list(p_tip)
                p_ref = [a + b for a, b in zip(self.anchor, vec, strict=True)]
                v = tip_servo(p_ref, p_tip, self.cfg.K_servo, self.cfg.v_tip_max)
            else:
                self.anchor = None
                v = vec  # the frame's tuple (step_into copies it)
            self._fast_ctl.step_into(np.ascontiguousarray(q, dtype=float), v, u)
        ul = u.tolist()
        for x in ul:  # a plain loop, not all() over a generator
            if not -1.0 <= x <= 1.0:  # NaN fails the comparison too
                self.safety.reject(t, "controller_output", f"u={ul}")
                u.fill(0.0)
                ul = [0.0] * len(ul)
                break
        self.u[:] = u
        self._u_nonzero = any(ul)
        self.device.write_valves(self.u)
        if self._u_nonzero:
            self.moved = True
            self.neutral_since = None
        elif self.neutral_since is None:
            self.neutral_since = t
        log = self.log
        if log is not None:
            self._recs.get(log, "/machine/valve_cmd", "u")(t, self.u)

    def feedback_tick(self, t: float) -> None:
        """Endpoint force, feedback to the operator, log (half a period after control)."""
        self._now = t
        r = self.reading
        if r is None:
            return
        q = r.q
        ql = q.tolist()
        chk = sum(ql)
        if chk - chk == 0.0:  # finite angles
            try:
                f_C = self.force_source(q, r.p_head, r.p_rod, r.u)
            except Exception as exc:  # noqa: BLE001 - a force bug must not stop the loop
                f_C = [0.0, 0.0, 0.0]
                self._event(t, "force_source_error", repr(exc))
            chk = f_C[0] + f_C[1] + f_C[2] if len(f_C) == 3 else math.nan
            f_e = self._f_e_list
            if chk - chk == 0.0:
                f_e[0], f_e[1], f_e[2] = float(f_C[0]), float(f_C[1]), float(f_C[2])
            else:
                f_e[0] = f_e[1] = f_e[2] = 0.0
            f_e_C = self.f_e_C  # element by element: a list into a slice costs 3x
            f_e_C[0], f_e_C[1], f_e_C[2] = f_e
        f0, f1, f2 = self._f_e_list
        p0, p1, p2 = self.p_tip_C.tolist()
        self._send(make_feedback(self.safety.state_flags(), (f0, f1, f2),
                                 self.force_source.code, (p0, p1, p2), tuple(ql),
                                 tuple(self.u.tolist()), self.last_cmd_t))
        log = self.log
        if log is not None:
            qd = self._qd_none
            if qd.size != q.size:
                qd = self._qd_none = np.zeros(q.size)
            recs = self._recs
            recs.get(log, "/machine/joint_state", "q", "qd")(t, q, qd)
            recs.get(log, "/machine/pressures", "p_head", "p_rod")(t, r.p_head, r.p_rod)
            # the topic's convention (SCHEMAS, the truth's, `hydrohaptic estimate`'s): the
            # environment's force on the tool in the base frame, F_B = -R_C f_e; the frames
            # updated at this reading's q (non-finite angles: the last value, as f_e)
            F_B = self._F_e_B
            q_sum = sum(ql)
            if q_sum - q_sum == 0.0:
                self._pose.tip_cabin(q)
                (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = \
                    self._pose.R_B[0].tolist()
                F_B[0] = -(r00 * f0 + r01 * f1 + r02 * f2)
                F_B[1] = -(r10 * f0 + r11 * f1 + r12 * f2)
                F_B[2] = -(r20 * f0 + r21 * f1 + r22 * f2)
            recs.get(log, "/estimate/endpoint_force", "f")(t, F_B)

    def heartbeat_tick(self, t: float) -> None:
        """Heartbeat to the paired operator."""
        self._now = t
        self._send(Heartbeat(role=1, state=self.safety.state_flags()))

    # ------------------------------------------------------------------ running

    def run(self, duration: float | None = None) -> LoopStats:
        """Run in wall-clock time (until ``duration`` s or :meth:`stop`)."""
        self.loop = MultiRateLoop(self.cfg.base_period, self.tasks())
        try:
            return self.loop.run(duration=duration)
        finally:
            self.u[:] = 0.0
            self._u_nonzero = False
            self.device.neutral()

    def stop(self) -> None:
        """Stop a running loop after the current tick."""
        if self.loop is not None:
            self.loop.stop()

    def run_simulated(self, duration: float, start: float = 0.0,
                      before_tick: Callable[[float], None] | None = None) -> None:
        """Run the same tasks in simulated time (no sleeping), from ``start`` s."""
        base = self.cfg.base_period
        run_ticks(base, self.tasks(), int(round(duration / base)),
                  start_tick=int(round(start / base)), before_tick=before_tick)

    def summary(self) -> dict[str, Any]:
        """Counts for the CLI's JSON output."""
        out: dict[str, Any] = {
            "machine": self.cfg.machine, "plant": self.cfg.plant,
            "paired_session": self.safety.session,
            "counts": dict(sorted(self.safety.counts.items())),
            "device_rejected": self.device.rejected, "moved": self.moved,
            "force_source": {"name": type(self.force_source).__name__,
                             "code": int(self.force_source.code)},
        }
        more = getattr(self.force_source, "summary", None)
        if callable(more):
            out["force_source"].update(more())
        if self.loop is not None:
            out["loop"] = self.loop.stats.summary()
        return out

