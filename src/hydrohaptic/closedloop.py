"""Closed-loop teleoperation in simulation: the live stations stepped in simulated time.

The loop of design.md section 1 is the runtime's own pair of stations
(:class:`~hydrohaptic.runtime.session.SimulatedSession`): a simulated operator and passive
hand on a master model (:class:`~hydrohaptic.devices.operator_model.OperatorModelHandle`)
are the operator station's handle, and the simulated hydraulic machine
(:class:`~hydrohaptic.devices.virtual.SimMachine`) is the machine station's device. What
runs here is what runs on the machine: the same protocol frames, safety gate (pairing,
arming, watchdog, e-stop), coordinated control, force estimator and feedback guard.

=======================  ==========  =====================================================
block                    rate        what it does
=======================  ==========  =====================================================
operator + hand          1 kHz       a simulated operator (:mod:`hydrohaptic.operator`)
                                     sets the intended handle position; the passive hand
                                     pushes the handle towards it
master + scheme          1 kHz       :class:`~hydrohaptic.master.MaglevMaster` and the
                                     named :class:`~hydrohaptic.teleop.Scheme` (operator
                                     station): command, feedback force, stiffness
uplink                   1 kHz       commands, operator -> machine (``uplink_rate``)
machine controller       100 Hz      coordinated control (machine station) -> valve
                                     commands, held until the next call
force estimate           100 Hz      endpoint force from the cylinder pressures
                                     (:mod:`hydrohaptic.estimation.force`), half a period
                                     after control; never the truth
downlink                 100 Hz      feedback frames, machine -> operator
plant                    1 kHz       :class:`hydrohaptic.sim.Plant` (MuJoCo + hydraulics)
=======================  ==========  =====================================================

Every period must be an integer multiple of the base tick
(:func:`~hydrohaptic.runtime.loop.compute_n_ticks`, refused before the loop starts). All
randomness (sensor noise, operator, link) is seeded, so a run is a pure function of its
arguments, on either link (``link="memory"`` or ``"udp"``).

Sign convention (as :mod:`hydrohaptic.teleop`): ``f_e`` is the force the machine applies
**on** the environment, in the cabin frame (:func:`hydrohaptic.estimation.force.cabin_force`).

Example
-------
>>> import hydrohaptic as hh
>>> from hydrohaptic.closedloop import run_closed_loop
>>> s = run_closed_loop(hh.load_machine("excavator-20t"), scheme="rate-stiffness",
...                     env="wall", duration=0.2)
>>> s["sim_time_s"], s["scheme"]
(0.2, 'rate-stiffness')
"""

from __future__ import annotations

import gc
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from hydrohaptic.devices.operator_model import OperatorModelHandle
from hydrohaptic.devices.virtual import SimMachine
from hydrohaptic.estimation.force import cabin_force
from hydrohaptic.kinematics_fast import FastPose
from hydrohaptic.machine import Machine
from hydrohaptic.master import GimbalJoystick, MaglevMaster, MasterDevice
from hydrohaptic.operator import (
    ForceTargetOperator,
    Intent,
    Observation,
    PassiveHand,
    ReachOperator,
    subject,
)
from hydrohaptic.runtime.link import Impairment
from hydrohaptic.runtime.loop import Task, compute_n_ticks
from hydrohaptic.runtime.machine_station import MachineStationConfig
from hydrohaptic.runtime.operator_station import OperatorStationConfig
from hydrohaptic.runtime.safety import SafetyConfig
from hydrohaptic.runtime.session import LINKS, SimulatedSession
from hydrohaptic.sim.environments import EnvironmentSpec
from hydrohaptic.teleop import SCHEME_NAMES, make_scheme, scheme_spec
from hydrohaptic.teleop.axes import AxisMap
from hydrohaptic.teleop.registry import DEFAULTS as SCHEME_DEFAULTS

if TYPE_CHECKING:
    from hydrohaptic.estimation.identification import Identification


FloatArray = NDArray[np.float64]

#: Simulated operator tasks (``--operator``).
OPERATORS: tuple[str, ...] = ("force-target", "reach", "press", "hands-off")

#: Master axes -> (cabin axis, sign) of a master with fewer than three axes: a 2-axis
#: joystick drives reach (cabin x) and height (cabin z), the task axis of the trials.
DEFAULT_AXES: dict[int, tuple[tuple[int, float], ...]] = {1: ((2, 1.0),),
                                                          2: ((0, 1.0), (2, 1.0))}

#: Options :func:`run_closed_loop` accepts besides the scheme's own gains.
LOOP_OPTIONS: dict[str, Any] = {
    "subject": "nominal",          # operator.SUBJECTS name
    "target_force": -1.0e4,        # N, f_e convention along the task axis (-: press down)
    "task_axis": 2,                # master/cabin axis of force-target and press (2: z)
    "press": 2.0e-3,               # m, handle target of the "press" operator (along -z)
    "reach_offset": (1.0, 0.0, 0.5),  # m, cabin frame, target of "reach" from the start
    "master_rate": 1000.0,         # Hz (the stations' base tick)
    "controller_rate": 100.0,      # Hz (coordinated control + estimate + feedback)
    "uplink_rate": 100.0,          # Hz, commands operator -> machine (the station's)
    "trace_rate": 100.0,           # Hz, samples kept for the summary's task metrics
    "jitter": 0.0,                 # s, extra delay uniform in [0, jitter], each datagram
    "loss": 0.0,                   # probability a datagram is lost
    "duplicate": 0.0,              # probability a datagram is sent twice
    "link": "memory",              # "memory" or "udp" (loopback sockets)
    "watchdog": 0.2,               # s without a valid command -> valves neutral
    "K_servo": 1.5,                # 1/s, tip servo gain of position schemes
    "v_tip_max": 1.0,              # m/s
    "rows": None,                  # cabin rows commanded; default the scheme's axes
    "master": "maglev",            # "maglev", "gimbal" or a MasterDevice (1 kHz)
    "axes": None,                  # master axis -> (cabin axis, sign); default identity
                                   # (3 axes) or DEFAULT_AXES (a 2-axis master)
    "master_damping": 5.0,         # N s/m rendered by the maglev (all schemes)
    "master_stiffness": None,      # N/m; default the scheme's K_nom
    "estimator_cutoff": 20.0,      # Hz, low-pass of the quasi-static force estimate
    "params": None,                # PARAMS.toml (hydrohaptic identify) or Identification:
                                   # the identified model's estimate (IdentifiedForce)
                                   # instead of the quasi-static one
    "tare": True,                  # zero the force estimate at the start (free air)
    "env_params": None,            # dict of EnvironmentSpec fields (K_e, B_e, m_l, ...)
    "q0": None,                    # initial joint angles, rad (default working pose)
    "window": 3.0,                 # s, windows of the oscillation metric
    "freeze_gc": True,             # gc.freeze() before the run: the collector skips the
                                   # objects that exist at the start (p99 of the 1 kHz step)
    "compiled": True,              # the operator station's 1 kHz path as one compiled
                                   # kernel where it has twins (runtime.operator_kernel),
                                   # and on the memory link the session's spans of ticks
                                   # in compiled calls (runtime.operator_span; both equal
                                   # to the bit); False: the Python blocks, tick by tick
}


class HeldOperator:
    """A passive hand held at a constant intended handle position (seed 000's 1-D model:
    ``x_des`` a step at t = 0). ``press`` and ``hands-off`` are this with x_des != 0 / 0.
    """

    def __init__(self, hand: PassiveHand, x_des: Sequence[float]) -> None:
        self.hand = hand
        self.x_des = [float(v) for v in x_des]
        self._intent = Intent(list(self.x_des), [0.0] * len(self.x_des), None, True, False)
        self.done = False
        self.rejected = 0

    def step(self, obs: Observation) -> Intent:
        """Always the same intent."""
        return self._intent

    def update(self, obs: Observation) -> Intent:
        """As :meth:`step` (the intent is the operator's own already)."""
        return self._intent


# ---------------------------------------------------------------------------------------
# the loop
# ---------------------------------------------------------------------------------------


@dataclass
class Trace:
    """Samples kept at ``trace_rate`` (lists of floats; vectors are cabin x/y/z or master
    axes). ``f_true`` is the truth f_e (simulated runs only, never fed back)."""

    t: list[float] = field(default_factory=list)
    x_m: list[list[float]] = field(default_factory=list)
    x_des: list[list[float]] = field(default_factory=list)
    f_fb: list[list[float]] = field(default_factory=list)
    stiffness: list[list[float]] = field(default_factory=list)
    f_est: list[list[float]] = field(default_factory=list)
    f_true: list[list[float]] = field(default_factory=list)
    p_tip: list[list[float]] = field(default_factory=list)
    u: list[list[float]] = field(default_factory=list)
    in_contact: list[bool] = field(default_factory=list)

    def array(self, name: str) -> FloatArray:
        """A field as a numpy array."""
        return np.asarray(getattr(self, name), dtype=float)


class ClosedLoop:
    """The assembled loop; :meth:`run` steps it, :meth:`summary` reports.

    Parameters are those of :func:`run_closed_loop`. The stations are
    ``session.operator`` and ``session.machine``.
    """

    def __init__(
        self,
        machine: Machine,
        *,
        scheme: str,
        operator: str = "force-target",
        env: str | EnvironmentSpec = "none",
        delay: float = 0.0,
        seed: int = 0,
        **options: Any,
    ) -> None:
        if scheme not in SCHEME_NAMES:
            # make_scheme accepts any COMMAND-FEEDBACK pair; insist on a valid one
            try:
                make_scheme(scheme)
            except ValueError as exc:
                raise ValueError(f"unknown scheme {scheme!r}; named schemes: "
                                 f"{', '.join(SCHEME_NAMES)}") from exc
        if operator not in OPERATORS:
            raise ValueError(f"unknown operator {operator!r}; known: {', '.join(OPERATORS)}")
        if not (math.isfinite(delay) and delay >= 0.0):
            raise ValueError(f"delay must be finite and >= 0 s, got {delay!r}")
        if int(seed) != seed or seed < 0:  # numpy's "expected non-negative integer" named neither
            raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
        loop_opts = {k: options.pop(k) for k in list(options) if k in LOOP_OPTIONS}
        unknown = set(options) - set(SCHEME_DEFAULTS)
        if unknown:
            raise ValueError(f"unknown option(s) {sorted(unknown)}; loop options: "
                             f"{sorted(LOOP_OPTIONS)}; scheme gains: {sorted(SCHEME_DEFAULTS)}")
        o = {**LOOP_OPTIONS, **loop_opts}
        if o["link"] not in LINKS:
            raise ValueError(f"link must be one of {', '.join(LINKS)}, got {o['link']!r}")
        self.options = o
        self.scheme_params = {**SCHEME_DEFAULTS, **options}
        self.scheme_name = scheme
        self.operator_name = operator
        self.delay = float(delay)
        self.seed = int(seed)
        self.machine = machine

        if isinstance(env, str) and o["env_params"]:
            env = EnvironmentSpec(name=env, **o["env_params"])
        self.device = SimMachine(machine, env=env, seed=seed,
                                 q0=None if o["q0"] is None else np.asarray(o["q0"], dtype=float))
        self.plant = self.device.plant
        dt = self.plant.dt
        self.dt = dt
        self.n_master = compute_n_ticks(1.0 / o["master_rate"], dt)
        if self.n_master != 1:
            raise ValueError("the master, hand and operator run on every base tick "
                             f"(master_rate = 1/dt = {1.0 / dt:g} Hz), got "
                             f"{o['master_rate']!r} Hz")
        self.n_ctrl = compute_n_ticks(1.0 / o["controller_rate"], dt)
        self.n_up = compute_n_ticks(1.0 / o["uplink_rate"], dt)
        self.n_trace = compute_n_ticks(1.0 / o["trace_rate"], dt)
        if not (math.isfinite(o["watchdog"]) and o["watchdog"] > 0.0):
            raise ValueError(f"watchdog must be > 0 s, got {o['watchdog']!r}")

        # the operator side: master, scheme (for its axes and mode), operator, hand
        self.master = self._make_master()
        n_m = self.master.dof
        axes_opt = o["axes"]
        if axes_opt is None:
            axes = AxisMap.identity(3) if n_m == 3 else AxisMap(DEFAULT_AXES.get(n_m, ()))
        else:
            axes = axes_opt if isinstance(axes_opt, AxisMap) else AxisMap(
                tuple((int(j), float(sg)) for j, sg in axes_opt))
        if axes.n != n_m:
            raise ValueError(f"axes: {axes.n} master axes mapped, the master has {n_m}")
        probe_scheme = make_scheme(scheme, axes=axes, rate_hz=1.0 / dt, **options)
        self.mode = probe_scheme.mode
        self.axes = probe_scheme.axes
        task = int(o["task_axis"])
        if task not in (0, 1, 2):
            raise ValueError(f"task_axis must be 0, 1 or 2, got {task!r}")
        driven = [i for i, (j, _) in enumerate(self.axes.axes) if j == task]
        if not driven and operator in ("force-target", "press"):
            raise ValueError(f"task_axis {task}: no master axis drives cabin axis {task} "
                             f"(axes {self.axes.axes})")
        #: The master axis that drives the task's cabin axis.
        self.task_master_axis = driven[0] if driven else 0
        self.pose = FastPose(machine)
        self.meas = self.device.meas
        self.p0_C = self.pose.tip_cabin(self.meas.q)
        self._make_operator()
        self.handle = OperatorModelHandle(self.op, self.master, to_master=self.axes.to_master,
                                          sees_tip=isinstance(self.op, ReachOperator),
                                          t_enable=2.0 / o["uplink_rate"])
        rows = tuple(o["rows"]) if o["rows"] is not None else self.axes.rows
        ranges = {lim.upper for lim in self.master.limits} | {-lim.lower
                                                             for lim in self.master.limits}
        if len(ranges) != 1:
            raise ValueError("the master's axes must share one symmetric range (the handle "
                             f"is a fraction of it), got {self.master.limits}")
        self.rows = rows
        ident = None
        if o["params"] is not None:
            from hydrohaptic.estimation.params import read_params

            ident = (read_params(Path(o["params"])) if isinstance(o["params"], str | Path)
                     else o["params"])
        self.ident: Identification | None = ident
        mcfg = MachineStationConfig(
            plant="sim", base_period=dt, control_period=self.n_ctrl * dt,
            safety=SafetyConfig(watchdog=float(o["watchdog"])),
            v_tip_max=float(o["v_tip_max"]), K_servo=float(o["K_servo"]), rows=rows,
            estimator_cutoff=float(o["estimator_cutoff"]), tare=bool(o["tare"]))
        force = None
        if ident is not None:
            from hydrohaptic.estimation.identified_force import IdentifiedForce

            force = IdentifiedForce(machine, self.device.valve_names, ident,
                                    mcfg.tare_s if o["tare"] else 0.0, dt=mcfg.control_period)
        ocfg = OperatorStationConfig(scheme_params=dict(options), axes=self.axes.axes,
                                     base_period=dt,
                                     command_period=self.n_up * dt,
                                     x_range=self.master.limits[0].upper)
        imp = dict(delay=self.delay, jitter=float(o["jitter"]), loss=float(o["loss"]),
                   duplicate=float(o["duplicate"]))
        impaired = any(v > 0.0 for v in imp.values())
        self.session = SimulatedSession(
            self.device, self.handle, scheme=scheme, link=str(o["link"]),
            uplink=Impairment(**imp, seed=2 * self.seed + 1) if impaired else None,
            downlink=Impairment(**imp, seed=2 * self.seed + 2) if impaired else None,
            machine_config=mcfg, operator_config=ocfg, machine=machine, force_source=force,
            compiled=bool(o["compiled"]))
        self.scheme = self.session.operator.scheme
        self.state = self.handle.state
        self.trace = Trace()
        self.done_at: float | None = None
        self.f_true_at_stop: list[float] | None = None
        self.f_est_at_stop: list[float] | None = None
        self.wall_time = 0.0

    # ---------------------------------------------------------------- construction

    @property
    def tick(self) -> int:
        """Base ticks run."""
        return self.session.k

    @property
    def estimator(self) -> Any:
        """The machine station's force estimator."""
        return self.session.machine.force_source

    @property
    def estimator_name(self) -> str:
        """What feeds the endpoint force back (logs and summaries)."""
        if self.ident is not None:
            return f"identified {self.ident.model} model (IdentifiedForce)"
        return "interim quasi-static from pressures (QuasiStaticForce)"

    def _options_json(self) -> dict[str, Any]:
        """The options for a log's metadata: ``params`` as the PARAMS.toml text (a path
        or an Identification alike), so that the log reproduces the run."""
        o = dict(self.options)
        if self.ident is not None:
            from hydrohaptic.estimation.params import params_toml

            o["params"] = params_toml(self.ident)
        return o

    def _make_master(self) -> MasterDevice:
        """The ``master`` option: a MasterDevice (its impedance as built), ``"maglev"`` (3
        axes, ``master_damping``, ``master_stiffness`` or the scheme's K_nom) or
        ``"gimbal"`` (seed 001's 2-axis joystick, its own PD spring)."""
        o, rate = self.options, 1.0 / self.dt
        m = o["master"]
        if isinstance(m, MasterDevice):
            if abs(m.rate_hz - rate) > 1e-9 * rate:
                raise ValueError(f"master: steps at {m.rate_hz:g} Hz, the loop at {rate:g} Hz")
            return m
        if m == "maglev":
            k = o["master_stiffness"]
            return MaglevMaster(dof=3, damping=o["master_damping"],
                                stiffness=self.scheme_params["K_nom"] if k is None else k,
                                rate_hz=rate)
        if m == "gimbal":
            return GimbalJoystick(rate_hz=rate)
        raise ValueError(f"master must be 'maglev', 'gimbal' or a MasterDevice, got {m!r}")

    def _make_operator(self) -> None:
        o, p = self.options, self.scheme_params
        subj = subject(o["subject"])
        axis = self.task_master_axis
        n_m = self.master.dof
        x_max = 0.8 * self.master.limits[0].upper
        self.op: ForceTargetOperator | ReachOperator | HeldOperator
        name = self.operator_name
        if name == "force-target":
            channel, gain, cue0 = scheme_spec(self.scheme_name).perceived(p)
            op = ForceTargetOperator(subj, channel, gain, cue_zero=cue0, axis=axis, n_axes=n_m,
                                     x_max=x_max, integrate=self.mode == "position",
                                     timeout=math.inf, seed=self.seed, dt=self.dt)
            op.begin_trial(float(o["target_force"]))
            self.op = op
        elif name == "reach":
            off = [float(v) for v in o["reach_offset"]]
            target = [a + b for a, b in zip(self.p0_C, off, strict=True)]
            self.op = ReachOperator(subj, target, self.axes.axes,
                                    mode=self.mode, K_pos=p["K_pos"], x_max=x_max,
                                    seed=self.seed, dt=self.dt)
        else:
            x_des = [0.0] * n_m
            if name == "press":
                x_des[axis] = -float(o["press"])
            self.op = HeldOperator(subj.hand, x_des)
        self.hand = self.op.hand


    def _f_true_C(self) -> tuple[list[float], bool]:
        """Truth f_e (the machine's force on the environment), cabin frame, N, and
        whether the tool is in contact (simulated runs only, never fed back)."""
        F_end_B, q_true, in_contact = self._endpoint_truth()
        return cabin_force(self.pose, F_end_B, q_true), in_contact

    _truth_time = math.nan
    _truth: tuple[FloatArray, FloatArray, bool] | None = None

    def _endpoint_truth(self) -> tuple[FloatArray, FloatArray, bool]:
        """:meth:`Plant.endpoint_truth`, computed once per plant step (the trace and the
        log sample it at the same steps; the arrays are not written to)."""
        t = self.plant.time
        if t != self._truth_time or self._truth is None:
            self._truth = self.plant.endpoint_truth()
            self._truth_time = t
        return self._truth

    # ---------------------------------------------------------------- run

    def run(self, duration: float, *, log_path: str | Path | None = None,
            log_rate: float = 200.0,
            progress: Callable[[float], None] | None = None,
            log_format: str = "mcap") -> ClosedLoop:
        """Step the stations for ``duration`` s (simulated); returns self.

        With ``log_path`` both stations log to one MCAP file (their topics: valve
        commands, sensors, estimate, master state, events) and the run adds the truth
        (``/truth/joint_state``, ``/truth/endpoint_force``) and the operator's intent at
        ``log_rate``. ``log_format="ros2"``: rosbag2 MCAP with standard ROS 2 messages
        (:mod:`hydrohaptic.datalog.ros2_log`). ``progress`` is called with the simulated
        time at the trace's samples: it may read the stations, not change them.
        """
        if not (math.isfinite(duration) and duration > 0.0):
            raise ValueError(f"duration must be a positive number of seconds, got "
                             f"{duration!r}")
        if not (math.isfinite(log_rate) and log_rate > 0.0):
            raise ValueError(f"log_rate must be > 0 Hz, got {log_rate!r}")
        n_log = compute_n_ticks(1.0 / log_rate, self.dt)
        s = self.session
        self._truth = None  # the plant may have been reset since the last run
        log = None
        if log_path is not None:
            from hydrohaptic.datalog.ros2_log import open_log_writer
            from hydrohaptic.datalog.sink import BatchingSink, recorder
            from hydrohaptic.sim.run import run_metadata

            # blocks of messages per topic, one numpy encoding each (half the loop's
            # time went to encoding the messages one by one)
            log = BatchingSink(open_log_writer(log_path, run_metadata(
                self.plant, scheme=self.scheme_name, operator=self.operator_name,
                delay=self.delay, seed=self.seed, duration=duration, log_rate=log_rate,
                scheme_params={k: (v if not hasattr(v, "__dataclass_fields__") else vars(v))
                               for k, v in self.scheme_params.items()},
                options=self._options_json(), estimator=self.estimator_name), log_format))
        s.machine.log = s.operator.log = log
        device, handle, tr = self.device, self.handle, self.trace
        op_st, m_st, plant = s.operator, s.machine, self.plant
        is_force_target = isinstance(self.op, ForceTargetOperator)
        n_trace = self.n_trace
        n_events = len(plant.events)
        state, master = self.state, self.master

        def stopped(t: float) -> None:
            # the operator pressed "stop": truth and the estimate shown, at that tick
            if is_force_target and self.done_at is None:
                self.done_at = device.meas.t
                self.f_true_at_stop = self._f_true_C()[0]
                self.f_est_at_stop = list(op_st.f_e_C)

        def sample(t: float) -> None:
            f_true, in_contact = self._f_true_C()
            intent = handle.intent
            tr.t.append(device.meas.t)
            tr.x_m.append(list(state.x))
            tr.x_des.append(list(intent.x_des) if intent is not None else [0.0] * 3)
            tr.f_fb.append(list(op_st.f_out))
            tr.stiffness.append(list(master.stiffness))
            tr.f_est.append(list(op_st.f_e_C))
            tr.f_true.append(f_true)
            tr.p_tip.append(m_st.p_tip_C.tolist())
            tr.u.append(m_st.u.tolist())
            tr.in_contact.append(in_contact)
            if progress is not None:
                progress(device.meas.t)

        if log is not None:
            rec_q = recorder(log, "/truth/joint_state", "q", "qd")
            rec_f = recorder(log, "/truth/endpoint_force", "f")
            rec_i = recorder(log, "/operator/intent", "x_des", "target_force")

        def log_sample(t: float) -> None:
            nonlocal n_events
            assert log is not None
            tm = device.meas.t
            # what Plant.truth() gives of these, without its joint torques and net
            # cylinder forces (1-2 ms in contact: half the loop's time at 200 Hz)
            F_end_B, q_true, _ = self._endpoint_truth()
            rec_q(tm, q_true, plant.joint_velocity)
            rec_f(tm, F_end_B)
            intent = handle.intent
            if intent is not None:
                # no target (a reach task, between trials): NaN, the log's fields are numbers
                rec_i(tm, intent.x_des,
                      math.nan if intent.target_force is None else intent.target_force)
            if len(plant.events) > n_events:
                for e in plant.events[n_events:]:
                    log.write("/runtime/events", e.t, kind=e.kind, detail=e.detail)
                n_events = len(plant.events)

        handle.on_done = stopped
        # (the trace and the progress callback read the stations and change nothing)
        observers = [Task("trace", n_trace * self.dt, sample, writes_stations=False)]
        if log is not None:
            # (it reads the plant and the operator's intent, which the session's spans
            # keep current: no write-back of the stations before it)
            observers.append(Task("log", n_log * self.dt, log_sample, reads_stations=False))
        frozen = bool(self.options["freeze_gc"]) and gc.isenabled()
        if frozen:
            gc.freeze()
        t0 = time.perf_counter()
        try:
            s.run(duration, observers=observers)
        finally:
            self.wall_time += time.perf_counter() - t0
            if frozen:
                gc.unfreeze()
            s.machine.log = s.operator.log = None
            if log is not None:
                log.close()
        self.meas = device.meas
        self.log_path = None if log_path is None else str(log_path)

        return self

    log_path: str | None = None

    def close(self) -> None:
        """Release the stations' links (sockets with ``link="udp"``)."""
        self.session.close()

    # ---------------------------------------------------------------- report

    def events(self) -> dict[str, int]:
        """Plant and station events by kind."""
        out = dict(self.plant.event_counts)
        for _, kind, _ in (*self.session.machine.events, *self.session.operator.events):
            out[kind] = out.get(kind, 0) + 1
        return out

    def oscillation(self, axis: int | None = None, window: float | None = None
                    ) -> dict[str, float]:
        """Peak-to-peak of the true endpoint force along ``axis`` (cabin; default the task
        axis) over the last ``window`` s and the window before, and their ratio
        (``growth`` > 1: growing)."""
        a = int(self.options["task_axis"]) if axis is None else axis
        w = float(self.options["window"]) if window is None else window
        t = self.trace.array("t")
        if t.size < 4:
            return {"window_s": w, "p2p_last_N": math.nan, "p2p_prev_N": math.nan,
                    "growth": math.nan, "mean_last_N": math.nan}
        f = self.trace.array("f_true")[:, a]
        last = t > t[-1] - w
        prev = (t > t[-1] - 2 * w) & ~last
        p_last = float(np.ptp(f[last])) if last.any() else math.nan
        p_prev = float(np.ptp(f[prev])) if prev.any() else math.nan
        return {"window_s": w, "p2p_last_N": p_last, "p2p_prev_N": p_prev,
                "growth": p_last / p_prev if p_prev > 0 else math.nan,
                "mean_last_N": float(np.mean(f[last])) if last.any() else math.nan}

    def link_stats(self) -> dict[str, dict[str, int]]:
        """Datagrams of each direction: sent by the sender's link, lost by its impairment,
        delivered to the receiver's link, and rejected by the receiving station."""
        o_link, m_link = self.session.links
        m_counts, o_counts = self.session.machine.safety.counts, self.session.operator.counts

        def side(tx: Any, rx: Any, rejected: int) -> dict[str, int]:
            return {"sent": int(tx.sent), "lost": int(tx.impairment.dropped
                                                      if tx.impairment is not None else 0),
                    "delivered": int(rx.received), "rejected": rejected}

        return {"uplink": side(o_link, m_link, m_counts.get("rejected", 0)),
                "downlink": side(m_link, o_link, o_counts.get("rejected", 0))}

    def summary(self) -> dict[str, Any]:
        """JSON-ready summary (see :func:`run_closed_loop`)."""
        sim_time = self.tick * self.dt
        wall = self.wall_time
        a = int(self.options["task_axis"])
        tr = self.trace
        f_true = tr.array("f_true")
        f_est = tr.array("f_est")
        est_err = (float(np.sqrt(np.mean((f_est[:, a] - f_true[:, a]) ** 2)))
                   if f_true.size else math.nan)
        contact = [t for t, c in zip(tr.t, tr.in_contact, strict=True) if c]
        task: dict[str, Any] = {"axis": a}
        if isinstance(self.op, ForceTargetOperator):
            target = float(self.options["target_force"])
            task.update(target_force_N=target, done=self.done_at is not None,
                        t_stop_s=self.done_at, channel=self.op.channel)
            if self.f_true_at_stop is not None and self.f_est_at_stop is not None:
                achieved = self.f_true_at_stop[a]
                task.update(achieved_force_N=achieved, estimated_force_N=self.f_est_at_stop[a],
                            force_error_N=achieved - target,
                            relative_error=(achieved - target) / abs(target))
        elif isinstance(self.op, ReachOperator):
            tgt = self.op.target
            p = tr.p_tip[-1] if tr.p_tip else self.p0_C
            task.update(target_C_m=tgt, final_tip_C_m=p, done=self.op.done,
                        distance_m=math.dist(tgt, p))
        else:
            task.update(x_des_m=list(self.op.x_des))
        x_m = tr.array("x_m")
        return {
            "machine": self.machine.name,
            "environment": self.plant.env.name,  # type: ignore[union-attr]
            "scheme": self.scheme_name,
            "operator": self.operator_name,
            "subject": self.options["subject"],
            "seed": self.seed,
            "delay_s": self.delay,
            "sim_time_s": round(sim_time, 9),
            "wall_time_s": wall,
            "real_time_factor": sim_time / wall if wall > 0 else math.inf,
            "events": self.events(),
            "rates_hz": {"base": 1.0 / self.dt, "master": 1.0 / self.dt,
                         "controller": 1.0 / (self.n_ctrl * self.dt),
                         "uplink": 1.0 / (self.n_up * self.dt)},
            "link": {**self.link_stats(), "kind": self.options["link"],
                     "jitter_s": self.options["jitter"], "loss": self.options["loss"]},
            "estimator": self.estimator_name,
            "task": task,
            "first_contact_s": contact[0] if contact else None,
            "max_endpoint_force_N": float(np.max(np.linalg.norm(f_true, axis=1)))
            if f_true.size else 0.0,
            "final_endpoint_force_N": f_true[-1].tolist() if f_true.size else None,
            "estimate_rms_error_N": est_err,
            "force_oscillation": self.oscillation(),
            "max_handle_excursion_m": float(np.max(np.abs(x_m))) if x_m.size else 0.0,
            "rejected": {"plant": self.plant.rejected_commands, "scheme": self.scheme.rejected,
                         "controller": self.session.machine.ctl.rejected,
                         "master": self.state.rejected, "operator": self.op.rejected,
                         "machine_station": self.session.machine.safety.rejected_total,
                         "operator_station": self.session.operator.counts.get("rejected", 0),
                         "device": self.device.rejected},
            "log": self.log_path,
        }


def run_closed_loop(
    machine: Machine,
    *,
    scheme: str,
    operator: str = "force-target",
    env: str | EnvironmentSpec = "none",
    duration: float = 10.0,
    delay: float = 0.0,
    seed: int = 0,
    log_path: str | Path | None = None,
    log_rate: float = 200.0,
    progress: Callable[[float], None] | None = None,
    log_format: str = "mcap",
    **options: Any,
) -> dict[str, Any]:
    """Run the teleoperation loop in simulated time and summarise it.

    Parameters
    ----------
    machine : Machine
    scheme : str
        A named scheme (:data:`hydrohaptic.teleop.SCHEME_NAMES`).
    operator : str
        :data:`OPERATORS`: ``force-target`` (apply ``target_force`` using only what the
        scheme's feedback conveys), ``reach`` (move the tip by ``reach_offset``), ``press``
        (a passive hand held at ``press`` m down, seed 000's 1-D experiment) or
        ``hands-off``.
    env : str or EnvironmentSpec
        Plant environment (``none``, ``block``, ``wall``, ``log``, ``soil``).
    duration : float
        Simulated time, s.
    delay : float
        One-way link delay, s, both directions (rounded to base ticks).
    seed : int
        Seeds sensors, operator and link.
    log_path : str or Path, optional
        MCAP log: the plant's topics (as :func:`hydrohaptic.sim.run.run_open_loop`) plus
        ``/master/state``, ``/operator/intent``, ``/estimate/endpoint_force``.
    log_rate : float
        Logged samples per second (period a multiple of the tick).
    progress : callable, optional
        Called with the simulated time now and then (at the trace's samples: it may read
        the session's stations, not change them).
    log_format : str
        ``mcap`` (native) or ``ros2`` (rosbag2 MCAP, standard ROS 2 messages).
    **options
        :data:`LOOP_OPTIONS` (rates, link jitter/loss, subject, task ...) and scheme gains
        (:data:`hydrohaptic.teleop.registry.DEFAULTS`: ``K_for``, ``K_r``, ...).

    Returns
    -------
    dict
        ``sim_time_s``, ``wall_time_s``, ``real_time_factor``, ``events`` (by kind),
        ``task`` (force-target: ``target_force_N``, ``achieved_force_N`` (truth at the
        operator's stop), ``estimated_force_N``, ``force_error_N``, ``t_stop_s``; reach:
        ``distance_m``), ``force_oscillation``, ``link`` statistics, ``rejected`` counts
        and the log path.

    Raises
    ------
    ValueError
        Unknown scheme, operator or option; a period that is not an integer multiple of
        the base tick; bad duration or delay.
    """
    loop = ClosedLoop(machine, scheme=scheme, operator=operator, env=env, delay=delay,
                      seed=seed, **options)
    loop.run(duration, log_path=log_path, log_rate=log_rate, progress=progress,
             log_format=log_format)
    return loop.summary()


def deadband_entry(loop: ClosedLoop, axis: int | None = None, tol: float = 0.02
                   ) -> float | None:
    """Time (s) from which the handle stays inside the rate deadband (``|x_m| <= x_db (1 +
    tol)`` on ``axis``, default the task axis) to the end of the run; None if it is outside
    at the end. Seed 000 section 3.2.2: stiffness feedback is stable if the handle enters
    the deadband in finite time."""
    a = loop.task_master_axis if axis is None else axis
    x_db = float(loop.scheme_params["x_db"])
    t = loop.trace.array("t")
    x = np.abs(loop.trace.array("x_m")[:, a])
    outside = x > x_db * (1.0 + tol)
    if t.size == 0 or outside[-1]:
        return None
    if not outside.any():
        return float(t[0])
    last = int(np.flatnonzero(outside)[-1])
    return float(t[last + 1])


def impedance_matching_response(
    params: Any, *, f_max: float = 2.0, duration: float = 20.0, dt: float = 1e-3,
    x_des: float = 2.0e-3,
) -> dict[str, Any]:
    """Force response of position control with impedance matching in the 1-D model of
    seed 000, measured in the time domain (issue 4: flat within 5 % up to 2 Hz).

    The master is set by eq. 3.6 (:func:`hydrohaptic.analysis.transparency.impedance_matched`)
    and :func:`hydrohaptic.onedim.simulate` (scheme ``position-force``, exact delay) is run
    from a step of the hand target; the frequency response from the hand force to the
    feedback force is the ratio of the spectra of their increments (both decay to zero,
    so the ratio is the transfer function of the loop at rest), read at the FFT bins up to
    ``f_max``.

    Parameters
    ----------
    params : OneDimParams
        Unmatched parameters (``K_pos``, ``K_for``, environment, machine order, delay).
    f_max : float
        Highest frequency, Hz.
    duration, dt : float
        Run length and step, s.
    x_des : float
        Hand target step, m.

    Returns
    -------
    dict
        ``f_Hz`` (bins), ``ratio`` (|f_fb / f_hand| per bin), ``ratio_0`` (the lowest
        bin's), ``max_deviation`` (max |ratio/ratio_0 - 1|), ``flat_5pct`` (bool).
    """
    from hydrohaptic.analysis.transparency import impedance_matched
    from hydrohaptic.onedim import simulate

    p = impedance_matched(params)
    r = simulate(p, "position-force", duration=duration, dt=dt, x_des=x_des)
    d_fb = np.diff(r.f_fb)
    d_h = np.diff(r.f_hand)
    F_fb = np.fft.rfft(d_fb)
    F_h = np.fft.rfft(d_h)
    f = np.fft.rfftfreq(d_fb.size, dt)
    keep = (f > 0.0) & (f <= f_max)
    ratio = np.abs(F_fb[keep] / F_h[keep])
    dev = float(np.max(np.abs(ratio / ratio[0] - 1.0)))
    return {"f_Hz": f[keep].tolist(), "ratio": ratio.tolist(), "ratio_0": float(ratio[0]),
            "max_deviation": dev, "flat_5pct": dev <= 0.05}
