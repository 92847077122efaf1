"""Machine-side and operator-side safety logic of the live runtime.

Machine side (:class:`MachineSafety`):

* **authentication** — with a station key (:mod:`hydrohaptic.runtime.secure`) only a key
  holder can pair and every frame must open under the session's keys and be fresh; a
  frame that does not is dropped and counted *before* any state below is touched.
* **pairing** — the first operator (the first key holder) that says hello owns the
  session; frames with another session id are rejected, and without a key frames from
  another address too (with a key a frame that opens under the session's keys is the
  operator's whatever its source address, which is not authenticated: the replies go
  to the address of the latest accepted frame). Another
  operator can pair only after the link has been lost for ``unpair_after`` s and the
  machine is not moving. With a key a hello proves nothing (it may be a copy, of this
  run or of one before a restart): the station answers it (an offer, :meth:`SecureChannel.offer
  <hydrohaptic.runtime.secure.SecureChannel.offer>`) and, while no operator has proved
  the key, pairs with it *provisionally*: another authenticated hello may replace that
  pairing, and the first session frame that opens under an offer's keys confirms it,
  with the address that frame came from. A confirmed session is replaced only as above
  (``unpair_after``), and only by a new pairing that is itself confirmed.
* **frame checks** — undecodable frames (length, magic, version, CRC, type), duplicated
  or reordered sequence numbers, stale frames (age above ``max_age`` relative to the
  smallest one-way delay seen), frozen or jumping rolling counters: rejected.
* **value checks** — a command with NaN, inf or a value out of range is rejected and the
  command becomes neutral at once: nothing is clamped to a limit.
* **watchdog** — no valid command for ``watchdog`` s (200 ms) -> motion disabled, valves
  neutral at the next control tick, event logged; motion resumes only when the operator
  releases and presses enable again with the handle centred.
* **enable / centring** — motion needs the enable (deadman) switch held; arming needs a
  rising edge of enable while the handle is centred (also at start).
* **e-stop** — a software e-stop (from the operator or the station) latches until an
  explicit reset, which is accepted only with enable released and the handle centred.

Every rejection and trip is counted (:attr:`MachineSafety.counts`) and reported through
the ``on_event(t, kind, detail)`` callback; rejection *events* are rate-limited per
reason (counts stay exact), so a flood of garbage cannot stall the loop with logging.

Operator side (:class:`ForceGuard`): the reflected force is bounded by the device
maximum; when feedback stops, the force ramps to zero within ``grace + ramp`` = 100 ms.

This is software. A real machine needs a wired emergency-stop chain that cuts the pilot
pressure / valve power outside any software (see docs/runtime.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from hydrohaptic.runtime.protocol import (
    S_ACTIVE,
    S_ESTOP,
    S_NEED_CENTRE,
    S_NEED_ENABLE,
    S_WATCHDOG,
    T_COMMAND,
    T_HEARTBEAT,
    T_HELLO,
    Command,
    Frame,
    Hello,
    ProtocolError,
)
from hydrohaptic.runtime.secure import SecureChannel

EventSink = Callable[[float, str, str], None]


def _no_event(t: float, kind: str, detail: str) -> None:
    return None


@dataclass(frozen=True)
class SafetyConfig:
    """Machine-side safety parameters.

    Attributes
    ----------
    watchdog : float
        Command watchdog, s (200 ms).
    max_age : float
        Largest accepted frame age above the smallest one-way delay seen, s.
    counter_max_step : int
        Largest accepted advance of the rolling counter (losses skip values).
    v_max : float
        Largest accepted tip-velocity component (rate mode), m/s.
    p_max : float
        Largest accepted tip-displacement component (position mode), m.
    centre_tol : float
        Handle counted as centred when every axis is within this fraction of its range.
    unpair_after : float
        Link-loss time after which another operator may pair, s.
    events_per_reason_per_s : int
        Rejection events logged per reason and second (counts are always exact).
    """

    watchdog: float = 0.2
    max_age: float = 0.1
    counter_max_step: int = 64
    v_max: float = 1.0
    p_max: float = 5.0
    centre_tol: float = 0.05
    unpair_after: float = 2.0
    events_per_reason_per_s: int = 20

    def __post_init__(self) -> None:
        for name in ("watchdog", "max_age", "v_max", "p_max", "centre_tol", "unpair_after"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"SafetyConfig.{name} must be finite and > 0, got {v}")
        if not 1 <= self.counter_max_step <= 127:
            raise ValueError("SafetyConfig.counter_max_step must be in 1..127")


def all_finite(v: Sequence[float]) -> bool:
    """Every value finite (``all(math.isfinite(x) ...)`` as a plain loop: half its time
    on the frames' path)."""
    isfinite = math.isfinite
    for x in v:
        if not isfinite(x):
            return False
    return True


_finite = all_finite

#: :func:`command_values` answers.
VALUES_OK, VALUES_NOT_FINITE, VALUES_OUT_OF_RANGE = 0, 1, 2


def command_values(v: Sequence[float], handle: Sequence[float], lim: float) -> int:
    """A command's values checked as the gate checks them, in one call:
    :data:`VALUES_NOT_FINITE` when a value of ``v`` or ``handle`` is not finite (first),
    else :data:`VALUES_OUT_OF_RANGE` when some ``|v_i| > lim`` or ``|handle_i| > 1``,
    else :data:`VALUES_OK` (``all_finite(v) and all_finite(handle)``, then
    ``_within(v, lim) and _within(handle, 1.0)``: four calls on the 100 Hz path)."""
    isfinite = math.isfinite
    for x in v:
        if not isfinite(x):
            return VALUES_NOT_FINITE
    for x in handle:
        if not isfinite(x):
            return VALUES_NOT_FINITE
    for x in v:
        if abs(x) > lim:
            return VALUES_OUT_OF_RANGE
    for x in handle:
        if abs(x) > 1.0:
            return VALUES_OUT_OF_RANGE
    return VALUES_OK


def _within(v: Sequence[float], lim: float) -> bool:
    """Every ``|x| <= lim`` (``not any(abs(x) > lim ...)``, as a plain loop)."""
    for x in v:
        if abs(x) > lim:
            return False
    return True


@dataclass
class Accepted:
    """The frame just accepted, or None; a ``reply`` asks the station to answer a hello:
    (session id, address, ``N_o``, ``N_m``) of the answer."""

    frame: Frame
    reply: tuple[int, tuple[str, int], bytes, bytes] | None = None


@dataclass
class MachineSafety:
    """Command gate of the machine station.

    Parameters
    ----------
    config : SafetyConfig
    on_event : callable(t, kind, detail)
        Receives every trip and (rate-limited) rejection.

    Example
    -------
    >>> from hydrohaptic.runtime.protocol import Hello, Command, encode
    >>> s = MachineSafety()
    >>> addr = ("127.0.0.1", 9)
    >>> _ = s.receive(encode(Hello(), session=5, seq=1, t=0.0, counter=0), addr, 0.0)
    >>> _ = s.receive(encode(Command(enable=False), session=5, seq=2, t=0.01, counter=1),
    ...               addr, 0.01)
    >>> _ = s.receive(encode(Command(v=(0.1, 0, 0), enable=True), session=5, seq=3, t=0.02,
    ...               counter=2), addr, 0.02)
    >>> s.tick(0.02), s.motion(0.02)
    (True, ('rate', (0.1, 0.0, 0.0)))
    >>> s.tick(0.3)   # no command for 280 ms: the watchdog trips
    False
    """

    config: SafetyConfig = field(default_factory=SafetyConfig)
    on_event: EventSink = _no_event
    channel: SecureChannel = field(default_factory=lambda: SecureChannel(None, "machine"))

    def __post_init__(self) -> None:
        self.counts: dict[str, int] = {}
        self.session: int | None = None
        self.peer: tuple[str, int] | None = None
        self.last_seq = -1
        self.last_counter: int | None = None
        self.offset: float = math.inf
        self.last_valid = -math.inf
        self.watchdog_tripped = False
        self.estop_latched = False
        self.active = False
        self.prev_enable = True  # arming needs a rising edge of enable
        self.centred = False
        self.enable = False
        self.command: Command | None = None
        #: Paired on a hello alone (keyed link): no session frame has confirmed it yet.
        self.provisional = False
        self._event_window: dict[str, tuple[int, int]] = {}

    # ------------------------------------------------------------------ bookkeeping

    def _count(self, kind: str) -> None:
        self.counts[kind] = self.counts.get(kind, 0) + 1

    def _trip(self, t: float, kind: str, detail: str) -> None:
        self._count(kind)
        self.on_event(t, kind, detail)

    def reject(self, t: float, reason: str, detail: str = "") -> None:
        """Count a rejection (and log it, rate-limited per reason)."""
        self._count("rejected")
        self._count("rejected:" + reason)
        self._limited(t, reason, "rejected", f"{reason}: {detail}" if detail else reason)

    def _limited(self, t: float, reason: str, kind: str, detail: str) -> None:
        """Log an event of ``kind``, at most ``events_per_reason_per_s`` a second for
        ``reason`` (then one ``rejections_suppressed`` event with the remainder)."""
        second = int(math.floor(t)) if math.isfinite(t) else 0
        w_sec, n = self._event_window.get(reason, (second, 0))
        if w_sec != second:
            if n > self.config.events_per_reason_per_s:
                self.on_event(t, "rejections_suppressed",
                              f"{reason}: {n - self.config.events_per_reason_per_s} "
                              f"more in second {w_sec}")
            w_sec, n = second, 0
        n += 1
        self._event_window[reason] = (w_sec, n)
        if n <= self.config.events_per_reason_per_s:
            self.on_event(t, kind, detail)

    @property
    def rejected_total(self) -> int:
        """All rejections so far."""
        return self.counts.get("rejected", 0)

    def state_flags(self) -> int:
        """``S_*`` flags for feedback and heartbeats."""
        f = 0
        if self.active:
            f |= S_ACTIVE
        if self.estop_latched:
            f |= S_ESTOP
        if self.watchdog_tripped:
            f |= S_WATCHDOG
        if not self.active and not self.centred:
            f |= S_NEED_CENTRE
        if not self.active:
            f |= S_NEED_ENABLE
        return f

    # ------------------------------------------------------------------ control

    def estop(self, t: float, reason: str) -> None:
        """Latch the software e-stop (from the station itself, e.g. a sensor fault)."""
        if not self.estop_latched:
            self.estop_latched = True
            self._trip(t, "estop", reason)
        self._disarm()

    def fault(self, t: float, kind: str, detail: str) -> None:
        """A station-side fault (e.g. stale sensors): disarm and log; re-enable to move."""
        if self.active or self.command is not None:
            self._trip(t, kind, detail)
        else:
            self._count(kind)
        self._disarm()

    def _disarm(self) -> None:
        self.active = False
        self.command = None
        self.prev_enable = True

    def tick(self, t: float) -> bool:
        """Run the watchdog at time ``t`` (s); True when motion is allowed."""
        if (self.session is not None and not self.watchdog_tripped
                and t - self.last_valid > self.config.watchdog):
            self.watchdog_tripped = True
            was = self.active
            self._disarm()
            self._trip(t, "watchdog",
                       f"no valid command for {t - self.last_valid:.3f} s "
                       f"(limit {self.config.watchdog:.3f} s); valves neutral"
                       + ("" if was else " (was not moving)"))
        return self.active and not self.estop_latched

    def motion(self, t: float) -> tuple[str, tuple[float, float, float]] | None:
        """The command to execute at ``t``: ("rate" | "position", vector) or None (neutral)."""
        if not self.tick(t) or self.command is None:
            return None
        mode = "position" if self.command.position else "rate"
        return mode, self.command.v

    # ------------------------------------------------------------------ input

    def receive(self, raw: bytes, addr: tuple[str, int], t: float) -> Accepted | None:
        """Check one datagram received at ``t`` (s, machine clock). Never raises.

        Returns
        -------
        Accepted or None
            None when the datagram was rejected (and counted).
        """
        try:
            frame = self.channel.open(raw)
        except ProtocolError as exc:
            self.reject(t, exc.reason, str(exc))
            return None
        except Exception as exc:  # pragma: no cover - decode raises ProtocolError only
            self.reject(t, "bad_frame", repr(exc))
            return None
        if frame.type not in (T_HELLO, T_COMMAND, T_HEARTBEAT):
            self.reject(t, "unexpected_type", f"type {frame.type}")
            return None
        if not math.isfinite(frame.t):
            self.channel.confirmed = None
            self.reject(t, "bad_time", "non-finite send time")
            return None
        if frame.type != T_HELLO and (self.provisional or self.channel.confirmed is not None) \
                and not self._confirm(frame, addr, t):
            return None
        if frame.type == T_HELLO:
            return self._hello(frame, addr, t)
        if self.session is None:
            self.reject(t, "not_paired", f"session {frame.session}")
            return None
        if frame.session != self.session:
            self.reject(t, "wrong_session", f"session {frame.session}, paired {self.session}")
            return None
        if addr != self.peer and not self.channel.authenticated:
            self.reject(t, "wrong_source", f"{addr}, paired {self.peer}")
            return None
        if frame.seq <= self.last_seq:
            self.reject(t, "duplicate" if frame.seq == self.last_seq else "reordered",
                        f"seq {frame.seq}, last {self.last_seq}")
            return None
        delay = t - frame.t
        if delay < self.offset:
            self.offset = delay
        age = delay - self.offset
        if age > self.config.max_age:
            self.reject(t, "stale", f"age {age * 1e3:.1f} ms")
            return None
        if addr != self.peer:
            # with a key: the paired operator's own fresh frame (it opened under the
            # session's keys), a source address proves nothing and binds nothing: the
            # replies go to the address of the latest such frame (a copy raced ahead of
            # the original from elsewhere redirects one reply, as dropping it would)
            self.peer = addr
        if frame.type == T_HEARTBEAT:
            self.last_seq = frame.seq
            return Accepted(frame)
        return self._command(frame, t)

    def _may_pair(self, t: float) -> bool:
        """No confirmed session, or its link lost for ``unpair_after`` s with the machine
        still."""
        return self.session is None or self.provisional or (
            t - self.last_valid > self.config.unpair_after and not self.active)

    def _hello(self, frame: Frame, addr: tuple[str, int], t: float) -> Accepted | None:
        ch = self.channel
        if self.session == frame.session and addr == self.peer:  # repeated: answer again
            return Accepted(frame, (frame.session, addr, ch.nonce_o, ch.nonce_m))
        if not self._may_pair(t):
            self.reject(t, "pairing_refused",
                        f"session {frame.session} from {addr}; paired {self.session}")
            return None
        assert isinstance(frame.msg, Hello)
        nonce_o = frame.msg.nonce
        try:
            if not ch.authenticated:  # no keys to derive: paired on the hello
                self._pair(frame.session, addr, frame.seq, t - frame.t, t)
                return Accepted(frame, (frame.session, addr, b"", b""))
            nonce_m = ch.offer(nonce_o, frame.session, t - frame.t)  # a spent N_o: replayed
        except ProtocolError as exc:
            self.reject(t, exc.reason, str(exc))
            return None
        if self.session is None or self.provisional:
            # nobody has proved the key yet: pair on this hello until a session frame
            # confirms it (another hello may replace it meanwhile)
            ch.install(nonce_o)
            self._pair(frame.session, addr, frame.seq, t - frame.t, t)
            self.provisional = True
        # else: a confirmed session whose link is lost: answered only, pairs at its first
        # session frame (_confirm), so that a copied hello cannot end the session
        return Accepted(frame, (frame.session, addr, nonce_o, nonce_m))

    def _confirm(self, frame: Frame, addr: tuple[str, int], t: float) -> bool:
        """A session frame that opened under the provisional pairing's keys or under an
        offer's: its sender holds the key and sent that hello. Confirm the pairing (with
        the frame's address); False (counted ``pairing_refused``) where a confirmed
        session may not be replaced now."""
        ch = self.channel
        nonce_o = ch.confirmed
        if nonce_o is None:  # the provisional pairing's own keys
            if frame.session == self.session:
                ch.spend()
                self.provisional = False
            return True
        if not self._may_pair(t):
            ch.confirmed = None
            self.reject(t, "pairing_refused",
                        f"session {frame.session} from {addr}; paired {self.session}")
            return False
        offset = ch.offer_data(nonce_o)
        ch.promote(nonce_o)
        self._pair(frame.session, addr, -1, min(offset, t - frame.t), t)
        self.provisional = False
        return True

    def _pair(self, session: int, addr: tuple[str, int], seq: int, offset: float,
              t: float) -> None:
        detail = f"session {session} from {addr[0]}:{addr[1]}"
        if self.provisional:  # a provisional pairing replaced: hellos may come in a flood
            self._count("paired")
            self._limited(t, "paired_provisional", "paired", detail)
        else:
            self._trip(t, "paired", detail)
        self.session = session
        self.peer = addr
        self.last_seq = seq
        self.last_counter = None
        self.offset = offset
        self.last_valid = t
        self.watchdog_tripped = False
        self._disarm()

    def _command(self, frame: Frame, t: float) -> Accepted | None:
        cmd = frame.msg
        assert isinstance(cmd, Command)
        if self.last_counter is not None:
            step = (frame.counter - self.last_counter) % 256
            if step == 0:
                self.last_seq = frame.seq
                self.reject(t, "frozen_counter", f"counter {frame.counter}")
                return None
            if step > self.config.counter_max_step:
                self.last_seq = frame.seq
                self.last_counter = frame.counter
                self.reject(t, "counter_jump", f"counter {frame.counter} after step {step}")
                return None
        self.last_seq = frame.seq
        self.last_counter = frame.counter
        lim = self.config.p_max if cmd.position else self.config.v_max
        bad = command_values(cmd.v, cmd.handle, lim)
        if bad == VALUES_NOT_FINITE:
            self.command = None  # neutral at once, never a clamped value
            self.reject(t, "not_finite", f"v={cmd.v} handle={cmd.handle}")
            return None
        if bad != VALUES_OK:
            self.command = None
            self.reject(t, "out_of_range", f"v={cmd.v} (limit {lim}) handle={cmd.handle}")
            return None
        # a valid command
        self.last_valid = t
        if self.watchdog_tripped:
            self.watchdog_tripped = False
            self._trip(t, "link_restored", "valid commands again; re-enable to move")
        self.centred = _within(cmd.handle, self.config.centre_tol)  # finite (above)
        self.enable = cmd.enable
        if cmd.estop:
            self.estop(t, "operator e-stop")
        if cmd.reset and self.estop_latched:
            if not cmd.enable and self.centred:
                self.estop_latched = False
                self._trip(t, "estop_reset", "reset by the operator; re-enable to move")
            else:
                self._trip(t, "reset_refused", "release enable and centre the handle to reset")
        if self.estop_latched:
            self._disarm()
            return Accepted(frame)
        if not cmd.enable:
            if self.active:
                self._trip(t, "deadman", "enable released; valves neutral")
            self.active = False
            self.command = None
            self.prev_enable = False
            return Accepted(frame)
        if not self.active:
            if not self.prev_enable and self.centred:
                self.active = True
                self._trip(t, "armed", "enable pressed with the handle centred")
            else:
                self._count("arm_refused")
                self.prev_enable = True
                return Accepted(frame)
        self.prev_enable = True
        self.command = cmd
        return Accepted(frame)


class ForceGuard:
    """Operator-side force bound and link-loss ramp.

    Parameters
    ----------
    f_max : float or sequence of float
        Device force limit per axis, N (scalar: every axis).
    n : int
        Number of axes.
    grace : float
        Feedback gap tolerated at full force, s.
    ramp : float
        Linear ramp from full force to zero after the grace, s (grace + ramp = 100 ms).

    Example
    -------
    >>> g = ForceGuard(10.0, 2)
    >>> g.apply([50.0, -3.0], age=0.0)
    [10.0, -3.0]
    >>> g.apply([5.0, 5.0], age=0.1)
    [0.0, 0.0]
    """

    def __init__(self, f_max: float | Sequence[float], n: int, grace: float = 0.03,
                 ramp: float = 0.07) -> None:
        fm = [float(f_max)] * n if isinstance(f_max, int | float) else [float(v) for v in f_max]
        if len(fm) != n or not all(math.isfinite(v) and v > 0.0 for v in fm):
            raise ValueError(f"f_max must be {n} finite values > 0, got {f_max}")
        if not (grace >= 0.0 and ramp > 0.0):
            raise ValueError("grace must be >= 0 and ramp > 0")
        self.f_max = fm
        self.n = n
        self.grace = grace
        self.ramp = ramp
        self.limited = 0
        self.rejected = 0

    def scale(self, age: float) -> float:
        """Force scale 0..1 for a feedback age (s since the last valid feedback)."""
        if not math.isfinite(age) or age >= self.grace + self.ramp:
            return 0.0
        if age <= self.grace:
            return 1.0
        return 1.0 - (age - self.grace) / self.ramp

    def apply(self, f: Sequence[float], age: float) -> list[float]:
        """Bounded, ramped force per axis, N; non-finite input gives zero force."""
        out = [0.0] * self.n
        self.apply_into(f, age, out)
        return out

    def apply_into(self, f: Sequence[float], age: float, out: list[float]) -> None:
        """:meth:`apply` written into ``out`` (n floats; the 1 kHz path)."""
        n = self.n
        if len(f) != n:
            self.rejected += 1
            for i in range(n):
                out[i] = 0.0
            return
        s = 1.0 if 0.0 <= age <= self.grace else self.scale(age)
        f_max = self.f_max
        bad = 0.0  # inf * 0 and NaN * 0 are NaN
        for i in range(n):
            v = f[i]
            bad += v * 0.0
            fm = f_max[i]
            if v > fm or v < -fm:
                self.limited += 1
                v = fm if v > 0.0 else -fm
            out[i] = v * s
        if bad != 0.0 and not (bad == 0.0):  # NaN: a non-finite input, zero force
            self.rejected += 1
            for i in range(n):
                out[i] = 0.0
