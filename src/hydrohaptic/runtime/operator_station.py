"""The operator station: handle in, commands to the machine, feedback force out.

Tasks (base tick 1 ms):

* every tick: receive and check machine frames, read the handle, run the teleoperation
  scheme (:func:`hydrohaptic.teleop.make_scheme`), bound the feedback force and ramp it to
  zero when feedback stops (:class:`~hydrohaptic.runtime.safety.ForceGuard`), render;
* every command period (10 ms): send a hello until paired, then the command (with the
  rolling alive counter of this task);
* every heartbeat period (100 ms): heartbeat;
* every log period (10 ms): log the master state.

The handle is a fraction of its range (-1..1); the scheme sees it scaled to the master's
range (``x_range``, m; 5 mm, the maglev master's).
"""

from __future__ import annotations

import math
import secrets
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from hydrohaptic.datalog.sink import Recorders
from hydrohaptic.devices.base import HandleDevice, HandleReading
from hydrohaptic.runtime.link import (
    TICK_DATAGRAMS,
    Address,
    DatagramLink,
    Impairment,
    UdpLink,
    is_loopback,
)
from hydrohaptic.runtime.loop import LoopStats, MultiRateLoop, Task, compute_n_ticks, run_ticks
from hydrohaptic.runtime.protocol import (
    S_ACTIVE,
    T_FEEDBACK,
    T_HEARTBEAT,
    T_HELLO_ACK,
    Feedback,
    Heartbeat,
    Hello,
    HelloAck,
    Message,
    ProtocolError,
    make_command,
)
from hydrohaptic.runtime.safety import ForceGuard, all_finite
from hydrohaptic.runtime.secure import SecureChannel


@dataclass
class OperatorStationConfig:
    """Operator station settings.

    Attributes
    ----------
    connect : (str, int)
        Machine station address.
    scheme : str
        Teleoperation scheme name.
    scheme_params : dict
        Gains of the scheme (overrides of :data:`hydrohaptic.teleop.registry.DEFAULTS`).
    axes : tuple of (int, float), optional
        Handle axis i -> (cabin axis, sign) (:class:`~hydrohaptic.teleop.axes.AxisMap`);
        default the identity on three axes.
    base_period, command_period, heartbeat_period, log_period : float
        s, integer multiples of the base tick.
    x_range : float
        Master half-range the handle fraction maps to, m.
    link_timeout : float
        No feedback for this long: link lost (force already ramped to zero), s.
    max_age : float
        Largest accepted age of a machine frame above the smallest one-way delay seen
        (send time on the machine's clock), s; older ones are ``stale`` (as the machine's
        :attr:`SafetyConfig.max_age <hydrohaptic.runtime.safety.SafetyConfig.max_age>`).
    key : bytes, optional
        The station secret shared with the machine station
        (:func:`hydrohaptic.runtime.secure.read_key`). Without one frames are not
        authenticated, which is allowed only with a loopback machine address.
    """

    connect: Address = ("127.0.0.1", 47800)
    scheme: str = "rate-force"
    scheme_params: dict[str, Any] = field(default_factory=dict)
    axes: tuple[tuple[int, float], ...] | None = None
    base_period: float = 0.001
    command_period: float = 0.01
    heartbeat_period: float = 0.1
    log_period: float = 0.01
    x_range: float = 0.005
    link_timeout: float = 0.1
    max_age: float = 0.1
    key: bytes | None = field(default=None, repr=False)

    def validate(self) -> None:
        """Raise ValueError naming the first bad setting."""
        from hydrohaptic.teleop import scheme_spec
        from hydrohaptic.teleop.registry import DEFAULTS

        scheme_spec(self.scheme)  # a registered scheme, else ValueError naming the known
        unknown = sorted(set(self.scheme_params) - set(DEFAULTS))
        if unknown:
            raise ValueError(f"unknown scheme gain(s) {unknown}; known: {sorted(DEFAULTS)}")
        compute_n_ticks(self.command_period, self.base_period)
        compute_n_ticks(self.heartbeat_period, self.base_period)
        compute_n_ticks(self.log_period, self.base_period)
        if not (math.isfinite(self.x_range) and self.x_range > 0.0):
            raise ValueError("x_range must be finite and > 0")
        if not (math.isfinite(self.max_age) and self.max_age > 0.0):
            raise ValueError(f"max_age must be finite and > 0 s, got {self.max_age!r}")
        host, port = self.connect
        if self.key is None and not is_loopback(host):
            raise ValueError(f"connecting to {host} without a key: frames would not be "
                             "authenticated; give a key (hydrohaptic keygen, --key FILE) "
                             "or run on loopback")
        if not host or not (1 <= port <= 65535):
            raise ValueError(f"bad machine address {self.connect}")


class OperatorStation:
    """Operator-side runtime.

    Parameters
    ----------
    config : OperatorStationConfig
    device : HandleDevice
    log : LogWriter, optional
    impairment : Impairment, optional
        Applied to this station's outgoing datagrams (tests).
    session : int, optional
        Session id; default random.
    compiled : bool
        Run the 1 kHz scheme, force guard and render as one compiled kernel where every
        block has a twin (:mod:`hydrohaptic.runtime.operator_kernel`; equal to the Python
        blocks to the bit); False: always the Python blocks.
    """

    def __init__(self, config: OperatorStationConfig, device: HandleDevice,
                 log: Any | None = None, impairment: Impairment | None = None,
                 session: int | None = None,
                 on_event: Callable[[float, str, str], None] | None = None,
                 compiled: bool = True) -> None:
        config.validate()
        from hydrohaptic.teleop import make_scheme

        self.cfg = config
        self.device = device
        self.log = log
        self._recs = Recorders()  # the log's writers of this station's topics
        from hydrohaptic.teleop.axes import AxisMap

        axes = None if config.axes is None else AxisMap(tuple(config.axes))
        self.scheme = make_scheme(config.scheme, axes=axes, rate_hz=1.0 / config.base_period,
                                  **config.scheme_params)
        self.guard = ForceGuard(device.force_max, self.scheme.n)
        self.session = session if session is not None else (secrets.randbits(32) | 1)
        self.impairment = impairment
        self.link: DatagramLink | None = None
        self.seq = 0
        self.counter = 0
        self.paired: HelloAck | None = None
        self.machine_state = 0
        self.last_feedback = -math.inf
        self.last_rx_seq = -1
        self._offset = math.inf  # smallest one-way delay seen (clock offset included), s
        self.f_e_C = [0.0, 0.0, 0.0]
        self.p_tip: list[float] | None = None
        self.force_source = -1
        self.reading = HandleReading()
        self.command = [0.0, 0.0, 0.0]
        self.f_out = [0.0] * self.scheme.n
        self.stiffness: list[float] | None = None
        self.rtt: float | None = None
        self._last_echo = 0.0
        self.counts: dict[str, int] = {}
        self.events: deque[tuple[float, str, str]] = deque(maxlen=10000)
        self._user_event = on_event
        self.link_lost = True
        self.loop: MultiRateLoop | None = None
        self.sending = True
        self._now = 0.0
        self.quit = False
        self._clutch = True
        self.channel = SecureChannel(config.key, "operator")
        self._nonce_o = self.channel.start_pairing()  # one N_o for this session's hellos
        n = self.scheme.n
        self._axes_range = range(n)
        self._x_range = config.x_range
        self._link_timeout = config.link_timeout
        self._x_m = [0.0] * n
        self._xd_m = [0.0] * n
        self._zero3 = [0.0, 0.0, 0.0]
        self._want_compiled = bool(compiled)
        #: The compiled 1 kHz path (built when the station opens), or None.
        self.compiled: Any = None
        #: (compiled path, simulated operator, the runner of several base ticks in one
        #: compiled call in a simulated session or None where a block has no twin:
        #: :mod:`hydrohaptic.runtime.operator_span`), built on first use and again when
        #: either of the first two changes.
        self._span: tuple[Any, Any, Any] | None = None

    def _event(self, t: float, kind: str, detail: str) -> None:
        self.counts[kind] = self.counts.get(kind, 0) + 1
        self.events.append((t, kind, detail))
        if self.log is not None:
            self.log.write("/runtime/events", t, kind=kind, detail=detail)
        if self._user_event is not None:
            self._user_event(t, kind, detail)

    def open(self, link: DatagramLink | None = None) -> None:
        """Open the handle and the socket (or take ``link``, e.g. a
        :class:`~hydrohaptic.runtime.link.MemoryLink` of a simulated session; the
        station's impairment, if any, is set on it)."""
        self.device.open()
        if self.scheme.feedback.sets_impedance:
            out = self.scheme.neutral()
            self.device.set_impedance(out.mass, out.damping, out.stiffness)
        if self._want_compiled:
            from hydrohaptic.runtime.operator_kernel import CompiledOperatorPath

            self.compiled = CompiledOperatorPath.build(self)
        if link is not None:
            if self.impairment is not None:
                link.impairment = self.impairment
            self.link = link
        else:
            self.link = UdpLink(("127.0.0.1" if self.cfg.connect[0] == "127.0.0.1"
                                 else "0.0.0.0", 0), impairment=self.impairment,
                                clock=lambda: self._now)
        self._event(0.0, "station_start", f"session {self.session} scheme {self.cfg.scheme} "
                    f"device {self.device.name} -> {self.cfg.connect[0]}:{self.cfg.connect[1]}")

    def close(self) -> None:
        """Zero force, close."""
        try:
            self.device.render([0.0] * self.scheme.n, None)
        finally:
            self.device.close()
            if self.link is not None:
                self.link.close()
                self.link = None

    def _send(self, msg: Message) -> None:
        if self.link is None or not self.sending:
            return
        self.seq += 1
        try:
            raw = self.channel.seal(msg, session=self.session, seq=self.seq, t=self._now,
                                    counter=self.counter)
        except ProtocolError as exc:  # nothing but a hello before the handshake
            self._reject(self._now, exc.reason)
            return
        self.link.send(raw, self.cfg.connect)

    def _reject(self, t: float, reason: str) -> None:
        self.counts["rejected"] = self.counts.get("rejected", 0) + 1
        key = "rejected:" + reason
        self.counts[key] = self.counts.get(key, 0) + 1
        if self.counts[key] <= 20:
            self.events.append((t, "rejected", reason))
            if self.log is not None:
                self.log.write("/runtime/events", t, kind="rejected", detail=reason)

    def _receive(self, t: float) -> None:
        if self.link is None:
            return
        for raw, addr in self.link.receive(TICK_DATAGRAMS):  # a flood cannot stall the tick
            try:
                fr = self.channel.open(raw)
            except ProtocolError as exc:
                self._reject(t, exc.reason)
                continue
            if fr.type not in (T_HELLO_ACK, T_FEEDBACK, T_HEARTBEAT):
                # before any state: the operator's own hello (the pairing key, its own
                # session id) sent back to it would move the sequence number ahead of the
                # machine's and refuse its answers as reordered
                self._reject(t, "unexpected_type")
                continue
            if fr.session != self.session:
                self._reject(t, "wrong_session")
                continue
            if addr[1] != self.cfg.connect[1]:
                self._reject(t, "wrong_source")
                continue
            if fr.seq <= self.last_rx_seq:
                self._reject(t, "duplicate" if fr.seq == self.last_rx_seq else "reordered")
                continue
            if not math.isfinite(fr.t):
                self._reject(t, "bad_time")
                continue
            delay = t - fr.t
            if delay < self._offset:
                self._offset = delay
            if delay - self._offset > self.cfg.max_age:  # held back on the way
                self._reject(t, "stale")
                continue
            self.last_rx_seq = fr.seq
            msg = fr.msg
            if fr.type == T_HELLO_ACK and isinstance(msg, HelloAck):
                if self.paired is None:
                    try:
                        self.channel.finish_pairing(msg)  # the answer to this hello only
                    except ProtocolError as exc:
                        self._reject(t, exc.reason)
                        continue
                    self._event(t, "paired", f"machine {msg.machine}, {msg.n_joints} joints, "
                                f"control {msg.control_hz:g} Hz"
                                + (", authenticated" if self.channel.authenticated else
                                   ", NOT authenticated"))
                self.paired = msg
            elif fr.type == T_FEEDBACK and isinstance(msg, Feedback):
                if not (all_finite(msg.f_e) and all_finite(msg.p_tip)):
                    self._reject(t, "not_finite")
                    continue
                self.f_e_C = list(msg.f_e)
                self.p_tip = list(msg.p_tip)
                self.force_source = msg.force_source
                self.machine_state = msg.state
                self.device.machine_status(bool(msg.state & S_ACTIVE))
                self.last_feedback = t
                if msg.echo_t > self._last_echo and t >= msg.echo_t:
                    self._last_echo = msg.echo_t
                    self.rtt = t - msg.echo_t
                if self.link_lost:
                    self.link_lost = False
                    self._event(t, "link_up", "feedback received")
                self.device.feedback(self.p_tip, self.f_e_C)
            elif fr.type == T_HEARTBEAT and isinstance(msg, Heartbeat):
                self.machine_state = msg.state
                self.device.machine_status(bool(msg.state & S_ACTIVE))
            else:
                self._reject(t, "unexpected_type")

    # ------------------------------------------------------------------ tasks

    def tasks(self) -> list[Task]:
        """The loop's tasks (base, command, heartbeat)."""
        c = self.cfg
        return [Task("base", c.base_period, self.base_tick),
                Task("command", c.command_period, self.command_tick),
                Task("heartbeat", c.heartbeat_period, self.heartbeat_tick),
                Task("log", c.log_period, self.log_tick)]

    def base_span(self, k: int, m: int, base: float) -> int:
        """Base ticks ``k .. k + m - 1`` (at ``k * base`` s) in one compiled call, for a
        simulated session that has made sure nothing reaches or leaves the station in
        them (:meth:`SimulatedSession.run
        <hydrohaptic.runtime.session.SimulatedSession.run>`): the first tick's datagrams
        are received here, then as many ticks run compiled as need no Python
        (:mod:`hydrohaptic.runtime.operator_span`). Returns that number; 0: tick ``k`` is
        to run by :meth:`base_tick` (its datagrams already taken)."""
        runner = self.span_runner()
        if runner is None:
            return 0
        t = k * base
        self._now = t
        link = self.link
        if link is not None and link.maybe_pending():
            self._receive(t)
        return int(runner.run(k, m, base))

    def span_runner(self) -> Any:
        """The :class:`~hydrohaptic.runtime.operator_span.OperatorSpan` of this station's
        compiled path and simulated operator (made again when either changes), or None
        where a block has no twin (then :meth:`base_span` runs nothing)."""
        span = self._span
        op = getattr(self.device, "op", None)
        if span is None or span[0] is not self.compiled or span[1] is not op:
            from hydrohaptic.runtime.operator_span import OperatorSpan

            self.span_sync()
            span = self._span = (self.compiled, op, OperatorSpan.build(self))
        return span[2]

    def span_sync(self) -> None:
        """Bring the Python objects up to date after :meth:`base_span` (its spans leave
        the state in the compiled arrays until something reads it)."""
        span = self._span
        if span is not None and span[2] is not None:
            span[2].sync()

    def span_view(self) -> None:
        """Bring the Python objects up to date after :meth:`base_span` for readers that
        change none of them (this station's command, heartbeat and log tasks, an observer
        declared ``Task(..., writes_stations=False)``): the compiled arrays stay the state
        of record, and the next span goes on from them without packing them again."""
        span = self._span
        if span is not None and span[2] is not None:
            span[2].sync(keep=True)

    def base_tick(self, t: float) -> None:
        """Receive, read the handle, scheme, bounded and ramped force, render."""
        self._now = t
        link = self.link
        if link is not None and link.maybe_pending():
            self._receive(t)
        try:
            r = self.device.read(t)
        except Exception as exc:  # noqa: BLE001 - a failing handle means no enable
            r = HandleReading()
            self._event(t, "device_error", repr(exc))
        x, xd = r.x, r.xd
        if len(x) == 3 and len(xd) == 3:
            chk = x[0] + x[1] + x[2] + xd[0] + xd[1] + xd[2]  # NaN or inf propagate
            finite = chk - chk == 0.0
        else:
            finite = False
        if not finite:
            self._reject(t, "handle_not_finite")
            r = HandleReading(estop=r.estop)
        self.reading = r
        if r.quit:
            self.quit = True
            self.stop()
        age = t - self.last_feedback
        if age > self._link_timeout and not self.link_lost:
            self.link_lost = True
            self._event(t, "link_lost", f"no feedback for {age:.3f} s; force ramped to zero")
        f_e = self.f_e_C if not self.link_lost else self._zero3
        if r.clutch != self._clutch:
            self._clutch = r.clutch
            self.scheme.set_clutch(r.clutch)
        fast = self.compiled
        if fast is not None:  # the same blocks as below, as one kernel
            if not fast.current():  # a block was replaced since the station opened
                from hydrohaptic.runtime.operator_kernel import CompiledOperatorPath

                fast = self.compiled = CompiledOperatorPath.build(self)
            if fast is not None:
                fast.tick(r.x, r.xd, f_e, age)
                return
        xr = self._x_range
        x_m, xd_m = self._x_m, self._xd_m
        x, xd = r.x, r.xd
        for i in self._axes_range:
            x_m[i] = x[i] * xr
            xd_m[i] = xd[i] * xr
        out = self.scheme.update(x_m, xd_m, f_e)
        self.command[:] = out.command
        self.guard.apply_into(out.f_fb, age, self.f_out)
        self.stiffness = out.stiffness
        self.device.render(self.f_out, self.stiffness)

    def command_tick(self, t: float) -> None:
        """Hello until paired, then the command."""
        self._now = t
        self.counter = (self.counter + 1) & 0xFF
        if self.paired is None:
            if int(round(t / self.cfg.command_period)) % 10 == 0:
                self._send(Hello("operator", self._nonce_o))
            return
        r = self.reading
        hx = (max(-1.0, min(1.0, r.x[0])), max(-1.0, min(1.0, r.x[1])),
              max(-1.0, min(1.0, r.x[2])))
        c = self.command
        self._send(make_command((c[0], c[1], c[2]), hx, r.enable, r.estop, r.reset,
                                self.scheme.mode == "position", r.tare))

    def heartbeat_tick(self, t: float) -> None:
        """Heartbeat."""
        self._now = t
        if self.paired is not None:
            self._send(Heartbeat(role=0))

    def log_tick(self, t: float) -> None:
        """Log the master state."""
        log = self.log
        if log is not None:
            xr = self.cfg.x_range
            K = self.stiffness if self.stiffness is not None else [0.0] * self.scheme.n
            self._recs.get(log, "/master/state", "x", "xd", "f_cmd", "stiffness")(
                t, [v * xr for v in self.reading.x], [v * xr for v in self.reading.xd],
                self.f_out, K)

    @property
    def machine_active(self) -> bool:
        """The machine reports motion enabled."""
        return bool(self.machine_state & S_ACTIVE)

    # ------------------------------------------------------------------ running

    def run(self, duration: float | None = None) -> LoopStats:
        """Run in wall-clock time."""
        self.loop = MultiRateLoop(self.cfg.base_period, self.tasks())
        return self.loop.run(duration=duration)

    def stop(self) -> None:
        """Stop a running loop after this tick."""
        if self.loop is not None:
            self.loop.stop()

    def run_simulated(self, duration: float, start: float = 0.0) -> None:
        """The same tasks in simulated time."""
        base = self.cfg.base_period
        run_ticks(base, self.tasks(), int(round(duration / base)),
                  start_tick=int(round(start / base)))

    def summary(self) -> dict[str, Any]:
        """Counts for the CLI's JSON output."""
        out: dict[str, Any] = {"session": self.session, "scheme": self.cfg.scheme,
                               "paired": self.paired is not None,
                               "counts": dict(sorted(self.counts.items())),
                               "force_limited": self.guard.limited,
                               "rtt_s": self.rtt}
        if self.loop is not None:
            out["loop"] = self.loop.stats.summary()
        dev_summary = getattr(self.device, "summary", None)
        if callable(dev_summary):  # a device's own counts (frames of a bridge, effects)
            out["device"] = dev_summary()
        return out
