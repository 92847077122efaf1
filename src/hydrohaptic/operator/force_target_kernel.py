"""One step of the move-and-wait force-target operator, compiled: the twin of
:meth:`ForceTargetOperator.update <hydrohaptic.operator.ForceTargetOperator.update>` for the
steps that need no judgement.

:func:`mw_step_kernel` is :meth:`~hydrohaptic.operator.ForceTargetOperator._update_mw` for a
step that neither ends a wait with a judgement nor reaches the time-out (a caller checks
both with :func:`mw_step_needs_python` before the step and runs the Python step there):
the percept (the channel's cue at the task axis with its Ornstein-Uhlenbeck Weber noise,
a rejected cue counted), the reaction delay (the ring of
:class:`~hydrohaptic.operator.perception.FloatDelay`), the belief and the felt-force
feedforward, the wait (the cue averaged after the settling time; the handle held at the
centre by proprioception) or the move (its net excursion; its end starts a wait), and
the neuromuscular lag with motor noise. Every operation is the reference's in its order
(no fast-math), so the state it leaves is the Python step's to the bit
(``tests/runtime/test_operator_span.py``).

The operator's scalars and its lag's position and velocity (three axes) travel in one
float array ``O`` (offsets ``O_*`` below), written from the operator by :func:`pack_mw`
and read back by :func:`unpack_mw`; its delay line is the ring it shares with the
kernel.
"""

from __future__ import annotations

import struct
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hydrohaptic.hydraulics import _jit, flush_if_callees_changed
from hydrohaptic.operator import action_kernel
from hydrohaptic.operator.action_kernel import lag_step_kernel

FloatArray = NDArray[np.float64]

#: Offsets of the operator's scalars in ``O``: its time (s), step (s), time-out (s); the
#: percept noise's value and its ``a``, ``b``; the Weber sigma; the task axis; the
#: channel (:data:`CH_STIFFNESS`, :data:`CH_FORCE`, :data:`CH_DISPLAY`); the target's
#: sign; the believed gain and the cue at zero force; the feedforward gain (m/N) and
#: value (m); the believed force (N); settle time and dwell (s); the wait phase (1/0), its
#: timer (s), the cue's sum and count in it; the hold offset (m); the move's sign,
#: excursion fraction and duration (s); x_max (m); the net move (full-excursion s); the
#: hold time constant (s); the lag's k, x_max (m), sd*k, noisy (1/0) and step (s); the
#: step's rejected cues (count); the delay ring's head and length; whether the operator
#: has stopped (1/0: then it holds the handle at the centre).
(O_T, O_DT, O_TIMEOUT, O_NOISE, O_OU_A, O_OU_B, O_SIGMA, O_AXIS, O_CHANNEL, O_D, O_GB,
 O_CUE0, O_FF_GAIN, O_FF, O_F_BELIEVED, O_SETTLE, O_DWELL, O_PHASE_WAIT, O_TIMER,
 O_CUE_SUM, O_CUE_N, O_HOLD, O_MOVE_SIGN, O_MOVE_AMP, O_MOVE_T, O_X_MAX, O_NET_MOVE,
 O_HOLD_TAU, O_LAG_K, O_LAG_XM, O_LAG_SDK, O_LAG_NOISY, O_LAG_DT, O_REJECTED, O_HEAD,
 O_STEPS, O_DONE) = range(37)
#: Size of the scalars; the lag's position and velocity (three axes) follow them.
O_SIZE = 37
O_LAG_X = O_SIZE
#: Size of ``O``.
O_FULL = O_SIZE + 6
#: Channel codes (the cue the operator uses).
CH_STIFFNESS, CH_FORCE, CH_DISPLAY = 0, 1, 2


@_jit
def mw_step_needs_python(O: FloatArray) -> bool:
    """Whether the next step may judge (a wait's settling and dwell are over) or reach
    the time-out: both run in Python (the judgement plans moves, the end of a trial calls
    back). A stopped operator only holds the handle: never."""
    if O[O_DONE] != 0.0:
        return False
    dt = O[O_DT]
    if O[O_T] + dt >= O[O_TIMEOUT]:
        return True
    return O[O_PHASE_WAIT] != 0.0 and O[O_TIMER] + dt >= O[O_SETTLE] + O[O_DWELL]


@_jit
def _hold_step(O: FloatArray, lag_x: FloatArray, x_m_axis: float, dt: float, ff: float,
               x_max: float) -> float:
    """``_track(0.0, hold)``: the hold offset (m) after one step of integrating the
    handle's offset once the intent is held (written to ``O`` and returned)."""
    hold = O[O_HOLD]
    axis = int(O[O_AXIS])
    if abs(lag_x[axis] - (0.0 + hold + ff)) < 0.05 * x_max:
        xa = x_m_axis
        if xa - xa == 0.0:
            hold += dt * (0.0 - xa) / O[O_HOLD_TAU]
            hold = x_max if hold > x_max else -x_max if hold < -x_max else hold
    O[O_HOLD] = hold
    return hold


@_jit
def mw_step_kernel(O: FloatArray, lag_x: FloatArray, lag_xd: FloatArray, ring: FloatArray,
                   z: FloatArray, cue: float, has_cue: bool, x_m_axis: float,
                   goal: FloatArray) -> None:
    """One move-and-wait step (see the module docstring) with this step's standard
    normals ``z`` (the percept's, then one per axis), the channel's cue at the task axis
    (``has_cue`` False: no such channel) and the handle's position on the task axis
    ``x_m_axis`` (m; proprioception); ``goal`` is scratch space of the lag's size."""
    dt = O[O_DT]
    t = O[O_T] + dt
    O[O_T] = t
    # perception: the OU noise's step, the percept, the reaction delay
    noise = O[O_OU_A] * O[O_NOISE] + O[O_OU_B] * z[0]
    O[O_NOISE] = noise
    if not has_cue or not (cue - cue == 0.0):
        O[O_REJECTED] += 1.0
        percept = np.nan
    else:
        percept = cue * (1.0 + O[O_SIGMA] * noise)
    steps = int(O[O_STEPS])
    if steps == 0:
        seen = percept
    else:
        i = int(O[O_HEAD])
        seen = ring[i]
        ring[i] = percept
        O[O_HEAD] = i + 1 if i + 1 < steps else 0
    has_seen = seen == seen
    d = O[O_D]
    mult = 1.0 if O[O_CHANNEL] == CH_STIFFNESS else d
    if has_seen:
        O[O_F_BELIEVED] = O[O_GB] * (seen - O[O_CUE0]) * mult
        if O[O_FF_GAIN] != 0.0:
            O[O_FF] = seen * O[O_FF_GAIN]
    ff = O[O_FF]
    x_max = O[O_X_MAX]
    if O[O_DONE] != 0.0:  # stopped: the handle held at the centre, no timer
        goal_axis = _hold_step(O, lag_x, x_m_axis, dt, ff, x_max) + ff
    elif O[O_PHASE_WAIT] != 0.0:
        timer = O[O_TIMER] + dt
        if timer > O[O_SETTLE] and has_seen:
            O[O_CUE_SUM] += seen
            O[O_CUE_N] += 1.0
        O[O_TIMER] = timer
        goal_axis = _hold_step(O, lag_x, x_m_axis, dt, ff, x_max) + ff
    else:
        timer = O[O_TIMER] + dt
        xa = x_m_axis
        if xa - xa == 0.0:
            O[O_NET_MOVE] += dt * d * xa / x_max
        if timer >= O[O_MOVE_T]:
            O[O_PHASE_WAIT] = 1.0
            timer = 0.0
            O[O_CUE_SUM] = 0.0
            O[O_CUE_N] = 0.0
            goal_axis = O[O_HOLD] + ff
        else:
            goal_axis = d * O[O_MOVE_SIGN] * O[O_MOVE_AMP] * x_max + ff
        O[O_TIMER] = timer
    # action: the lag towards the goal (the centre but on the task axis), motor noise
    for i in range(goal.size):  # (the caller's scratch array: no allocation a step)
        goal[i] = 0.0
    goal[int(O[O_AXIS])] = goal_axis
    # z_first as int64, not the literal 1: numba compiles the lag's step once for both
    # operators' twins (a literal argument is a signature of its own, ~1 s on a cold cache)
    lag_step_kernel(lag_x, lag_xd, goal, z, np.int64(1), O[O_LAG_K], O[O_LAG_XM], O[O_LAG_SDK],
                    O[O_LAG_NOISY] != 0.0, O[O_LAG_DT])


# the step inlines the lag's twin from action_kernel.py (numba's cache sees only this
# file's changes)
flush_if_callees_changed(mw_step_kernel, (action_kernel,))

_O_FMT = struct.Struct(f"={O_FULL}d")
#: Channel names to codes.
CHANNELS = {"stiffness": CH_STIFFNESS, "force": CH_FORCE, "display": CH_DISPLAY}


def pack_mw(op: Any, buf: memoryview) -> None:
    """A move-and-wait :class:`~hydrohaptic.operator.ForceTargetOperator`'s state (three
    axes, a trial running or stopped) into ``buf`` (the bytes of ``O``), the rejected
    count at 0."""
    lag, ou, delay, subj = op._lag, op._noise, op._delay, op.subject
    lag_k, lag_xm, _, noisy, sdk, lag_dt = lag._step_consts[1:]
    _O_FMT.pack_into(
        buf, 0, op.t, op.dt, op.timeout, ou.value, ou.a, ou.b, op.sigma, float(op.axis),
        float(CHANNELS[op.channel]), 1.0 if op.target > 0.0 else -1.0, op.gain_belief,
        op.cue_zero, op._ff_gain, op._ff, op.f_believed, subj.settle_time, subj.dwell,
        1.0 if op._phase_wait else 0.0, op._timer, op._cue_sum, float(op._cue_n),
        op._hold, op._move_sign, op._move_amp, op._move_T, op.x_max, op.net_move,
        op.HOLD_TAU, lag_k, lag_xm, sdk, 1.0 if noisy else 0.0, lag_dt, 0.0,
        float(delay.head), float(delay.steps), 1.0 if op.done else 0.0, *lag.x, *lag.xd)


def unpack_mw(op: Any, buf: memoryview, steps: int) -> None:
    """The state after ``steps`` kernel steps from ``buf`` back into ``op``: its
    scalars, lag, delay head, rejected count, and its block of normals without the rows
    used."""
    o = _O_FMT.unpack_from(buf, 0)
    op.t = o[O_T]
    op._noise.value = o[O_NOISE]
    op._ff, op.f_believed = o[O_FF], o[O_F_BELIEVED]
    op._phase_wait = o[O_PHASE_WAIT] != 0.0
    op._timer, op._cue_sum, op._hold = o[O_TIMER], o[O_CUE_SUM], o[O_HOLD]
    op._cue_n = int(o[O_CUE_N])
    op.net_move = o[O_NET_MOVE]
    op.rejected += int(o[O_REJECTED])
    op._delay.head = int(o[O_HEAD])
    X, XD = op._lag.x, op._lag.xd
    X[0], X[1], X[2], XD[0], XD[1], XD[2] = o[O_LAG_X:O_LAG_X + 6]
    rows = op._noise_rows
    del rows[len(rows) - steps:]
