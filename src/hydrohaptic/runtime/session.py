"""Both stations in one process, stepped in simulated time: the dry run of a live session.

A :class:`SimulatedSession` is the operator station and the machine station that the live
commands run (``hydrohaptic operator-station``, ``hydrohaptic machine-station``), the same
classes with the same tasks, safety gate, watchdog, arming and e-stop, stepped tick by tick
on one base clock (no sleeping) and joined by a datagram link that is either

* ``"memory"``: a :class:`~hydrohaptic.runtime.link.MemoryNetwork` (no sockets), or
* ``"udp"``: real UDP sockets on 127.0.0.1.

Impairments (delay, jitter, loss, duplication, blackouts) are the links'
:class:`~hydrohaptic.runtime.link.Impairment`, seeded and timed by the simulated clock, so
both transports give the same run; without impairment both give the same valve commands
to the bit (``tests/runtime/test_session.py``).

Each base tick runs, in order: the due datagrams of both links, the operator station's due
tasks, the machine station's due tasks (its base task steps a simulated machine), then the
caller's ``each(t)``. The period of every task is checked once, by
:func:`~hydrohaptic.runtime.loop.compute_n_ticks` (:class:`~hydrohaptic.runtime.loop.Task`).

:meth:`SimulatedSession.run_paced` runs the same ticks, in the same order, paced by the
wall clock (:class:`~hydrohaptic.runtime.loop.MultiRateLoop`: a person at a handle, the
browser view); the session's clock is then the loop's tick time, and an overrun skips
ticks (counted) rather than running them in a burst.

Example
-------
>>> from hydrohaptic.devices.virtual import SimMachine, VirtualHandle
>>> s = SimulatedSession(SimMachine("excavator-20t", env="none"), VirtualHandle(),
...                      scheme="rate-force")
>>> s.run(1.5)  # the virtual handle enables at 0.3 s and moves from 0.5 s
>>> s.machine.moved, s.machine.safety.session == s.operator.session
(True, True)
>>> s.close()
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

from hydrohaptic.devices.base import HandleDevice, MachineDevice
from hydrohaptic.machine import Machine
from hydrohaptic.runtime.link import (
    LOOPBACK,
    DatagramLink,
    Impairment,
    MemoryLink,
    MemoryNetwork,
    UdpLink,
)
from hydrohaptic.runtime.loop import LoopStats, MultiRateLoop, Task, compute_n_ticks
from hydrohaptic.runtime.machine_station import MachineStation, MachineStationConfig
from hydrohaptic.runtime.operator_station import OperatorStation, OperatorStationConfig
from hydrohaptic.runtime.secure import generate_key

#: Transports of a simulated session.
LINKS: tuple[str, ...] = ("memory", "udp")

#: The operator station's tasks that only read it (command, heartbeat, log) as defined
#: here, taken at import: a span's arrays stay the state of record across them
#: (:meth:`OperatorStation.span_view`).
_OWN_READERS = (OperatorStation.command_tick, OperatorStation.heartbeat_tick,
                OperatorStation.log_tick)


class SimulatedSession:
    """An operator station and a machine station joined by a link, in simulated time.

    Parameters
    ----------
    device : MachineDevice
        The machine side (a :class:`~hydrohaptic.devices.virtual.SimMachine`; its
        :meth:`~hydrohaptic.devices.base.MachineDevice.step` advances the plant one tick).
    handle : HandleDevice
        The operator side (e.g. an
        :class:`~hydrohaptic.devices.operator_model.OperatorModelHandle`).
    scheme : str
        Teleoperation scheme of the operator station.
    link : {"memory", "udp"}
    uplink, downlink : Impairment, optional
        Impairments of operator -> machine and machine -> operator datagrams.
    machine_config, operator_config : optional
        Station settings; the session sets the addresses (and the operator's scheme).
    machine : Machine, optional
        The machine description (default ``device.machine`` when it has one).
    log : LogWriter, optional
        Both stations write to it.
    force_source : ForceEstimator, optional
        The machine station's estimator (default from its config).
    key : bytes or "ephemeral" or None
        The stations' shared secret: by default a fresh random one for this session, so
        that the simulation runs the authenticated link of the live stations (handshake,
        sealed frames, replay window); None runs them unauthenticated (as ``--insecure``).
    on_machine_event, on_operator_event : callable(t, kind, detail), optional
        The stations' event sinks (besides their own ``events`` lists).
    compiled : bool
        The operator station's compiled 1 kHz path where it has twins
        (:mod:`hydrohaptic.runtime.operator_kernel`), and on the memory link its spans
        of base ticks in one call (:attr:`spans`); False: the Python blocks, tick by tick.

    Attributes
    ----------
    spans : bool
        :meth:`run` lets the operator station run its base ticks several at a time where
        nothing reaches or leaves either station between them
        (:meth:`OperatorStation.base_span`; memory link only). The same results to the
        bit; False: one tick at a time.
    """

    def __init__(self, device: MachineDevice, handle: HandleDevice, *, scheme: str,
                 link: str = "memory", uplink: Impairment | None = None,
                 downlink: Impairment | None = None,
                 machine_config: MachineStationConfig | None = None,
                 operator_config: OperatorStationConfig | None = None,
                 machine: Machine | None = None, log: Any | None = None,
                 force_source: Any | None = None, key: bytes | str | None = "ephemeral",
                 on_machine_event: Callable[[float, str, str], None] | None = None,
                 on_operator_event: Callable[[float, str, str], None] | None = None,
                 compiled: bool = True) -> None:
        if link not in LINKS:
            raise ValueError(f"link must be one of {', '.join(LINKS)}, got {link!r}")
        mcfg = machine_config if machine_config is not None else MachineStationConfig()
        ocfg = operator_config if operator_config is not None else OperatorStationConfig()
        if mcfg.base_period != ocfg.base_period:
            raise ValueError(f"the stations' base ticks differ: machine {mcfg.base_period} s, "
                             f"operator {ocfg.base_period} s")
        self.base = float(mcfg.base_period)
        self.k = 0
        self.link_kind = link
        m = machine if machine is not None else getattr(device, "machine", None)
        if key == "ephemeral":
            key = generate_key()
        if isinstance(key, str):
            raise ValueError(f"key must be bytes, None or 'ephemeral', got {key!r}")
        mcfg = replace(mcfg, listen=(LOOPBACK, 0), key=key,
                       machine=m.name if m is not None else mcfg.machine)
        ocfg = replace(ocfg, key=key)
        self.device = device
        self.handle = handle
        self.machine = MachineStation(mcfg, device=device, log=log, machine=m,
                                      force_source=force_source, on_event=on_machine_event)
        self.network = MemoryNetwork() if link == "memory" else None
        m_link = self._endpoint(downlink)
        self.machine.open(m_link)
        self.operator = OperatorStation(replace(ocfg, connect=m_link.address, scheme=scheme),
                                        handle, log=log, on_event=on_operator_event,
                                        compiled=compiled)
        o_link = self._endpoint(uplink)
        self.operator.open(o_link)
        self.links: tuple[DatagramLink, DatagramLink] = (o_link, m_link)
        self._tasks = [*self._checked(self.operator.tasks()), *self._checked(self.machine.tasks())]
        self.spans = bool(compiled) and link == "memory"
        self._n_operator = len(self.operator.tasks())
        #: Set False to stop stepping the operator station (it "dies").
        self.operator_alive = True
        #: The wall-clock loop of :meth:`run_paced` while it runs (else None).
        self.loop: MultiRateLoop | None = None
        self._halt = False

    def _endpoint(self, impairment: Impairment | None) -> DatagramLink:
        if self.network is not None:
            return MemoryLink(self.network, impairment=impairment, clock=self.now)
        return UdpLink((LOOPBACK, 0), impairment=impairment, clock=self.now)

    def _checked(self, tasks: list[Task]) -> list[tuple[Task, int]]:
        return [(t, compute_n_ticks(t.period, self.base)) for t in tasks]

    def now(self) -> float:
        """Simulated time, s."""
        return self.k * self.base

    def run(self, duration: float, each: Callable[[float], None] | None = None,
            before_machine: Callable[[float], None] | None = None,
            observers: Sequence[Task] = ()) -> None:
        """Step both stations for ``duration`` s (simulated).

        Parameters
        ----------
        duration : float
            s, rounded to base ticks.
        each : callable(t), optional
            Called after every tick.
        before_machine : callable(t), optional
            Called between the operator's and the machine's tasks (fault injection).
        observers : sequence of Task
            Run after the machine's tasks when due (traces, logs, progress); their periods
            are checked like the stations'.
        """
        schedule, period = self._schedule(self._checked(list(observers)))
        k_end = self.k + int(round(duration / self.base))
        # Spans only where nothing but the stations' own code runs inside them: no
        # callback each tick, no fault injection, no event sink (user code may read
        # either station at any tick); and only with the operator's compiled spans
        # (without them the machine's cannot batch either: a Python operator tick may
        # read the machine, so it is stepped up to each one)
        spans = (self._span_lengths(schedule, period)
                 if self.spans and each is None and before_machine is None
                 and self.machine._user_event is None and self.operator._user_event is None
                 and self.operator.span_runner() is not None else None)
        quiet = {task.fn for task in observers if not task.reads_stations}
        readers = {task.fn for task in observers if not task.writes_stations}
        try:
            self._run(schedule, period, spans, k_end, each, before_machine, quiet, readers)
        finally:
            if spans is not None:
                self.operator.span_sync()

    def _run(self, schedule: list[tuple[list[Any], list[Any]]], period: int,
             spans: list[int] | None, k_end: int, each: Callable[[float], None] | None,
             before_machine: Callable[[float], None] | None,
             quiet: set[Callable[[float], None]],
             readers: set[Callable[[float], None]]) -> None:
        """:meth:`run`'s ticks up to ``k_end`` (spans where ``spans`` gives them;
        ``quiet``: the observers that do not read the stations' state; ``readers``: those
        that read it and change none of it)."""
        o_link, m_link = self.links
        base = self.base
        op_base, m_base = self.operator.base_tick, self.machine.base_tick
        base_span, m_span = self.operator.base_span, self.machine.base_span
        span_sync = self.operator.span_sync
        m_quiet, m_after = self.machine.span_quiet, self.machine.base_tick_after
        # the phases at which something but the machine's own tasks reads the stations
        # (the operator's other tasks, observers): the span's state is synced first
        m_fns = {task.fn for task in self.machine.tasks()} | quiet
        reads = [bool(op_fns[1:]) or any(fn not in m_fns for fn in fns)
                 for op_fns, fns in schedule]
        # ... and where all of those only read it (the operator's command, heartbeat and
        # log tasks, observers that change nothing): the spans' arrays stay the state of
        # record after it (OperatorStation.span_view), not packed again
        op = self.operator
        # (the station's own functions, not a subclass's, an instance's or a patched one:
        # it may write; and it may have no __name__, a partial, or another, a lambda)
        own = {fn for fn in (op.command_tick, op.heartbeat_tick, op.log_tick)
               if getattr(fn, "__func__", None) in _OWN_READERS}
        views = [all(fn in own for fn in op_fns[1:])
                 and all(fn in m_fns or fn in readers for fn in fns)
                 for op_fns, fns in schedule]
        span_view = self.operator.span_view
        while self.k < k_end:
            k = self.k
            if spans is not None:
                m = min(spans[k % period], k_end - k)
                if (m > 1 and self.operator_alive and not o_link._queue
                        and not m_link.maybe_pending()):
                    # nothing in flight to either station, and until the span's last tick
                    # only the stations' base ticks: the two are independent until then
                    last = k + m - 1
                    i = i_m = k
                    while i <= last:  # the operator's: compiled where they need no Python
                        self.k = i
                        j = base_span(i, last + 1 - i, base)
                        if j == 0:
                            # a Python tick (a judgement and its on_done, an event sink)
                            # sees the machine where tick by tick leaves it: at tick i - 1
                            i_m = self._machine_ticks(i_m, i, m_span, m_base)
                            self.k = i
                            op_base(i * base)
                            j = 1
                        i += j
                    # the machine's up to the last (and the last's base tick too where the
                    # operator sends nothing in it): the plant's steps in one call
                    op_fns, fns = schedule[last % period]
                    with_last = len(op_fns) == 1
                    # where the operator sends in the last tick and the machine's ticks
                    # before it are plant steps only, those steps wait for the last base
                    # tick's receive and run with its step (MachineStation.base_tick_after)
                    after = not with_last and m_quiet(i_m, last - i_m, base)
                    if not after:
                        self._machine_ticks(i_m, last + 1 if with_last else last, m_span,
                                            m_base)
                    self.k = last  # the last tick's other tasks, the machine's, observers
                    t = last * base
                    if reads[last % period]:
                        if views[last % period]:
                            span_view()
                        else:
                            span_sync()
                    for fn in op_fns[1:]:
                        fn(t)
                    if after:
                        m_after(last, last - i_m, base)
                    for fn in fns[1:] if with_last or after else fns:
                        fn(t)
                    self.k = last + 1
                    continue
                span_sync()  # a tick the usual way next
            t = k * base
            if o_link._queue:  # impaired datagrams due now leave before either station runs
                o_link.poll()
            if m_link._queue:
                m_link.poll()
            op_fns, fns = schedule[k % period]
            if self.operator_alive:
                for fn in op_fns:
                    fn(t)
            if before_machine is not None:
                before_machine(t)
            for fn in fns:
                fn(t)
            if each is not None:
                each(t)
            self.k = k + 1

    def _machine_ticks(self, i: int, end: int, m_span: Callable[[int, int, float], int],
                       m_base: Callable[[float], None]) -> int:
        """The machine station's base ticks ``i .. end - 1`` of a span (the plant's steps
        in one call where :meth:`MachineStation.base_span` can); returns ``end``."""
        base = self.base
        while i < end:
            self.k = i
            j = m_span(i, end - i, base) if end - i > 1 else 0
            if j == 0:
                m_base(i * base)
                j = 1
            i += j
        return end

    def run_paced(self, duration: float | None = None, *, before: Sequence[Task] = (),
                  observers: Sequence[Task] = (), spin: float = 3e-4,
                  max_ticks_recorded: int = 1_000_000) -> LoopStats:
        """Step both stations in wall-clock time until ``duration`` s or :meth:`stop`.

        The ticks of :meth:`run` (due datagrams, operator, machine, observers), paced by
        a :class:`~hydrohaptic.runtime.loop.MultiRateLoop` at the base tick: the session's
        clock (:meth:`now`, the links' clock) is the loop's tick time, continuing from
        where the session stands. A tick that starts more than a base tick late is an
        overrun (``stats.overruns``; the missed ticks are skipped, not run in a burst).

        Parameters
        ----------
        duration : float, optional
            Wall-clock run time, s (default until :meth:`stop`).
        before : sequence of Task
            Run first in their ticks, before the links and the stations (input intake).
        observers : sequence of Task
            Run after the machine's tasks when due (snapshots, logs, step-time record).
        spin : float
            Spin before each deadline, s (:class:`~hydrohaptic.runtime.loop.MultiRateLoop`).
        max_ticks_recorded : int
            Size of the loop's period-error record.

        Returns
        -------
        LoopStats
            Ticks, overruns, skipped ticks, period errors (also ``self.loop.stats``).
        """
        o_link, m_link = self.links
        base = self.base
        k0 = self.k

        def clock(t_loop: float) -> None:
            self.k = k0 + int(round(t_loop / base))
            if self._halt:  # stop() before the loop had started
                loop.stop()

        def links(t: float) -> None:
            if o_link._queue:  # impaired datagrams due now leave before either station runs
                o_link.poll()
            if m_link._queue:
                m_link.poll()

        def on_session_clock(task: Task, every: int) -> Task:
            # the loop counts ticks from 0, the session (and the stations' phases) from k0
            fn = task.fn
            return Task(task.name, task.period, lambda t: fn(self.k * base),
                        offset=(task.offset - k0) % every)

        first = self._checked([*before, Task("links", base, links)])
        tasks = [Task("clock", base, clock),
                 *(on_session_clock(t, n) for t, n in
                   (*first, *self._tasks, *self._checked(list(observers))))]
        loop = MultiRateLoop(base, tasks, spin=spin, max_ticks_recorded=max_ticks_recorded)
        self.loop = loop
        try:
            return loop.run(duration=duration)
        finally:
            self.k = k0 + loop.stats.ticks + loop.stats.skipped

    def stop(self) -> None:
        """End :meth:`run_paced` after its current tick (callable from any thread, also
        before it has started: it then returns after its first tick)."""
        self._halt = True
        if self.loop is not None:
            self.loop.stop()

    def _span_lengths(self, schedule: list[tuple[list[Any], list[Any]]], period: int
                      ) -> list[int]:
        """Per phase of the schedule: the ticks from it on that :meth:`run` steps as one
        span (the machine's base ticks, then the operator's, :meth:`OperatorStation.
        base_span`, then the last tick's other tasks): a run of ticks where each station
        has only its base tick due and no observer looks, and the tick after it."""
        op_base, m_base = [self.operator.base_tick], [self.machine.base_tick]
        plain = [schedule[p][0] == op_base and schedule[p][1] == m_base
                 for p in range(period)]
        if not all(schedule[p][0][:1] == op_base and schedule[p][1][:1] == m_base
                   for p in range(period)):
            return [0] * period  # a station's base tick is not each tick's first
        out = []
        for p in range(period):
            n = 1
            while n < period and plain[(p + n - 1) % period]:
                n += 1
            out.append(n)
        return out

    def _schedule(self, observers: list[tuple[Task, int]]
                  ) -> tuple[list[tuple[list[Any], list[Any]]], int]:
        """Per phase of the least common multiple of the periods (ticks): the operator's
        due task functions, and the machine's then the observers', in declaration order."""
        tasks = [*self._tasks, *observers]
        period = math.lcm(*(every for _, every in tasks))
        n_op = self._n_operator
        table: list[tuple[list[Any], list[Any]]] = []
        for p in range(period):
            due = [(i, task.fn) for i, (task, every) in enumerate(tasks)
                   if (p - task.offset) % every == 0]
            table.append(([fn for i, fn in due if i < n_op], [fn for i, fn in due if i >= n_op]))
        return table, period

    def close(self) -> None:
        """Close both stations (valves neutral, links released)."""
        try:
            self.operator.close()
        finally:
            self.machine.close()
