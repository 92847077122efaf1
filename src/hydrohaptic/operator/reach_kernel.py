"""One step of the rate-mode reach operator, compiled: the twin of
:meth:`ReachOperator.update <hydrohaptic.operator.ReachOperator.update>` for the steps
that cannot end the reach.

:func:`reach_step_kernel` is ``update`` in rate mode for a step after which the operator
cannot be done (a caller checks it with :func:`reach_step_needs_python` before the step and
runs the Python step there): the seen error's three Ornstein-Uhlenbeck noises, the tip
position seen (the target minus it, refused and counted when the tip or the handle's
position is not finite), the reaction delay (the ring of
:class:`~hydrohaptic.operator.perception.VectorDelay`), the distance and the time inside
the tolerance, the proportional-integral rate law per axis with its anti-windup, and the
neuromuscular lag with motor noise. Every operation is the reference's in its order (no
fast-math; the distance's ``sum`` of three squares is the plain left-to-right sum of
Python before 3.12, the only versions :func:`supported` accepts), so the state it leaves is
the Python step's to the bit (``tests/test_reach_kernel.py``).

The operator's scalars, its three noises, its per-axis integrals and axis map, and its
lag's position and velocity travel in one float array ``O`` (offsets ``R_*`` below),
written by :func:`pack_reach` and read back by :func:`unpack_reach`.
"""

from __future__ import annotations

import math
import struct
import sys
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hydrohaptic.hydraulics import _jit, flush_if_callees_changed
from hydrohaptic.operator import action_kernel
from hydrohaptic.operator.action_kernel import lag_step_kernel

FloatArray = NDArray[np.float64]

#: Offsets in ``O``: time (s), step (s); the three noises' values, then their ``a`` and
#: ``b``; the visual noise, the tolerance (m), the time inside it (s), the dwell (s); the
#: gain, d_ref (m), the integral gain (1/s), x_max (m); the target (m, 3); the distance
#: seen (m); the step's rejected samples (count); the delay ring's head and length; the
#: lag's k, x_max (m), sd*k, noisy (1/0), step (s); whether the reach is done (1/0: then
#: the handle goes to the centre). Then per axis (three): the integral, the cabin component
#: driven, its sign; the lag's position and velocity.
(R_T, R_DT, R_N0, R_N1, R_N2, R_A0, R_A1, R_A2, R_B0, R_B1, R_B2, R_VN, R_TOL, R_INSIDE,
 R_DWELL, R_GAIN, R_DREF, R_INTEGRAL, R_XMAX, R_TG, _, _, R_DIST, R_REJECTED, R_HEAD,
 R_STEPS, R_LAG_K, R_LAG_XM, R_LAG_SDK, R_LAG_NOISY, R_LAG_DT, R_DONE) = range(32)
R_ACC = 32
R_AXJ = R_ACC + 3
R_AXS = R_AXJ + 3
R_LAG_X = R_AXS + 3
#: Size of ``O``.
R_FULL = R_LAG_X + 6

_R_FMT = struct.Struct(f"={R_FULL}d")


def supported(op: Any) -> bool:
    """Whether ``op`` (a :class:`~hydrohaptic.operator.ReachOperator`) has this twin: rate
    mode, three axes, the :class:`~hydrohaptic.operator.perception.VectorDelay` line, a
    Python whose ``sum`` of floats is the plain one (before 3.12)."""
    from hydrohaptic.operator.perception import VectorDelay

    return (sys.version_info < (3, 12) and op.mode == "rate" and op.n == 3
            and type(op._delay) is VectorDelay and op._delay.width == 3
            and all(0 <= j < 3 for j, _ in op.axes))


@_jit
def reach_step_needs_python(O: FloatArray) -> bool:
    """Whether the next step may end the reach (its time inside the tolerance reaches
    the dwell): that step runs in Python (the end of a task calls back). A reach already
    done only goes to the centre: never."""
    return O[R_DONE] == 0.0 and O[R_INSIDE] + O[R_DT] >= O[R_DWELL]


@_jit
def reach_step_kernel(O: FloatArray, lag_x: FloatArray, lag_xd: FloatArray,
                      ring: FloatArray, z: FloatArray, p_tip: FloatArray, has_tip: bool,
                      x_m: FloatArray, goal: FloatArray) -> None:
    """One rate-mode step (see the module docstring) with this step's standard normals
    ``z`` (the three noises', then one per axis), the tip position seen (cabin, m;
    ``has_tip`` False: none) and the handle's position (m per axis); ``goal`` is scratch
    space of three."""
    dt = O[R_DT]
    O[R_T] += dt
    n0 = O[R_A0] * O[R_N0] + O[R_B0] * z[0]
    O[R_N0] = n0
    n1 = O[R_A1] * O[R_N1] + O[R_B1] * z[1]
    O[R_N1] = n1
    n2 = O[R_A2] * O[R_N2] + O[R_B2] * z[2]
    O[R_N2] = n2
    ok = False
    s0 = s1 = s2 = np.nan
    if has_tip:
        p0, p1, p2 = p_tip[0], p_tip[1], p_tip[2]
        if p0 - p0 == 0.0 and p1 - p1 == 0.0 and p2 - p2 == 0.0:
            ok = True
            for i in range(x_m.size):
                v = x_m[i]
                if not v - v == 0.0:
                    ok = False
                    break
            if ok:
                s0 = O[R_TG] - p0
                s1 = O[R_TG + 1] - p1
                s2 = O[R_TG + 2] - p2
    if not ok:
        O[R_REJECTED] += 1.0
    steps = int(O[R_STEPS])
    if steps == 0:
        e0, e1, e2 = s0, s1, s2
    else:
        a = int(O[R_HEAD]) * 3
        e0, e1, e2 = ring[a], ring[a + 1], ring[a + 2]
        ring[a] = s0
        if ok:
            ring[a + 1] = s1
            ring[a + 2] = s2
        h = int(O[R_HEAD]) + 1
        O[R_HEAD] = h if h < steps else 0
    goal0 = goal1 = goal2 = 0.0
    if e0 == e0:  # something seen (the reach's end itself runs in Python)
        vn = O[R_VN]
        e0 = e0 * (1.0 + vn * n0)
        e1 = e1 * (1.0 + vn * n1)
        e2 = e2 * (1.0 + vn * n2)
        # sum((a, b, c)) before Python 3.12: 0 + a + b + c, left to right
        distance = math.sqrt(0.0 + e0 * e0 + e1 * e1 + e2 * e2)
        O[R_DIST] = distance
        O[R_INSIDE] = O[R_INSIDE] + dt if distance < O[R_TOL] else 0.0
    if e0 == e0 and O[R_DONE] == 0.0:  # the rate law (done: the centre)
        g_d = O[R_GAIN]
        d_ref = O[R_DREF]
        k_i = dt * O[R_INTEGRAL]
        xm = O[R_XMAX]
        for i in range(3):
            j = int(O[R_AXJ + i])
            ej = e0 if j == 0 else e1 if j == 1 else e2
            r = g_d * ej / d_ref
            acc = O[R_ACC + i] + k_i * r
            acc = acc if acc < 1.0 else 1.0
            acc = acc if acc > -1.0 else -1.0
            O[R_ACC + i] = acc
            u = r + acc
            u = u if u < 1.0 else 1.0
            g = O[R_AXS + i] * xm * (u if u > -1.0 else -1.0)
            if i == 0:
                goal0 = g
            elif i == 1:
                goal1 = g
            else:
                goal2 = g
    # the lag towards the goal (the centre when nothing was seen: a rate-mode
    # operator's _goal), with motor noise
    goal[0], goal[1], goal[2] = goal0, goal1, goal2  # (no allocation a step)
    # z_first as int64, not the literal 3: numba compiles the lag's step once for both
    # operators' twins (a literal argument is a signature of its own, ~1 s on a cold cache)
    lag_step_kernel(lag_x, lag_xd, goal, z, np.int64(3), O[R_LAG_K], O[R_LAG_XM], O[R_LAG_SDK],
                    O[R_LAG_NOISY] != 0.0, O[R_LAG_DT])


# the step inlines the lag's twin from action_kernel.py (numba's cache sees only this
# file's changes)
flush_if_callees_changed(reach_step_kernel, (action_kernel,))


def pack_reach(op: Any, buf: memoryview) -> None:
    """A rate-mode :class:`~hydrohaptic.operator.ReachOperator`'s state (see
    :func:`supported`) into ``buf`` (the bytes of ``O``), the rejected count at 0."""
    lag, delay, subj = op._lag, op._delay, op.subject
    lag_k, lag_xm, _, noisy, sdk, lag_dt = lag._step_consts[1:]
    ou0, ou1, ou2 = op._noise
    tg = op.target
    _R_FMT.pack_into(
        buf, 0, op.t, op.dt, ou0.value, ou1.value, ou2.value, ou0.a, ou1.a, ou2.a, ou0.b,
        ou1.b, ou2.b, op.visual_noise, op.tolerance, op._inside, subj.dwell, subj.gain,
        op.d_ref, subj.integral, op.x_max, tg[0], tg[1], tg[2], op.distance, 0.0,
        float(delay.head), float(delay.steps), lag_k, lag_xm, sdk, 1.0 if noisy else 0.0,
        lag_dt, 1.0 if op.done else 0.0, *op._i, *(float(j) for j, _ in op.axes),
        *(float(s) for _, s in op.axes), *lag.x, *lag.xd)


def unpack_reach(op: Any, buf: memoryview, steps: int) -> None:
    """The state after ``steps`` kernel steps from ``buf`` back into ``op``: its time,
    noises, distance and time inside, integrals, lag, delay head, rejected count, and its
    block of normals without the rows used."""
    o = _R_FMT.unpack_from(buf, 0)
    op.t = o[R_T]
    ou0, ou1, ou2 = op._noise
    ou0.value, ou1.value, ou2.value = o[R_N0], o[R_N1], o[R_N2]
    op.distance = o[R_DIST]
    op._inside = o[R_INSIDE]
    op.rejected += int(o[R_REJECTED])
    op._delay.head = int(o[R_HEAD])
    acc = op._i
    acc[0], acc[1], acc[2] = o[R_ACC:R_ACC + 3]
    X, XD = op._lag.x, op._lag.xd
    X[0], X[1], X[2], XD[0], XD[1], XD[2] = o[R_LAG_X:R_LAG_X + 6]
    rows = op._noise_rows
    del rows[len(rows) - steps:]
