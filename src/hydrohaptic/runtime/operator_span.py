"""Several operator-station base ticks in one compiled call: the steady state of a simulated
operator holding a force.

Between the ticks where a frame arrives, a command leaves or an observer looks, an
operator station's base tick in a simulated session
(:class:`~hydrohaptic.runtime.session.SimulatedSession`, memory link) is always the same
blocks: the simulated operator's step (:meth:`ForceTargetOperator.update
<hydrohaptic.operator.ForceTargetOperator.update>`), the handle read and its checks
(finite, link age), then the compiled scheme, guard, hand and master
(:mod:`hydrohaptic.runtime.operator_kernel`). :func:`operator_span_kernel` runs ``m``
such ticks in a row: the move-and-wait operator's twin
(:mod:`hydrohaptic.operator.force_target_kernel`) and
:func:`~hydrohaptic.runtime.operator_kernel.operator_tick_kernel` per tick, the state
carried in their arrays. It stops before any tick that needs Python (a judgement or the
time-out may come, the noise block is used up, the feedback is older than the link
time-out, the handle reading is not finite), and the station runs that tick the usual
way; :class:`OperatorSpan` runs only when every block is the one it has a twin of (a
move-and-wait :class:`~hydrohaptic.operator.ForceTargetOperator` on an
:class:`~hydrohaptic.devices.operator_model.OperatorModelHandle` with three axes, a rate
command on the compiled path, the machine reported active, a trial running).

The session decides which ticks may run together (:meth:`SimulatedSession.run
<hydrohaptic.runtime.session.SimulatedSession.run>`: no datagram in flight to either
station and no task but the base ticks until the span's last tick). After a span the
arrays are the state of record until something reads the Python objects
(:meth:`OperatorSpan.sync`, which the session calls first), and every result is the one
the per-tick path gives, to the bit (``tests/runtime/test_operator_span.py``: sessions
with and without spans compared trace by trace, message by message, counter by counter).
"""

from __future__ import annotations

import struct
import sys
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hydrohaptic.hydraulics import _jit, flush_if_callees_changed
from hydrohaptic.master.step_kernel import master_step_kernel
from hydrohaptic.operator import reach_kernel
from hydrohaptic.operator.action_kernel import lag_step_kernel
from hydrohaptic.operator.force_target import CUE_FIELDS
from hydrohaptic.operator.force_target_kernel import (
    CH_DISPLAY,
    CH_FORCE,
    CH_STIFFNESS,
    CHANNELS,
    O_AXIS,
    O_CHANNEL,
    O_LAG_X,
    O_REJECTED,
    mw_step_kernel,
    mw_step_needs_python,
    pack_mw,
    unpack_mw,
)
from hydrohaptic.operator.reach_kernel import (
    R_FULL,
    R_LAG_X,
    R_REJECTED,
    pack_reach,
    reach_step_kernel,
    reach_step_needs_python,
    unpack_reach,
)
from hydrohaptic.runtime.operator_kernel import (
    CMD_POSITION,
    L_AGE,
    L_FE,
    L_FLAGS,
    L_FOUT,
    L_KM,
    L_MX,
    L_MXD,
    L_N,
    L_XDDES,
    L_XDES,
    L_XDF,
    L_XF,
    CompiledOperatorPath,
    operator_tick_kernel,
)
from hydrohaptic.teleop.scheme_kernel import scheme_update_kernel

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: The station's scalars of a span (``S``): the time of the last feedback frame and the
#: link time-out (s); the handle's inverse half-ranges (1/m, 3); the master state's time
#: and step (s); the span's sums of the counters (the scheme's rejected inputs, the
#: guard's limited axes and rejected forces, the master's rejected steps); the display's
#: force on the operator's axes (N, 3) and whether there is one; the tip seen (cabin, m,
#: 3) and whether there is one.
(S_LAST_FB, S_LINK_TIMEOUT, S_INV, S_ST_T, S_MDT, S_R_SCHEME, S_LIMITED, S_R_GUARD,
 S_R_MASTER, S_DISPLAY, S_HAS_DISPLAY, S_TIP, S_HAS_TIP) = (0, 1, 2, 5, 6, 7, 8, 9, 10, 11,
                                                           14, 15, 18)
S_SIZE = 19
#: The simulated operators with a compiled step: move-and-wait force target, rate reach.
KIND_FORCE_TARGET, KIND_REACH = 0, 1


@_jit
def operator_span_kernel(W: FloatArray, L: IntArray, O: FloatArray, ring: FloatArray,
                         normals: FloatArray, i_noise: int, S: FloatArray, m: int, k0: int,
                         base: float, kind: int) -> int:
    """Base ticks ``k0 .. k0 + m - 1`` (at ``k * base`` s) of the operator station over
    the path's array ``W`` (layout ``L``), the operator's ``O`` (of ``kind``:
    :data:`KIND_FORCE_TARGET` or :data:`KIND_REACH`), its delay ring, its block of normals
    from row ``i_noise`` and the station's ``S`` (see the module docstring); returns the
    ticks run (the next one needs Python)."""
    n = L[L_N]
    mx = W[L[L_MX]:L[L_MX] + n]
    mxd = W[L[L_MXD]:L[L_MXD] + n]
    km = W[L[L_KM]:L[L_KM] + n]
    f_out = W[L[L_FOUT]:L[L_FOUT] + n]
    xf = W[L[L_XF]:L[L_XF] + n]
    xdf = W[L[L_XDF]:L[L_XDF] + n]
    x_des = W[L[L_XDES]:L[L_XDES] + n]
    xd_des = W[L[L_XDDES]:L[L_XDDES] + n]
    flags = W[L[L_FLAGS]:L[L_FLAGS] + 4]
    reach = kind == KIND_REACH
    at = R_LAG_X if reach else O_LAG_X
    lag_x = O[at:at + 3]
    lag_xd = O[at + 3:at + 6]
    axis = 0 if reach else int(O[O_AXIS])
    channel = 0 if reach else int(O[O_CHANNEL])
    tip = S[S_TIP:S_TIP + 3]
    has_tip = S[S_HAS_TIP] != 0.0
    inv0, inv1, inv2 = S[S_INV], S[S_INV + 1], S[S_INV + 2]
    avail = normals.shape[0] - i_noise
    goal = np.empty(3)  # the operators' scratch (once a span, not a tick)
    for j in range(m):
        if j >= avail or (reach_step_needs_python(O) if reach else mw_step_needs_python(O)):
            return j
        t = (k0 + j) * base
        age = t - S[S_LAST_FB]
        if age > S[S_LINK_TIMEOUT]:
            return j
        # the handle read: the master's state as fractions of its range, checked finite
        x0, x1, x2 = mx[0] * inv0, mx[1] * inv1, mx[2] * inv2
        v0, v1, v2 = mxd[0] * inv0, mxd[1] * inv1, mxd[2] * inv2
        chk = x0 + x1 + x2 + v0 + v1 + v2
        if not (chk - chk == 0.0):
            return j
        if reach:
            reach_step_kernel(O, lag_x, lag_xd, ring, normals[i_noise + j], tip, has_tip, mx,
                              goal)
        else:
            if channel == CH_STIFFNESS:
                cue, has = km[axis], True
            elif channel == CH_FORCE:
                cue, has = f_out[axis], True  # the force felt: the last tick's output
            else:
                cue, has = S[S_DISPLAY + axis], S[S_HAS_DISPLAY] != 0.0
            mw_step_kernel(O, lag_x, lag_xd, ring, normals[i_noise + j], cue, has, mx[axis],
                           goal)
        xf[0], xf[1], xf[2] = x0, x1, x2
        xdf[0], xdf[1], xdf[2] = v0, v1, v2
        W[L[L_AGE]] = age
        for i in range(n):
            x_des[i] = lag_x[i]
            xd_des[i] = lag_xd[i]
        operator_tick_kernel(W, L)
        if flags[0] != 0.0:
            S[S_R_SCHEME] += 1.0
        S[S_LIMITED] += flags[1]
        S[S_R_GUARD] += flags[2]
        if flags[3] != 0.0:
            S[S_R_MASTER] += 1.0
        S[S_ST_T] += S[S_MDT]
    return m


# every module whose kernels this one inlines, the operator tick's own callees included
# (numba's cache sees only this file's changes)
flush_if_callees_changed(operator_span_kernel,
                          (sys.modules[mw_step_kernel.__module__],
                           sys.modules[reach_step_kernel.__module__],
                           sys.modules[lag_step_kernel.__module__],
                           sys.modules[operator_tick_kernel.__module__],
                           sys.modules[master_step_kernel.__module__],
                           sys.modules[scheme_update_kernel.__module__]))


_S_FMT = struct.Struct(f"={S_SIZE}d")


class OperatorSpan:
    """Runs spans of base ticks of one operator station (see the module docstring);
    :meth:`build` returns None where a block has no twin."""

    def __init__(self, station: Any, fast: CompiledOperatorPath) -> None:
        dev = station.device
        self.station, self.fast, self.device = station, fast, dev
        self.op = op = dev.op
        from hydrohaptic.operator import ReachOperator

        #: The operator's kind (KIND_*), where its lag's state is in O, how it is packed.
        self.kind = KIND_REACH if isinstance(op, ReachOperator) else KIND_FORCE_TARGET
        reach = self.kind == KIND_REACH
        self._lag_at = R_LAG_X if reach else O_LAG_X
        self._rejected_at = R_REJECTED if reach else O_REJECTED
        self._pack, self._unpack = (pack_reach, unpack_reach) if reach else (pack_mw,
                                                                              unpack_mw)
        self.O = np.zeros(max(R_FULL, O_LAG_X + 6))
        self._o_buf = memoryview(self.O.data).cast("B")
        self.S = np.zeros(S_SIZE)
        self._s_buf = memoryview(self.S.data).cast("B")
        self._inv = [inv for _, inv in dev._inv_range]
        L = fast.L
        self._xf = (int(L[L_XF]), int(L[L_XDF]))
        self._fout = int(L[L_FOUT])
        self._fe_at = int(L[L_FE])
        # (the reach sees the tip; its cue channel none of these)
        self._channel = -1 if reach else CHANNELS[op.channel]
        #: Spans run, and the ticks in them.
        self.spans = 0
        self.ticks = 0

    @classmethod
    def build(cls, station: Any) -> OperatorSpan | None:
        """The span runner of ``station`` or None (no compiled path, or a block without
        a twin: another operator or strategy, another handle, not three axes, a
        position command)."""
        from hydrohaptic.devices.operator_model import OperatorModelHandle
        from hydrohaptic.operator import ForceTargetOperator, ReachOperator
        from hydrohaptic.operator.perception import FloatDelay

        fast = station.compiled
        dev = station.device
        if fast is None or fast.n != 3 or fast.cmd_kind == CMD_POSITION:
            return None
        if type(dev) is not OperatorModelHandle or len(dev._inv_range) != 3:
            return None
        op = dev.op
        if type(op) is ReachOperator:
            return cls(station, fast) if reach_kernel.supported(op) else None
        if (type(op) is not ForceTargetOperator or op.n != 3 or not 0 <= op.axis < 3
                or type(op._delay) is not FloatDelay):
            return None
        return cls(station, fast)

    def _ready(self) -> bool:
        """Whether the blocks are still the ones built from and the state is a steady one
        (the machine active, a move-and-wait trial running or stopped, a reach running,
        the link up)."""
        st, dev, op = self.station, self.device, self.op
        if self.kind == KIND_REACH:
            # (its mode, axes and delay line as the packing finds them)
            # running, or done once its end has been seen (on_done called)
            steady = ((self._hot or reach_kernel.supported(op))
                      and (not op.done or dev.t_done is not None))
        else:
            # running, or stopped once its stop has been seen (on_done called)
            steady = (op._mw and op.target is not None
                      and (not op.done or dev.t_done is not None))
            if not self._hot:  # the channel as the packing finds it (set since the build)
                self._channel = CHANNELS[op.channel]
                steady = steady and op._src == CUE_FIELDS[op.channel]
        if not (st.compiled is self.fast and self.fast.current() and dev.op is op
                and steady and dev.machine_active and dev.intent is op._intent
                and not st.link_lost and op._intent.clutch == st._clutch
                and not dev._reading.quit and op._noise_rows):
            return False
        obs = dev.obs
        if obs.x_m is not dev.state.x:
            return False
        if self._channel == CH_STIFFNESS:
            return obs.stiffness_felt is self.fast.master.stiffness
        if self._channel == CH_FORCE:
            return obs.f_felt is dev.f_fb
        return True

    def run(self, k: int, m: int, base: float) -> int:
        """Base ticks ``k .. k + m - 1`` (at ``k * base`` s), as many as run compiled;
        returns that number (0: tick ``k`` needs the Python path, and the Python objects
        are up to date).

        After a span the arrays are the state of record and the Python objects wait for
        :meth:`sync` (the session calls it before anything reads them: the station's
        other tasks, an observer, a Python tick, the end of its run). A span that follows
        while they wait goes on from the arrays: only what the frames received in between
        changed is written to them (the feedback's force and time, the display).
        """
        if not self._ready():
            self.sync()
            return 0
        st, dev, op, fast = self.station, self.device, self.op, self.fast
        rows, block = op._noise_rows, op._noise_block
        assert block is not None
        W, S = fast.W, self.S
        if not self._hot:
            self._pack(op, self._o_buf)
            inv = self._inv
            _S_FMT.pack_into(self._s_buf, 0, st.last_feedback, st._link_timeout, inv[0],
                             inv[1], inv[2], fast.state.t, fast._dt, 0.0, 0.0, 0.0, 0.0,
                             0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            self._fe = f_e = st.f_e_C
            _, self._stiff, self._intent = fast.pack(fast._zeros, fast._zeros, f_e, 0.0)
            if self._channel == CH_FORCE:  # the force felt: the last tick's output
                W[self._fout:self._fout + 3] = dev.f_fb
            # the intent's fields the Python step sets every tick (a trial begun since
            # the last one must show from the first tick): the target, done
            it = op._intent
            it.target_force = None if self.kind == KIND_REACH else op.target
            it.done = op.done
            self._j = 0
        else:  # what a frame received since may have changed
            S[S_LAST_FB] = st.last_feedback
            if st.f_e_C is not self._fe:
                self._fe = st.f_e_C
                W[self._fe_at:self._fe_at + 3] = st.f_e_C
        if self.kind == KIND_REACH:  # the tip seen (a frame received may change it)
            p = dev.obs.p_tip
            if p is not None and len(p) == 3:
                S[S_TIP:S_TIP + 3] = p
                S[S_HAS_TIP] = 1.0
            else:
                S[S_HAS_TIP] = 0.0
        elif self._channel == CH_DISPLAY:
            display = dev.obs.display_force
            if display is not None and op.axis < len(display):
                S[S_DISPLAY + op.axis] = display[op.axis]
                S[S_HAS_DISPLAY] = 1.0
            else:
                S[S_HAS_DISPLAY] = 0.0
        j = int(operator_span_kernel(W, fast.L, self.O, op._delay.ring_view, block,
                                     block.shape[0] - len(rows) + self._j, S, m, k, base,
                                     self.kind))
        if j == 0:
            self.sync()
            return 0
        self._hot = True
        self._j += j
        self._t_last = t_last = (k + j - 1) * base
        dev._t = st._now = t_last  # (the time a frame received next is seen at)
        # the operator's intent (handle.intent's lists) kept current: an observer that
        # reads only it needs no sync (runtime.loop.Task.reads_stations)
        X, XD = op._lag.x, op._lag.xd
        a = self._lag_at
        X[0], X[1], X[2], XD[0], XD[1], XD[2] = self.O[a:a + 6].tolist()
        self.spans += 1
        self.ticks += j
        return j

    _hot = False
    #: Ticks run since the arrays were packed: the rows of the noise block used (the list
    #: of rows drops them at the write-back) and the ticks the write-back counts.
    _j = 0
    _t_last = 0.0

    def sync(self, keep: bool = False) -> None:
        """The state the spans since the last sync left (``_j`` ticks, the last at
        ``_t_last`` s), from the arrays into the Python objects: the operator's, the
        handle's reading, the station's and the compiled path's (its write-back of the last
        tick, then the counters of the others). Nothing to do when they are up to date.

        ``keep``: the arrays stay the state of record (the next span goes on from them,
        not from the objects packed again) for readers that change none of the objects
        before it (:meth:`OperatorStation.span_view
        <hydrohaptic.runtime.operator_station.OperatorStation.span_view>`); the counts
        written back start again from zero in the arrays."""
        if not self._hot:
            return
        self._hot = False
        j, t_last = self._j, self._t_last
        if j == 0:  # no span since the last sync that kept the arrays: the objects are
            self._hot = keep  # up to date
            return
        st, dev, op, fast = self.station, self.device, self.op, self.fast
        self._unpack(op, self._o_buf, j)
        # the handle's reading at the last tick (the master's state before its step)
        r = dev._reading
        a, b = self._xf
        W = fast.W
        rx, rxd = r.x, r.xd
        rx[0], rx[1], rx[2] = W[a:a + 3].tolist()
        rxd[0], rxd[1], rxd[2] = W[b:b + 3].tolist()
        if not r.enable:
            t_fb = dev.t_first_feedback
            r.enable = t_fb is not None and t_last >= t_fb + dev.t_enable
        dev._t = t_last
        st._now = t_last
        st.reading = r
        # the compiled path's write-back counts the last tick; the others are added
        flags = W[fast.L[L_FLAGS]:fast.L[L_FLAGS] + 4].tolist()
        fast.write_back(False, self._stiff, self._intent)
        s = _S_FMT.unpack_from(self._s_buf, 0)
        scheme, guard = fast.scheme, fast.guard
        scheme.rejected += int(s[S_R_SCHEME]) - (1 if flags[0] else 0)
        guard.limited += int(s[S_LIMITED] - flags[1])
        guard.rejected += int(s[S_R_GUARD] - flags[2])
        fast.state.rejected += int(s[S_R_MASTER]) - (1 if flags[3] else 0)
        fast.state.t = s[S_ST_T]
        fast.ticks += j - 1
        if keep:  # (the rows used are dropped from the list: counted from here on)
            self._hot = True
            self._j = 0
            self.O[self._rejected_at] = 0.0
            S = self.S
            S[S_R_SCHEME] = S[S_LIMITED] = S[S_R_GUARD] = S[S_R_MASTER] = 0.0
