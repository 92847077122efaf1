"""Hand and simulated operators.

The hand
--------
Seed 000 (section 3, after its ref. [10]) models the operator's arm as a passive
impedance that follows an intended position: f_hand = B_h (ẋ_des − ẋ_m) + K_h (x_des − x_m)
(:class:`PassiveHand`); an optional hand mass ``m_h`` moves with the handle (pass it to
:meth:`hydrohaptic.master.MasterDevice.step` as ``m_added``). Default figures are of the
order Tsuji et al. measured for the human hand in posture (Biol. Cybern. 72:475-485,
1995: stiffness of a few hundred N/m, viscosity of a few N s/m, mass about 1-2 kg); for
a wrist/finger grip on a small maglev handle the lower end is used.

Perception (Weber fractions)
----------------------------
A simulated operator perceives what the feedback conveys with a relative noise given by
the Weber fraction W (the just-noticeable difference over the reference):

- force: W_f = 0.07 — Pang, Tan & Durlach, "Manual discrimination of force using active
  finger motion", Perception & Psychophysics 49(6):531-540, 1991 (about 7 % for
  2.5-10 N, consistent with earlier work on other muscle groups);
- stiffness: W_k = 0.23 — Jones & Hunter, "A perceptual analysis of stiffness",
  Experimental Brain Research 79:150-156, 1990 (23 %, method of adjustment);
- (viscosity, for reference: 0.19 by two-alternative forced choice, Jones, Hunter &
  Lafontaine, Perception 26:1571-1578, 1997; not used here);
- a display read by eye: relative reading noise 0.01 plus the display's resolution
  (assumption: a numeric read-out in kN).

The JND is taken at 75 % correct in a two-interval comparison of two noisy percepts, so
the relative standard deviation of one percept is σ = W / (√2 · 0.6745) ≈ 1.05 W
(:func:`weber_sigma`). The noise is slowly varying (an Ornstein-Uhlenbeck process with a
correlation time of 0.5 s), since a judgement does not average away over 1 ms samples.

Action
------
Percepts reach the operator after a reaction delay (0.15-0.3 s by subject); the intended
handle position passes a first-order neuromuscular lag whose cut-off (2-5 Hz) stays below
the 10 Hz command bandwidth limit quoted by seed 000 (its ref. [9]); the hand force is
limited; the command carries a small signal-dependent motor noise.

Operators
---------
:class:`ForceTargetOperator` applies a target endpoint force using only one channel:
``"stiffness"`` (the handle stiffness felt, seed 000's stiffness feedback), ``"force"``
(the feedback force felt) or ``"display"``. It believes F̂ = g · (cue − cue_0), stops when
the believed force is within its tolerance for a dwell time, and after each trial is
told the error and corrects g (seed 000 section 4.2: "the operator was informed after
each trial how closely the desired force was achieved"). :class:`ReachOperator` moves the
tip to a point by sight, with indexing (clutch) in position mode.

Subjects (:data:`SUBJECTS`) are named parameter sets; every random draw comes from a
numpy :class:`~numpy.random.Generator` seeded by the caller, so a run is reproducible. The
standard normals of the perception and motor noise are drawn :data:`NOISE_BLOCK` steps at a
time (one row per step: a block of numpy draws costs far less in the 1 kHz loop than a
``random.gauss`` call per draw).
"""

from __future__ import annotations

import math
import random
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

#: Weber fraction for force (Pang, Tan & Durlach 1991).
WEBER_FORCE = 0.07
#: Weber fraction for stiffness (Jones & Hunter 1990).
WEBER_STIFFNESS = 0.23
#: Relative noise of reading a display (assumption).
DISPLAY_NOISE = 0.01
#: z-score of 75 % correct.
_Z75 = 0.6744897501960817
#: Steps of standard normals an operator draws at a time.
NOISE_BLOCK = 1024
#: Shortest move-and-wait move, s (:attr:`ForceTargetOperator.MOVE_MIN`).
MOVE_MIN_S = 0.1


#: Force-target strategies (:attr:`Subject.strategy`).
STRATEGIES = ("continuous", "move-and-wait")


def _check_strategy(value: object, name: str) -> None:
    """Raise ValueError naming ``name`` unless ``value`` is one of :data:`STRATEGIES`."""
    if value not in STRATEGIES:
        raise ValueError(f"{name} must be one of {', '.join(map(repr, STRATEGIES))}, got "
                         f"{value!r}")


def weber_sigma(weber: float) -> float:
    """Relative standard deviation of one percept for a Weber fraction (75 % JND)."""
    return weber / (math.sqrt(2.0) * _Z75)


def _finite(v: Sequence[float] | None) -> bool:
    if v is None:
        return True
    return all(math.isfinite(a) for a in v)


@dataclass(frozen=True)
class PassiveHand:
    """Passive hand following an intended position (seed 000 section 3).

    Attributes
    ----------
    K_h : float
        Stiffness, N/m (N m/rad on a rotary axis).
    B_h : float
        Damping, N s/m.
    m_h : float
        Mass moving with the handle, kg (0: none).
    f_max : float
        Largest hand force per axis, N (neuromuscular limit).
    """

    K_h: float = 200.0
    B_h: float = 4.0
    m_h: float = 0.0
    f_max: float = 40.0

    def __post_init__(self) -> None:
        for name in ("K_h", "B_h", "m_h", "f_max"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"PassiveHand.{name} must be finite and >= 0, got {v}")

    def force_axis(self, x_des: float, xd_des: float, x_m: float, xd_m: float) -> float:
        """B_h (ẋ_des − ẋ_m) + K_h (x_des − x_m), clipped to ±f_max, N."""
        f = self.B_h * (xd_des - xd_m) + self.K_h * (x_des - x_m)
        fm = self.f_max
        return fm if f > fm else -fm if f < -fm else f

    def force(
        self,
        x_des: Sequence[float],
        xd_des: Sequence[float],
        x_m: Sequence[float],
        xd_m: Sequence[float],
    ) -> list[float]:
        """Hand force per axis, N; zero on an axis with a non-finite input."""
        n = len(x_des)
        if len(xd_des) != n or len(x_m) != n or len(xd_m) != n:
            raise ValueError("force(): x_des, xd_des, x_m and xd_m must have the same length")
        out = [0.0] * n
        self.force_into(x_des, xd_des, x_m, xd_m, out)
        return out

    def force_into(
        self,
        x_des: Sequence[float],
        xd_des: Sequence[float],
        x_m: Sequence[float],
        xd_m: Sequence[float],
        out: list[float],
    ) -> list[float]:
        """As :meth:`force`, writing into ``out`` (same length as the inputs, not
        checked); returns ``out``."""
        K, B, fm = self.K_h, self.B_h, self.f_max
        for i in range(len(out)):
            f = B * (xd_des[i] - xd_m[i]) + K * (x_des[i] - x_m[i])
            f = fm if f > fm else -fm if f < -fm else f
            out[i] = f if f - f == 0.0 else 0.0
        return out


@dataclass(frozen=True)
class Subject:
    """A simulated operator's parameters.

    Attributes
    ----------
    name : str
    weber_force, weber_stiffness : float
        Weber fractions (see the module docstring).
    display_noise : float
        Relative reading noise of a display.
    reaction_delay : float
        Perception-to-action delay, s.
    neuro_cutoff_hz : float
        Neuromuscular lag cut-off, Hz.
    gain : float
        Handle excursion per relative force (or distance) error, fraction of x_max.
    tolerance : float
        Stop when the believed error is within this fraction of the target (or within one
        Weber fraction of the channel, whichever is wider).
    dwell : float
        Time the believed error must stay within tolerance, s.
    belief_bias : float
        Relative error of the initial cue-to-force belief g (0: calibrated).
    learning_rate : float
        Fraction of the told error corrected after a trial, 0-1.
    integral : float
        Integral action of the force law, 1/s: u = gain (e + integral ∫e dt), so the
        subject keeps pushing harder while a force error remains.
    motor_noise : float
        Relative standard deviation of the handle command.
    hand : PassiveHand
    percept_tau : float
        Correlation time of the perception noise, s.
    strategy : {"continuous", "move-and-wait"}
        How a :class:`ForceTargetOperator` drives the handle: ``"continuous"`` (the
        proportional-integral law above, the default) or ``"move-and-wait"`` (discrete
        moves sized by the believed remaining error, each followed by a wait with the handle
        at rest and a judgement; Ferrell 1965).
    settle_time : float
        Move-and-wait: time waited after a move, handle at rest, before judging, s (the
        machine's lag plus the subject's own reaction delay and handle return).
    move_rate : float
        Move-and-wait: initial belief of the force rate a full-excursion move gives, as a
        fraction of the operator's ``f_ref`` per second; corrected after every move.
    move_max : float
        Move-and-wait: longest single move, s.
    """

    name: str
    weber_force: float = WEBER_FORCE
    weber_stiffness: float = WEBER_STIFFNESS
    display_noise: float = DISPLAY_NOISE
    reaction_delay: float = 0.2
    neuro_cutoff_hz: float = 3.0
    gain: float = 2.0
    tolerance: float = 0.05
    dwell: float = 0.4
    belief_bias: float = 0.0
    learning_rate: float = 0.5
    integral: float = 0.5
    motor_noise: float = 0.02
    hand: PassiveHand = field(default_factory=PassiveHand)
    percept_tau: float = 0.5
    strategy: str = "continuous"
    settle_time: float = 0.8
    move_rate: float = 1.0
    move_max: float = 1.5

    def __post_init__(self) -> None:
        _check_strategy(self.strategy, "Subject.strategy")
        for name in ("settle_time", "move_rate", "move_max"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"Subject.{name} must be finite and > 0, got {v!r}")
        if self.move_max < MOVE_MIN_S:
            raise ValueError(f"Subject.move_max must be >= the shortest move {MOVE_MIN_S} s, "
                             f"got {self.move_max!r}")


#: Named subjects. Perception figures scale the cited Weber fractions (individual spread of
#: about ±30 % is typical in those studies); the rest are assumptions.
SUBJECTS: dict[str, Subject] = {
    s.name: s
    for s in (
        Subject("nominal"),
        Subject("novice", weber_force=0.09, weber_stiffness=0.30, reaction_delay=0.28,
                neuro_cutoff_hz=2.0, gain=1.5, tolerance=0.08, belief_bias=0.35,
                learning_rate=0.4, motor_noise=0.04,
                hand=PassiveHand(K_h=150.0, B_h=3.0)),
        Subject("trained", weber_force=0.07, weber_stiffness=0.23, reaction_delay=0.2,
                neuro_cutoff_hz=3.0, gain=2.0, tolerance=0.05, belief_bias=-0.2,
                learning_rate=0.5, hand=PassiveHand(K_h=250.0, B_h=5.0)),
        Subject("expert", weber_force=0.05, weber_stiffness=0.17, reaction_delay=0.15,
                neuro_cutoff_hz=5.0, gain=2.5, tolerance=0.03, belief_bias=0.1,
                learning_rate=0.6, motor_noise=0.01,
                hand=PassiveHand(K_h=400.0, B_h=8.0, m_h=0.3)),
        Subject("cautious", reaction_delay=0.25, neuro_cutoff_hz=2.5, gain=1.0,
                tolerance=0.04, dwell=0.6, belief_bias=0.2, learning_rate=0.3),
    )
}


def subject(name: str, **overrides: object) -> Subject:
    """A named subject, optionally with fields replaced.

    Raises
    ------
    KeyError
        Unknown name (the message lists the known ones).
    """
    try:
        base = SUBJECTS[name]
    except KeyError:
        raise KeyError(f"unknown subject {name!r}; known: {', '.join(SUBJECTS)}") from None
    return replace(base, **overrides)  # type: ignore[arg-type]


@dataclass(slots=True)
class Observation:
    """What the operator can sense at one instant; channels not available are None.

    Attributes
    ----------
    x_m, xd_m : list of float
        Handle position and velocity (proprioception), per master axis.
    f_felt : list of float or None
        Feedback force felt per master axis, N (the scheme's f_fb).
    stiffness_felt : list of float or None
        Handle stiffness per master axis, N/m.
    display_force : list of float or None
        Endpoint force shown on a display per master axis, N.
    p_tip : list of float or None
        Tip position seen, cabin frame, m.
    """

    x_m: list[float]
    xd_m: list[float]
    f_felt: list[float] | None = None
    stiffness_felt: list[float] | None = None
    display_force: list[float] | None = None
    p_tip: list[float] | None = None


@dataclass(slots=True)
class Intent:
    """The operator's output.

    Attributes
    ----------
    x_des, xd_des : list of float
        Intended handle position and velocity per master axis (to :class:`PassiveHand`).
    target_force : float or None
        The force target of the trial, N.
    clutch : bool
        Clutch engaged (indexing in position mode).
    done : bool
        The operator pressed "stop" (trial finished).
    """

    x_des: list[float]
    xd_des: list[float]
    target_force: float | None
    clutch: bool
    done: bool


def operator_rng(seed: int | str | bytes | None) -> np.random.Generator:
    """The numpy generator of an operator seeded with ``seed`` (anything
    :class:`random.Random` takes): seeded through ``random.Random(seed)``, so that its
    stream is not the one ``np.random.default_rng(seed)`` gives the plant's sensors."""
    return np.random.default_rng(random.Random(seed).getrandbits(128))


class _OU:
    """Unit-variance Ornstein-Uhlenbeck noise sampled every dt, driven by the standard
    normals it is given (``z0`` the initial value)."""

    def __init__(self, z0: float, tau: float, dt: float) -> None:
        self.a = math.exp(-dt / tau) if tau > 0.0 else 0.0
        self.b = math.sqrt(1.0 - self.a * self.a)
        self.value = z0

    def step(self, z: float) -> float:
        """Advance one sample with the standard normal ``z``; returns the new value."""
        self.value = self.a * self.value + self.b * z
        return self.value


class _Operator:
    """Shared machinery: delay line, neuromuscular lag, motor noise, and the noise stream:
    ``n_noise`` standard normals a step (:meth:`_normals`), drawn :data:`NOISE_BLOCK`
    steps at a time from :attr:`rng`."""

    def __init__(self, subj: Subject, n_axes: int, x_max: float, seed: int,
                 dt: float, n_noise: int) -> None:
        if not (math.isfinite(x_max) and x_max > 0.0):
            raise ValueError(f"x_max must be finite and > 0, got {x_max}")
        self.subject = subj
        self.n = n_axes
        self.x_max = float(x_max)
        self.dt = float(dt)
        self.rng = operator_rng(seed)
        self._n_noise = n_noise
        self._noise_rows: list[list[float]] = []
        self._noise_row = NOISE_BLOCK  # the first call of _normals draws a block
        self._delay_steps = max(0, round(subj.reaction_delay / dt))
        self._tau_nm = 1.0 / (2.0 * math.pi * subj.neuro_cutoff_hz)
        self._x_cmd = [0.0] * n_axes
        self._xd_cmd = [0.0] * n_axes
        self._queue: deque[Any] = deque()  # percepts: tuples (reach), floats (force)
        self.rejected = 0
        self._k_nm = self.dt / (self._tau_nm + self.dt)
        #: The intent :meth:`update` returns: one object, its lists the operator's own.
        self._intent = Intent(self._x_cmd, self._xd_cmd, None, True, False)

    @property
    def hand(self) -> PassiveHand:
        """The subject's hand."""
        return self.subject.hand

    def _normals(self) -> list[float]:
        """This step's ``n_noise`` standard normals (one row of the current block)."""
        i = self._noise_row
        if i == NOISE_BLOCK:
            self._noise_rows = self.rng.standard_normal((NOISE_BLOCK, self._n_noise)).tolist()
            i = 0
        self._noise_row = i + 1
        return self._noise_rows[i]

    def step(self, obs: Observation) -> Intent:
        """One step; returns a new :class:`Intent` (see :meth:`update`)."""
        it = self.update(obs)
        return Intent(list(it.x_des), list(it.xd_des), it.target_force, it.clutch, it.done)

    def update(self, obs: Observation) -> Intent:
        """As :meth:`step`, returning the operator's own :class:`Intent`, updated in
        place (valid until the next call; for the 1 kHz loop)."""
        raise NotImplementedError

    def _delayed(self, sample: tuple[float, ...] | None) -> tuple[float, ...] | None:
        """Push this instant's percept, pop the one from reaction_delay ago (None early)."""
        q = self._queue
        q.append(sample)
        if len(q) > self._delay_steps:
            return q.popleft()
        return None

    def _act(self, x_goal: Sequence[float], z: Sequence[float]) -> list[float]:
        """Neuromuscular lag and motor noise towards x_goal, with the standard normals
        ``z`` (one per axis); returns x_des (the operator's own list)."""
        k = self._k_nm
        xm = self.x_max
        sd = self.subject.motor_noise
        for i in range(self.n):
            g = x_goal[i]
            g = xm if g > xm else -xm if g < -xm else g
            prev = self._x_cmd[i]
            new = prev + k * (g - prev)
            if sd > 0.0:
                new += sd * k * abs(g - prev) * z[i]
            self._xd_cmd[i] = (new - prev) / self.dt
            self._x_cmd[i] = new
        return self._x_cmd


class ForceTargetOperator(_Operator):
    """Applies a target endpoint force along one master axis, by one feedback channel.

    Parameters
    ----------
    subject : Subject
    channel : {"stiffness", "force", "display"}
        The only information used.
    gain_true : float
        True cue-to-force slope, N per cue unit: 1/K_r for stiffness feedback, 1/K_for
        for force feedback, 1 for a display. The subject starts believing
        ``gain_true * (1 + subject.belief_bias)``.
    cue_zero : float
        Cue with no endpoint force (K_nom for stiffness, 0 otherwise); the subject feels it
        at rest, so it is known.
    axis : int
        Master axis used; pushing it positive raises the force in the f_e convention of
        :mod:`hydrohaptic.teleop.feedback`.
    n_axes : int
    x_max : float
        Largest intended handle excursion, m (within the master workspace).
    f_ref : float
        Force scale of the relative error, N (errors are relative to max(|F*|, f_ref)).
    integrate : bool
        Pure integral law (for position schemes, where the handle position itself sets
        the force) instead of the proportional-integral law used with rate schemes.
    timeout : float
        Longest trial, s.
    seed : int
    dt : float
        Step, s.
    strategy : {"continuous", "move-and-wait"} or None
        Overrides ``subject.strategy`` (None: the subject's). Settable later through
        :attr:`strategy`.

    Notes
    -----
    Move-and-wait (``strategy="move-and-wait"``, rate schemes only) is the strategy people
    adopt when the system's response lags their action (Ferrell, "Remote manipulation with
    transmission delay", IEEE Trans. Human Factors in Electronics HFE-6(1):24-32, 1965: an
    open-loop move, then a wait for its outcome before the next; a form of intermittent
    control, Gawthrop, Loram, Lakie & Gollee, Biol. Cybern. 104:31-51, 2011). One cycle:

    1. *wait*: the intended handle position is the centre (in a rate scheme, the deadband:
       the machine stops) for ``subject.settle_time``; then, for ``subject.dwell``, the
       perceived cue is averaged and converted to a judged force F̂ = g (c̄ − cue_0);
    2. *judge*: stop (``stop_reason = "judged"``) when |F* − F̂| <= stop_band |F*|;
    3. *move*: otherwise the handle goes to full excursion (x_max) towards more or less
       force for T = |F* − F̂| / ρ̂, at most ``subject.move_max``, where ρ̂
       (:attr:`move_rate_belief`, N/s) is the force rate the subject believes a full move
       gives (a correction needing less than :attr:`MOVE_MIN` at full excursion is a
       :attr:`MOVE_MIN` move at the fraction T / MOVE_MIN of it); then back to 1.

    During a wait the subject holds the handle at the centre against whatever pushes it
    (the feedback force of a force scheme): the intended position integrates the handle's
    offset felt by proprioception (time constant :attr:`HOLD_TAU`), within ±x_max.

    After each move the subject compares the two judgements: a change of more than one JND
    in the intended direction corrects ρ̂ to the geometric mean of ρ̂ and the observed
    change per second of full excursion (only after a move of at least :attr:`LEARN_MIN`
    full-excursion seconds); no noticeable change (the tool not yet in contact, a move too short
    for the valve to open) doubles the next move instead. The time-out still applies
    (``stop_reason = "timeout"``). The trial's first judgement comes after ``dwell`` at
    rest (no settling needed before the first move).

    The subject remembers how far it has gone: a move back (towards less force) lasts at
    most the net excursion of the moves before it (:attr:`net_move`, the integral of the
    handle's position during moves over x_max, by proprioception: in rate control the
    tool's travel follows it), so an overshoot is corrected towards the start, never past
    it into the opposite force (a stiffness cue with ``magnitude`` feedback stiffens the
    handle for a push and a pull alike: lowering a lifted log past its rest would feel
    like still too much pull). Already back at the start with the cue still saying too
    much: ``stop_reason = "at_start"``.
    """

    #: Shortest move, s (a discrete human movement; assumption). A correction smaller than
    #: a full-excursion move of this length uses a proportionally smaller excursion.
    MOVE_MIN = MOVE_MIN_S
    #: Least extent of a move (excursion fraction x duration, full-excursion s) that the
    #: subject learns its force rate from (assumption: below it, one JND of percept noise
    #: would read as a rate several times the true one).
    LEARN_MIN = 0.3
    #: Time constant of holding the handle at the centre during a wait, s (assumption).
    HOLD_TAU = 0.2

    def __init__(
        self,
        subject: Subject,
        channel: str,
        gain_true: float,
        *,
        cue_zero: float = 0.0,
        axis: int = 0,
        n_axes: int = 1,
        x_max: float = 4.0e-3,
        f_ref: float = 5.0e3,
        integrate: bool = False,
        timeout: float = 20.0,
        seed: int = 0,
        dt: float = 1.0e-3,
        strategy: str | None = None,
    ) -> None:
        if channel not in ("stiffness", "force", "display"):
            raise ValueError(f"channel must be 'stiffness', 'force' or 'display', got "
                             f"{channel!r}")
        if not (math.isfinite(gain_true) and gain_true > 0.0):
            raise ValueError(f"gain_true must be finite and > 0, got {gain_true}")
        # noise a step: the percept's, then the motor noise of every axis
        super().__init__(subject, n_axes, x_max, seed, dt, 1 + n_axes)
        self.channel = channel
        self.cue_zero = float(cue_zero)
        self.axis = axis
        self.f_ref = float(f_ref)
        self.integrate = integrate
        self.timeout = float(timeout)
        self.gain_belief = gain_true * (1.0 + subject.belief_bias)
        w = {"stiffness": subject.weber_stiffness, "force": subject.weber_force,
             "display": subject.display_noise}[channel]
        self.sigma = weber_sigma(w) if channel != "display" else w
        #: Stop band, fraction of the target: the subject's tolerance, never finer than one
        #: JND of the channel (a difference they cannot feel is no reason to go on).
        self.stop_band = max(subject.tolerance, w)
        self._noise = _OU(float(self.rng.standard_normal()), subject.percept_tau, dt)
        self._src = {"stiffness": "stiffness_felt", "force": "f_felt",
                     "display": "display_force"}[channel]
        self.target: float | None = None
        self.history: list[tuple[float, float, float]] = []
        #: Move-and-wait: believed force rate of a full-excursion move, N/s (learned from
        #: every move; carry it from trial to trial as :attr:`gain_belief`).
        self.move_rate_belief = subject.move_rate * self.f_ref
        #: Why the trial ended: "judged", "timeout", "at_start" (move-and-wait: back at the
        #: start with the cue still too high) or None (still running).
        self.stop_reason: str | None = None
        #: Move-and-wait: the trial's moves as (start time s, duration s, sign +1 more / -1
        #: less force, judged force before the move N, excursion fraction of x_max).
        self.moves: list[tuple[float, float, float, float, float]] = []
        self._mw = False
        self.strategy = subject.strategy if strategy is None else strategy
        self._reset_trial()

    @property
    def strategy(self) -> str:
        """``"continuous"`` or ``"move-and-wait"`` (see the class notes). Setting it
        validates the name and, for move-and-wait, restarts the trial's move-and-wait
        cycle (the first judgement after ``dwell`` at rest)."""
        return "move-and-wait" if self._mw else "continuous"

    @strategy.setter
    def strategy(self, value: str) -> None:
        _check_strategy(value, "strategy")
        if value == "move-and-wait" and self.integrate:
            raise ValueError("strategy 'move-and-wait' needs a rate scheme (integrate=False): "
                             "centring the handle of a position scheme undoes the move")
        self._mw = value == "move-and-wait"
        self._reset_mw()

    def _reset_mw(self) -> None:
        # start in the judging part of a wait: the machine is at rest at the start
        self._phase_wait = True
        self._timer = self.subject.settle_time
        self._move_T = 0.0
        self._move_sign = 0.0
        self._move_amp = 1.0
        self._hold = 0.0
        self._cue_sum = 0.0
        self._cue_n = 0
        self._f_before = math.nan
        self._escalate = 1.0
        #: Net excursion of the trial's moves towards more force, s (full-excursion
        #: equivalent; see the class notes).
        self.net_move = 0.0
        self.moves.clear()

    def _reset_trial(self) -> None:
        self.t = 0.0
        self.done = False
        self._inside = 0.0
        self._x_int = 0.0
        self.f_believed = 0.0
        self.cue_at_stop = math.nan
        self.f_believed_at_stop = math.nan
        self.stop_reason = None
        self._queue.clear()
        self._x_cmd[:] = [0.0] * self.n
        self._xd_cmd[:] = [0.0] * self.n
        self._reset_mw()

    def begin_trial(self, target_force: float) -> None:
        """Start a trial with target F* (N, f_e convention; sign gives the direction)."""
        if not math.isfinite(target_force) or target_force == 0.0:
            raise ValueError(f"target force must be finite and non-zero, got {target_force}")
        self.target = float(target_force)
        self._reset_trial()

    def _cue(self, obs: Observation) -> float | None:
        src = {"stiffness": obs.stiffness_felt, "force": obs.f_felt,
               "display": obs.display_force}[self.channel]
        if src is None or self.axis >= len(src) or not math.isfinite(src[self.axis]):
            return None
        return src[self.axis]

    def step(self, obs: Observation) -> Intent:
        """One step: perceive (delayed, noisy), believe, act.

        A missing or non-finite cue is counted in ``rejected`` and treated as no news (the
        operator keeps the last belief). Returns a new :class:`Intent`; :meth:`update`
        is the same step returning the operator's own one.
        """
        it = self.update(obs)
        return Intent(list(it.x_des), list(it.xd_des), it.target_force, it.clutch, it.done)

    def _perceive(self, obs: Observation) -> tuple[list[float], float | None]:
        """One step of perception, shared by both strategies: the step's normals, and the
        cue (with its Weber noise, an OU process) as perceived ``reaction_delay`` ago, or
        None (not yet, or a missing / non-finite cue, counted in ``rejected``)."""
        z = self._normals()
        nz = self._noise
        nz.value = noise = nz.a * nz.value + nz.b * z[0]
        axis = self.axis
        src = getattr(obs, self._src)
        q = self._queue
        cue = src[axis] if src is not None and axis < len(src) else None
        if cue is None or not (cue - cue == 0.0):
            self.rejected += 1
            q.append(None)
        else:
            q.append(cue * (1.0 + self.sigma * noise))
        return z, (q.popleft() if len(q) > self._delay_steps else None)

    def update(self, obs: Observation) -> Intent:
        """:meth:`step`, returning the operator's own :class:`Intent` updated in place
        (its lists are the operator's command; valid until the next call)."""
        if self._mw:
            return self._update_mw(obs)
        target = self.target
        if target is None:
            raise RuntimeError("call begin_trial(target_force) first")
        dt = self.dt
        t = self.t + dt
        self.t = t
        z, seen = self._perceive(obs)
        axis = self.axis
        d = 1.0 if target > 0.0 else -1.0
        goal_axis = 0.0  # the goal is zero on every other axis
        hold = False
        done = self.done
        xmax = self.x_max
        if seen is not None:
            c = seen
            if self.channel == "stiffness":
                f_hat = self.gain_belief * (c - self.cue_zero)
            else:
                f_hat = d * self.gain_belief * (c - self.cue_zero)
            self.f_believed = f_hat
            f_target = abs(target)
            f_ref = self.f_ref
            # min() / max() written out (the same choices, NaN included: 1 kHz loop)
            e_rel = (f_target - f_hat) / (f_ref if f_ref > f_target else f_target)
            if abs(f_target - f_hat) <= self.stop_band * f_target:
                inside = self._inside + dt
            else:
                inside = 0.0
            self._inside = inside
            subj = self.subject
            if not done and (inside >= subj.dwell or t >= self.timeout):
                self.done = done = True
                self.cue_at_stop = c
                self.f_believed_at_stop = f_hat
                self.stop_reason = "judged" if inside >= subj.dwell else "timeout"
            g = subj.gain
            integrate = self.integrate
            x_int = self._x_int
            if not done:
                # integral with anti-windup: the integral part alone never exceeds x_max
                ki = (g if integrate else g * subj.integral) * xmax
                x_int = x_int + dt * ki * e_rel
                x_int = x_int if x_int < xmax else xmax
                x_int = x_int if x_int > -xmax else -xmax
                self._x_int = x_int
            p_part = 0.0 if integrate else g * e_rel * xmax
            u = p_part + x_int
            u = u if u < xmax else xmax
            goal_axis = d * (u if u > -xmax else -xmax)
        elif t >= self.timeout and not done:
            self.done = done = True
            self.stop_reason = "timeout"
        if done:
            if self.integrate:
                hold = True
            else:
                goal_axis = 0.0
        # neuromuscular lag and motor noise (_Operator._act, goal zero off the task axis)
        k = self._k_nm
        sd = self.subject.motor_noise
        x_cmd, xd_cmd = self._x_cmd, self._xd_cmd
        for i in range(self.n):
            prev = x_cmd[i]
            if hold:
                g = prev
            elif i == axis:
                g = goal_axis
            else:
                g = 0.0
            g = xmax if g > xmax else -xmax if g < -xmax else g
            if g == prev:
                # goal reached (an idle axis, a hold): the lag and the motor noise, which
                # scales with |g - prev|, leave the command where it is
                xd_cmd[i] = 0.0
                continue
            new = prev + k * (g - prev)
            if sd > 0.0:
                new += sd * k * abs(g - prev) * z[i + 1]
            xd_cmd[i] = (new - prev) / dt
            x_cmd[i] = new
        it = self._intent
        it.target_force = target
        it.done = done
        return it

    def _update_mw(self, obs: Observation) -> Intent:
        """:meth:`update` for the move-and-wait strategy (see the class notes): the same
        perception (delay, Weber noise, rejected cues) and action (neuromuscular lag, motor
        noise) as the continuous law, no allocation a step."""
        target = self.target
        if target is None:
            raise RuntimeError("call begin_trial(target_force) first")
        dt = self.dt
        t = self.t + dt
        self.t = t
        z, seen = self._perceive(obs)
        axis = self.axis
        d = 1.0 if target > 0.0 else -1.0
        stiff = self.channel == "stiffness"
        g_b = self.gain_belief
        if seen is not None:
            self.f_believed = g_b * (seen - self.cue_zero) * (1.0 if stiff else d)
        subj = self.subject
        goal_axis = 0.0
        if not self.done:
            timer = self._timer + dt
            if self._phase_wait:
                settle = subj.settle_time
                if timer > settle and seen is not None:
                    self._cue_sum += seen
                    self._cue_n += 1
                if timer >= settle + subj.dwell and self._cue_n > 0:
                    timer = self._judge(t, d, stiff)
                if self._phase_wait:
                    # hold the handle at the centre against what pushes it (the feedback
                    # force of a force scheme): proprioception, an integral of the handle's
                    # offset once the intent is back
                    hold = self._hold
                    if abs(self._x_cmd[axis]) < 0.05 * self.x_max:
                        x_m = obs.x_m
                        xa = x_m[axis] if axis < len(x_m) else 0.0
                        if xa - xa == 0.0:
                            hold -= dt * xa / self.HOLD_TAU
                            xm = self.x_max
                            hold = xm if hold > xm else -xm if hold < -xm else hold
                            self._hold = hold
                    goal_axis = hold
                else:
                    goal_axis = d * self._move_sign * self._move_amp * self.x_max
            else:
                x_m = obs.x_m
                xa = x_m[axis] if axis < len(x_m) else 0.0
                if xa - xa == 0.0:
                    self.net_move += dt * d * xa / self.x_max
                if timer >= self._move_T:
                    self._phase_wait = True
                    timer = 0.0
                    self._cue_sum = 0.0
                    self._cue_n = 0
                    goal_axis = self._hold
                else:
                    goal_axis = d * self._move_sign * self._move_amp * self.x_max
            self._timer = timer
            if not self.done and t >= self.timeout:
                self.done = True
                self.stop_reason = "timeout"
                self.cue_at_stop = (self.f_believed / (g_b * (1.0 if stiff else d))
                                    + self.cue_zero)
                self.f_believed_at_stop = self.f_believed
                goal_axis = 0.0
        if self.done:
            goal_axis = 0.0
        # neuromuscular lag and motor noise (as in the continuous update)
        k = self._k_nm
        sd = subj.motor_noise
        xmax = self.x_max
        x_cmd, xd_cmd = self._x_cmd, self._xd_cmd
        for i in range(self.n):
            prev = x_cmd[i]
            gi = goal_axis if i == axis else 0.0
            gi = xmax if gi > xmax else -xmax if gi < -xmax else gi
            if gi == prev:
                xd_cmd[i] = 0.0
                continue
            new = prev + k * (gi - prev)
            if sd > 0.0:
                new += sd * k * abs(gi - prev) * z[i + 1]
            xd_cmd[i] = (new - prev) / dt
            x_cmd[i] = new
        it = self._intent
        it.target_force = target
        it.done = self.done
        return it

    def _judge(self, t: float, d: float, stiff: bool) -> float:
        """End of a wait: judge the averaged cue, stop or plan the next move; returns the
        phase timer (0 when a move starts)."""
        target = self.target
        assert target is not None
        c = self._cue_sum / self._cue_n
        g_b = self.gain_belief
        f_hat = g_b * (c - self.cue_zero) * (1.0 if stiff else d)
        f_target = abs(target)
        err = f_target - f_hat
        f_before = self._f_before
        if f_before == f_before:  # a move came before: what did it do?
            change = self._move_sign * (f_hat - f_before)
            jnd = self.sigma * abs(g_b * c)
            if change > jnd:
                extent = self._move_amp * self._move_T
                if extent >= self.LEARN_MIN:
                    # a short correction says little about the rate: its change is
                    # mostly the percept's noise over a tiny extent
                    observed = change / extent
                    self.move_rate_belief = math.sqrt(self.move_rate_belief * observed)
                self._escalate = 1.0
            else:
                self._escalate *= 2.0
        if abs(err) <= self.stop_band * f_target:
            self.done = True
            self.stop_reason = "judged"
            self.cue_at_stop = c
            self.f_believed_at_stop = f_hat
            return self._timer
        T = self._escalate * abs(err) / self.move_rate_belief
        lo, hi = self.MOVE_MIN, self.subject.move_max
        T = hi if T > hi else T
        sign = 1.0 if err > 0.0 else -1.0
        if sign < 0.0 and T > self.net_move:  # back towards the start, not past it
            T = self.net_move
            if T <= 1e-3 * lo:
                self.done = True
                self.stop_reason = "at_start"
                self.cue_at_stop = c
                self.f_believed_at_stop = f_hat
                return self._timer
        amp = 1.0
        if T < lo:  # a small correction: a shorter excursion for the shortest move
            amp, T = T / lo, lo
        self._move_T = T
        self._move_amp = amp
        self._move_sign = sign
        self._f_before = f_hat
        self._phase_wait = False
        self.moves.append((t, T, self._move_sign, f_hat, amp))
        return 0.0

    def end_trial(self, actual_force: float) -> float:
        """Told the achieved force (N), learn; returns the error actual − target (N).

        The belief is corrected in log space: g <- g · (F_true_at_stop / F̂_stop)^η, with
        F_true_at_stop the told force along the target direction and η the subject's
        learning rate (skipped when either is not positive).
        """
        if self.target is None:
            raise RuntimeError("no trial in progress")
        err = float(actual_force) - self.target
        d = 1.0 if self.target > 0.0 else -1.0
        told = d * float(actual_force)
        believed = self.f_believed_at_stop
        if math.isfinite(told) and math.isfinite(believed) and told > 0.0 and believed > 0.0:
            self.gain_belief *= (told / believed) ** self.subject.learning_rate
        self.history.append((self.target, float(actual_force), self.gain_belief))
        self.target = None
        return err


class ReachOperator(_Operator):
    """Moves the tip to a point by sight (visual feedback of the tip position).

    Parameters
    ----------
    subject : Subject
    target : sequence of 3 float
        Target tip position, cabin frame, m.
    axes : sequence of (int, float)
        Per master axis: the cabin component it drives and its sign (an
        :class:`~hydrohaptic.teleop.AxisMap`'s ``axes``).
    mode : {"rate", "position"}
        Rate: handle excursion proportional-integral in the error. Position: the intended handle
        position moves towards error / K_pos at a rate set by the subject's gain and
        reaction delay (g / (4 τ_r), 1/s, a stable crossover), with indexing: release the
        clutch at the edge of the workspace, re-centre, engage.
    K_pos : float
        Position scale, m/m (position mode).
    d_ref : float
        Distance at which a rate-mode operator uses full excursion / gain, m.
    tolerance : float
        Done when the seen distance stays below it for the subject's dwell, m.
    visual_noise : float
        Relative standard deviation of the seen error (assumption: 3 %, of the order of
        visual length-discrimination Weber fractions).
    x_max, seed, dt
        As in :class:`ForceTargetOperator`.
    """

    def __init__(
        self,
        subject: Subject,
        target: Sequence[float],
        axes: Sequence[tuple[int, float]] = ((0, 1.0), (1, 1.0), (2, 1.0)),
        *,
        mode: str = "rate",
        K_pos: float = 200.0,
        d_ref: float = 2.0,
        tolerance: float = 0.1,
        visual_noise: float = 0.03,
        x_max: float = 4.0e-3,
        seed: int = 0,
        dt: float = 1.0e-3,
    ) -> None:
        if mode not in ("rate", "position"):
            raise ValueError(f"mode must be 'rate' or 'position', got {mode!r}")
        if len(target) != 3 or not _finite(target):
            raise ValueError(f"target must be 3 finite values, got {target}")
        # noise a step: the seen error's (3 components), then the motor noise per axis
        super().__init__(subject, len(axes), x_max, seed, dt, 3 + len(axes))
        self.target = [float(v) for v in target]
        self.axes = tuple(axes)
        self.mode = mode
        self.K_pos = float(K_pos)
        self.d_ref = float(d_ref)
        self.tolerance = float(tolerance)
        self.visual_noise = float(visual_noise)
        self._noise = [_OU(float(z0), subject.percept_tau, dt)
                       for z0 in self.rng.standard_normal(3)]
        self.t = 0.0
        self.done = False
        self.clutch = True
        self._inside = 0.0
        self._i = [0.0] * self.n
        self._goal = [0.0] * self.n
        self.distance = math.inf

    def step(self, obs: Observation) -> Intent:
        """One step; a missing or non-finite tip position counts as rejected (no news).
        Returns a new :class:`Intent`; :meth:`update` returns the operator's own one."""
        it = self.update(obs)
        return Intent(list(it.x_des), list(it.xd_des), it.target_force, it.clutch, it.done)

    def update(self, obs: Observation) -> Intent:
        """:meth:`step`, returning the operator's own :class:`Intent` updated in place
        (valid until the next call)."""
        dt = self.dt
        self.t += dt
        z = self._normals()
        n = [ou.step(z[j]) for j, ou in enumerate(self._noise)]
        p = obs.p_tip
        if p is None or len(p) != 3 or not _finite(p) or not _finite(obs.x_m):
            self.rejected += 1
            sample: tuple[float, ...] | None = None
        else:
            sample = tuple(self.target[j] - p[j] for j in range(3))
        seen = self._delayed(sample)
        goal = list(self._goal)
        if seen is not None:
            e = [seen[j] * (1.0 + self.visual_noise * n[j]) for j in range(3)]
            self.distance = math.sqrt(sum(c * c for c in e))
            self._inside = self._inside + dt if self.distance < self.tolerance else 0.0
            if self._inside >= self.subject.dwell:
                self.done = True
            g = self.subject.gain
            for i, (j, s) in enumerate(self.axes):
                if self.done:
                    goal[i] = 0.0
                elif self.mode == "rate":
                    # proportional-integral, as the force law (integral with anti-windup)
                    r = g * e[j] / self.d_ref
                    self._i[i] = max(-1.0, min(1.0, self._i[i] + dt * self.subject.integral * r))
                    goal[i] = s * self.x_max * max(-1.0, min(1.0, r + self._i[i]))
                else:
                    # move the intended handle position towards where the error says it
                    # should be, at the subject's bandwidth (gain, 1/s)
                    rate = 0.25 * g / (self.subject.reaction_delay + dt)
                    goal[i] = self._goal[i] + dt * rate * s * e[j] / self.K_pos
            if self.mode == "position" and not self.done:
                goal = self._index(goal, obs.x_m)
                xm = self.x_max
                self._goal = [max(-xm, min(xm, v)) for v in goal]
        self._act(goal, z[3:])
        it = self._intent
        it.target_force = None
        it.clutch = self.clutch
        it.done = self.done
        return it

    def _index(self, goal: list[float], x_m: Sequence[float]) -> list[float]:
        """Indexing: intent at the edge with error left: release, re-centre, engage near 0."""
        xm = self.x_max
        if self.clutch:
            if any(abs(self._x_cmd[i]) >= 0.95 * xm and abs(goal[i]) > xm
                   for i in range(self.n)):
                self.clutch = False
        if not self.clutch:
            if all(abs(x) <= 0.1 * xm for x in x_m):
                self.clutch = True
                return goal
            return [0.0] * self.n
        return goal
