"""The operator station's 1 kHz path compiled: scheme, force guard, hand and master in one call.

On every base tick the operator station (:meth:`OperatorStation.base_tick
<hydrohaptic.runtime.operator_station.OperatorStation.base_tick>`) scales the handle
reading to the master's range, runs the scheme (:meth:`hydrohaptic.teleop.Scheme.update`),
bounds and ramps the feedback force (:meth:`ForceGuard.apply_into
<hydrohaptic.runtime.safety.ForceGuard.apply_into>`) and renders it on the handle
(:meth:`OperatorModelHandle.render
<hydrohaptic.devices.operator_model.OperatorModelHandle.render>`: stiffness cue, the
passive hand's force, one master step). In Python that is about ten calls and a few
hundred bytecodes a tick; :class:`CompiledOperatorPath` runs the same steps as one numba
kernel over one flat array, when every block is one it has a twin of:

* the scheme's laws (:mod:`hydrohaptic.teleop.scheme_kernel`: rate or position command;
  no, direct-force or stiffness feedback; no passivity port);
* the handle is an :class:`~hydrohaptic.devices.operator_model.OperatorModelHandle`
  whose master steps by the base class's step with no extra force
  (:mod:`hydrohaptic.master.step_kernel`) and whose hand is a
  :class:`~hydrohaptic.operator.PassiveHand`.

Otherwise the station runs the Python blocks (a real handle, the gimbal joystick, an
impedance-matching or passivity scheme, a user's own law). The simulated operator's
decision (``operator.update``, in :meth:`OperatorModelHandle.read`) stays Python and runs
before the kernel, as before.

The Python objects stay the state of record: each tick the kernel reads the laws' state
(clutch, anchors, ``K_c``), the master's state and rendered stiffness and writes them
back, so resets, clutching and impedance changes act as before. Every operation is the
reference's in its order (no fast-math): the outputs are equal to the bit
(``tests/runtime/test_operator_kernel.py``: each twin, the station tick, the closed loop's
traces).
"""

from __future__ import annotations

import struct
import sys
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hydrohaptic.hydraulics import _jit, flush_if_callees_changed
from hydrohaptic.master.step_kernel import master_step_kernel
from hydrohaptic.master.step_kernel import supported as master_supported
from hydrohaptic.teleop.scheme_kernel import (
    CMD_POSITION,
    FB_STIFFNESS,
    scheme_codes,
    scheme_update_kernel,
)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Blocks of the flat array ``W``, in order, and their sizes for ``n`` axes: constants
#: (written once), the inputs of a tick (written in one slice; the master's state and the
#: laws' state are updated in place), the outputs (read back in one slice), the position
#: law's reference and anchors (``PSTATE``: written and read back, a slice of their own,
#: on a position scheme's ticks only; stale and unread on a rate scheme's) and work space.
BLOCKS: tuple[tuple[str, str], ...] = (
    ("P", "11"), ("AXJ", "n"), ("AXSG", "n"), ("XR", "1"), ("GFMAX", "n"), ("GRACE", "1"),
    ("RAMP", "1"), ("HAND", "4"), ("LO", "n"), ("HI", "n"), ("FMAX", "n"), ("DTM", "1"),
    ("MASS", "n"), ("DAMP", "n"),
    ("XF", "n"), ("XDF", "n"), ("FE", "3"), ("AGE", "1"), ("INTENT", "1"), ("XDES", "n"),
    ("XDDES", "n"), ("MX", "n"), ("MXD", "n"), ("KM", "n"), ("STATE", "n+2"),
    ("CMDO", "3"), ("FOUT", "n"), ("KOUT", "n"), ("FCMD", "n"), ("SAT", "1"), ("STOP", "1"),
    ("FHAND", "n"), ("FLAGS", "4"), ("PSTATE", "3n"),
    ("XM", "n"), ("XDM", "n"), ("FEM", "n"), ("FFB", "n"), ("END", "0"),
)
(L_P, L_AXJ, L_AXSG, L_XR, L_GFMAX, L_GRACE, L_RAMP, L_HAND, L_LO, L_HI, L_FMAX, L_DTM,
 L_MASS, L_DAMP, L_XF, L_XDF, L_FE, L_AGE, L_INTENT, L_XDES, L_XDDES, L_MX, L_MXD, L_KM,
 L_STATE, L_CMDO, L_FOUT, L_KOUT, L_FCMD, L_SAT, L_STOP, L_FHAND, L_FLAGS, L_PSTATE, L_XM,
 L_XDM, L_FEM, L_FFB, L_END) = range(len(BLOCKS))
#: Settings after the block offsets in ``L``: axes, command and feedback codes, whether
#: the handle renders the stiffness cue.
L_N, L_CMD, L_FB, L_RENDER_K = range(len(BLOCKS), len(BLOCKS) + 4)
L_SIZE = len(BLOCKS) + 4


def layout(n: int) -> NDArray[np.int64]:
    """Offsets of :data:`BLOCKS` in ``W`` for ``n`` axes (``L[L_END]``: the size)."""
    sizes = {"n": n, "1": 1, "3": 3, "4": 4, "11": 11, "n+2": n + 2, "3n": 3 * n, "0": 0}
    L = np.zeros(L_SIZE, dtype=np.int64)
    at = 0
    for i, (_, size) in enumerate(BLOCKS):
        L[i] = at
        at += sizes[size]
    L[L_N] = n
    return L


@_jit
def hand_force_kernel(n: int, K_h: float, B_h: float, f_max: float, x_des: FloatArray,
                      xd_des: FloatArray, x_m: FloatArray, xd_m: FloatArray,
                      out: FloatArray) -> None:
    """:meth:`PassiveHand.force_into <hydrohaptic.operator.PassiveHand.force_into>`:
    ``B_h (xd_des - xd_m) + K_h (x_des - x_m)`` clipped to ``±f_max``, zero where not
    finite (N per axis)."""
    for i in range(n):
        f = B_h * (xd_des[i] - xd_m[i]) + K_h * (x_des[i] - x_m[i])
        f = f_max if f > f_max else -f_max if f < -f_max else f
        out[i] = f if f - f == 0.0 else 0.0


@_jit
def guard_kernel(n: int, f: FloatArray, age: float, f_max: FloatArray, grace: float,
                 ramp: float, out: FloatArray) -> tuple[int, int]:
    """:meth:`ForceGuard.apply_into <hydrohaptic.runtime.safety.ForceGuard.apply_into>`:
    the force bounded per axis and ramped to zero with the feedback's age (s); returns
    (axes limited, 1 if the input was not finite else 0)."""
    if 0.0 <= age <= grace:
        s = 1.0
    elif not (age - age == 0.0) or age >= grace + ramp:  # ForceGuard.scale
        s = 0.0
    elif age <= grace:
        s = 1.0
    else:
        s = 1.0 - (age - grace) / ramp
    bad = 0.0
    limited = 0
    for i in range(n):
        v = f[i]
        bad += v * 0.0
        fm = f_max[i]
        if v > fm or v < -fm:
            limited += 1
            v = fm if v > 0.0 else -fm
        out[i] = v * s
    if bad != 0.0 and not (bad == 0.0):
        for i in range(n):
            out[i] = 0.0
        return limited, 1
    return limited, 0


@_jit
def operator_tick_kernel(W: FloatArray, L: IntArray) -> None:
    """Scheme, guard and render of one operator-station tick over the flat array ``W``
    (layout ``L``; see :class:`CompiledOperatorPath`)."""
    n = L[L_N]
    x_m = W[L[L_XM]:L[L_XM] + n]
    xd_m = W[L[L_XDM]:L[L_XDM] + n]
    xr = W[L[L_XR]]
    xf = W[L[L_XF]:L[L_XF] + n]
    xdf = W[L[L_XDF]:L[L_XDF] + n]
    for i in range(n):
        x_m[i] = xf[i] * xr
        xd_m[i] = xdf[i] * xr
    f_ffb = W[L[L_FFB]:L[L_FFB] + n]
    K_out = W[L[L_KOUT]:L[L_KOUT] + n]
    flags = W[L[L_FLAGS]:L[L_FLAGS] + 4]
    flags[0] = scheme_update_kernel(
        n, L[L_CMD], L[L_FB], W[L[L_P]:L[L_P] + 11], W[L[L_AXJ]:L[L_AXJ] + n],
        W[L[L_AXSG]:L[L_AXSG] + n], x_m, xd_m, W[L[L_FE]:L[L_FE] + 3],
        W[L[L_STATE]:L[L_STATE] + n + 2], W[L[L_PSTATE]:L[L_PSTATE] + 3 * n],
        W[L[L_FEM]:L[L_FEM] + n],
        W[L[L_CMDO]:L[L_CMDO] + 3], f_ffb, K_out)
    f_out = W[L[L_FOUT]:L[L_FOUT] + n]
    limited, rej = guard_kernel(n, f_ffb, W[L[L_AGE]], W[L[L_GFMAX]:L[L_GFMAX] + n],
                                W[L[L_GRACE]], W[L[L_RAMP]], f_out)
    flags[1] = limited
    flags[2] = rej
    # render: the stiffness cue (finite and >= 0, else the master keeps its own)
    K_m = W[L[L_KM]:L[L_KM] + n]
    if L[L_FB] == FB_STIFFNESS and L[L_RENDER_K] != 0:
        for i in range(n):
            k_i = K_out[i]
            if k_i - k_i == 0.0 and k_i >= 0.0:
                K_m[i] = k_i
    flags[3] = 0.0
    if W[L[L_INTENT]] == 0.0:  # render before any read: nothing intended yet
        return
    h = L[L_HAND]
    f_hand = W[L[L_FHAND]:L[L_FHAND] + n]
    mx = W[L[L_MX]:L[L_MX] + n]
    mxd = W[L[L_MXD]:L[L_MXD] + n]
    hand_force_kernel(n, W[h], W[h + 1], W[h + 2], W[L[L_XDES]:L[L_XDES] + n],
                      W[L[L_XDDES]:L[L_XDDES] + n], mx, mxd, f_hand)
    sat = W[L[L_FEM]:L[L_FEM] + n]  # the per-axis flags, as masks in SAT and STOP
    stop = W[L[L_XM]:L[L_XM] + n]  # (x_m is not needed after the scheme)
    flags[3] = master_step_kernel(
        n, W[L[L_DTM]], W[h + 3], mx, mxd, W[L[L_FCMD]:L[L_FCMD] + n],
        sat, stop, W[L[L_MASS]:L[L_MASS] + n],
        W[L[L_DAMP]:L[L_DAMP] + n], K_m, W[L[L_LO]:L[L_LO] + n], W[L[L_HI]:L[L_HI] + n],
        W[L[L_FMAX]:L[L_FMAX] + n], f_hand, f_out)
    m_sat = 0.0
    m_stop = 0.0
    for i in range(n):
        m_sat += sat[i] * 2.0 ** i
        m_stop += stop[i] * 2.0 ** i
    W[L[L_SAT]] = m_sat
    W[L[L_STOP]] = m_stop


flush_if_callees_changed(operator_tick_kernel,
                          (sys.modules[master_step_kernel.__module__],
                           sys.modules[scheme_update_kernel.__module__]))


class CompiledOperatorPath:
    """The compiled tick of one operator station (see the module docstring); build it
    with :meth:`build`, which returns None when a block has no twin.

    ``W`` holds :data:`BLOCKS` at the offsets :func:`layout` gives (``L``).
    """

    def __init__(self, station: Any, codes: tuple[int, int, FloatArray]) -> None:
        scheme, guard, dev = station.scheme, station.guard, station.device
        master, hand = dev.master, dev.hand
        n = scheme.n
        self.n = n
        self.station, self.scheme, self.guard, self.device = station, scheme, guard, dev
        self.master, self.state = master, dev.state
        cmd, fb, p = codes
        self.cmd_kind, self.fb_kind = cmd, fb
        L = layout(n)
        L[L_CMD], L[L_FB] = cmd, fb
        L[L_RENDER_K] = 1 if dev._render_k else 0
        self.L = L
        W = np.zeros(int(L[L_END]))
        self.W = W

        def put(block: int, values: Any) -> None:
            v = np.asarray(values, dtype=float).ravel()
            W[L[block]:L[block] + v.size] = v

        put(L_P, p)
        put(L_AXJ, [float(j) for j, _ in scheme.axes.axes])
        put(L_AXSG, [float(sg) for _, sg in scheme.axes.axes])
        put(L_XR, station._x_range)
        put(L_GFMAX, guard.f_max)
        put(L_GRACE, guard.grace)
        put(L_RAMP, guard.ramp)
        put(L_HAND, [hand.K_h, hand.B_h, hand.f_max, hand.m_h])
        put(L_LO, master._lo[:n])
        put(L_HI, master._hi[:n])
        put(L_FMAX, master._fmax[:n])
        put(L_DTM, master.dt)
        self._impedance: tuple[Any, Any] = (None, None)
        # the inputs are packed and the outputs unpacked by struct, straight from and to
        # Python floats (numpy's conversion of a list costs more than the kernel)
        n_in = int(L[L_CMDO] - L[L_XF])
        self._in_fmt = struct.Struct(f"={n_in}d")
        self._in_at = 8 * int(L[L_XF])
        n_back = int(L[L_PSTATE] - L[L_MX])  # master, laws' state and the outputs
        self._back_fmt = struct.Struct(f"={n_back}d")
        self._back_at = 8 * int(L[L_MX])
        # the position law's state: in and out only for a position command
        self._pstate_fmt = struct.Struct(f"={3 * n}d")
        self._pstate_at = 8 * int(L[L_PSTATE])
        self._buf = memoryview(W.data).cast("B")  # W's bytes, for struct
        self._zeros = [0.0] * n
        self._dt = master.dt
        self._stiffness_out = scheme._out.stiffness
        # the laws whose kinds and gains the layout holds (a law put in their place needs
        # a new path)
        self._cmd_law, self._fb_law = scheme.command_law, scheme.feedback
        self._hand = hand
        self._render_k = dev._render_k
        self._masks = (0.0, 0.0)
        self._scratch = [0.0, 0.0, 0.0]  # targets of values a law without them returns
        #: Ticks run by the kernel.
        self.ticks = 0

    @classmethod
    def build(cls, station: Any) -> CompiledOperatorPath | None:
        """The compiled path of ``station`` or None (a block without a twin, or no numba:
        the kernel run as plain Python would be slower than the Python blocks)."""
        from hydrohaptic.devices.operator_model import OperatorModelHandle
        from hydrohaptic.hydraulics import HAVE_NUMBA
        from hydrohaptic.operator import PassiveHand
        from hydrohaptic.runtime.safety import ForceGuard

        dev, scheme = station.device, station.scheme
        if not HAVE_NUMBA:
            return None
        if type(dev) is not OperatorModelHandle or type(station.guard) is not ForceGuard:
            return None
        if type(dev.hand) is not PassiveHand or not master_supported(dev.master):
            return None
        codes = scheme_codes(scheme)
        n = scheme.n
        if (codes is None or dev.master.dof != n or station.guard.n != n
                or len(dev.f_fb) != n):
            return None
        if (codes[1] == FB_STIFFNESS) != (scheme._out.stiffness is not None):
            return None
        return cls(station, codes)

    def current(self) -> bool:
        """Whether the blocks this path was built from are still the station's (a hand,
        master, scheme or guard put in their place after the station opened needs a new
        path: :meth:`OperatorStation.base_tick` builds one, or runs the Python blocks)."""
        st, dev = self.station, self.device
        return (st.device is dev and dev.hand is self._hand and dev.master is self.master
                and dev.state is self.state and st.scheme is self.scheme
                and st.guard is self.guard and dev._render_k == self._render_k
                and self.scheme._out.stiffness is self._stiffness_out
                and self.scheme.command_law is self._cmd_law
                and self.scheme.feedback is self._fb_law)

    def tick(self, x: Any, xd: Any, f_e: Any, age: float) -> None:
        """One tick from the handle reading (fractions ``x``, ``xd``), ``f_e`` (cabin, N)
        and the feedback's age (s): the station's ``command``, ``f_out`` and
        ``stiffness``, the laws' state, the handle's rendered stiffness, hand force and
        master state and every counter, as the Python blocks leave them."""
        position, stiff, intent = self.pack(x, xd, f_e, age)
        operator_tick_kernel(self.W, self.L)
        self.write_back(position, stiff, intent)

    def pack(self, x: Any, xd: Any, f_e: Any, age: float) -> tuple[bool, bool, Any]:
        """A tick's inputs into ``W`` (the handle reading, ``f_e``, the age, the intent,
        the master's and the laws' state); returns (position command, stiffness
        feedback, the handle's intent) for :meth:`write_back`."""
        n = self.n
        scheme, dev, master, st = self.scheme, self.device, self.master, self.state
        cmd, fb = scheme.command_law, scheme.feedback
        W = self.W
        intent = dev.intent
        if master.mass is not self._impedance[0] or master.damping is not self._impedance[1]:
            L = self.L  # set_impedance replaces the lists: read them again
            self._impedance = (master.mass, master.damping)
            W[L[L_MASS]:L[L_MASS] + n] = master.mass
            W[L[L_DAMP]:L[L_DAMP] + n] = master.damping
        z = self._zeros
        position = self.cmd_kind == CMD_POSITION
        stiff = self.fb_kind == FB_STIFFNESS
        if n != 3:
            x, xd = x[:n], xd[:n]
        if intent is None:
            x_des = xd_des = z
            has = 0.0
        else:
            x_des, xd_des, has = intent.x_des, intent.xd_des, 1.0
        self._in_fmt.pack_into(
            self._buf, self._in_at, *x, *xd, *f_e, age, has, *x_des, *xd_des, *st.x, *st.xd,
            *master.stiffness, *(fb.K_c if stiff else z), 1.0 if cmd.engaged else 0.0,
            1.0 if position and cmd._retake else 0.0)
        if position:
            self._pstate_fmt.pack_into(self._buf, self._pstate_at, *cmd.ref, *cmd._anchor_m,
                                       *cmd._anchor_ref)
        return position, stiff, intent

    def write_back(self, position: bool, stiff: bool, intent: Any) -> None:
        """The kernel's outputs and state from ``W`` into the Python objects (see
        :meth:`tick`), with one tick's counters."""
        n = self.n
        scheme, dev, master, st = self.scheme, self.device, self.master, self.state
        cmd, fb = scheme.command_law, scheme.feedback
        # b: master x, xd, stiffness (n each), laws' state (K_c (n), engaged, re-take),
        # then the outputs: command (3), f_out, scheme stiffness, f_cmd (n each), saturated
        # and at-stop masks, hand force (n), counters (4)
        b = self._back_fmt.unpack_from(self._buf, self._back_at)
        if n == 3 and not position and intent is not None:
            self._write_back_3(b, stiff)
            return
        o = 4 * n + 2
        station = self.station
        station.command[:] = b[o:o + 3]
        f_out = station.f_out
        f_out[:] = b[o + 3:o + 3 + n]
        if stiff:
            self._stiffness_out[:] = b[o + 3 + n:o + 3 + 2 * n]
            fb.K_c[:] = b[3 * n:4 * n]
        station.stiffness = self._stiffness_out  # the scheme's own list, or None
        if position:
            pb = self._pstate_fmt.unpack_from(self._buf, self._pstate_at)
            cmd.ref[:] = pb[0:n]
            cmd._anchor_m[:] = pb[n:2 * n]
            cmd._anchor_ref[:] = pb[2 * n:3 * n]
            cmd._retake = b[4 * n + 1] != 0.0
        master.stiffness[:] = b[2 * n:3 * n]
        f_fb = dev.f_fb
        f_fb[:] = f_out
        dev.obs.f_felt = f_fb
        a = o + 3 + 3 * n
        r_scheme, limited, r_guard, r_master = b[a + n + 2:a + n + 6]
        self._count(r_scheme, limited, r_guard)
        if intent is None:
            return
        st.x[:] = b[0:n]
        st.xd[:] = b[n:2 * n]
        st.f_cmd[:] = b[o + 3 + 2 * n:a]
        masks = b[a:a + 2]
        if masks != self._masks:  # the flags change seldom: lists rebuilt only then
            self._masks = masks
            sat, stop = int(masks[0]), int(masks[1])
            st.saturated[:] = [bool(sat >> i & 1) for i in range(n)]
            st.at_stop[:] = [bool(stop >> i & 1) for i in range(n)]
        dev.f_hand[:] = b[a + 2:a + 2 + n]
        if r_master:
            st.rejected += 1
        st.t += self._dt

    def _count(self, r_scheme: float, limited: float, r_guard: float) -> None:
        """The tick's counters from the kernel's flags: the scheme's rejected input, the
        guard's limited axes and rejected force, the path's ticks."""
        scheme = self.scheme
        if r_scheme:
            scheme.rejected += 1
            scheme._out.rejected = True
        else:
            scheme._out.rejected = False
        if limited:
            self.guard.limited += int(limited)
        if r_guard:
            self.guard.rejected += 1
        self.ticks += 1

    def _write_back_3(self, b: tuple[float, ...], stiff: bool) -> None:
        """:meth:`tick`'s write-back for three axes, a rate command and an intent (the
        common case), as one unpacking into the lists (the general code's slices cost
        more than the kernel)."""
        station, dev, st, master = self.station, self.device, self.state, self.master
        X, XD, K = st.x, st.xd, master.stiffness
        kc = self.scheme.feedback.K_c if stiff else self._scratch
        ks = self._stiffness_out if stiff else self._scratch
        c, fo, fc, fh = station.command, station.f_out, st.f_cmd, dev.f_hand
        (X[0], X[1], X[2], XD[0], XD[1], XD[2], K[0], K[1], K[2], kc[0], kc[1], kc[2],
         _, _,
         c[0], c[1], c[2], fo[0], fo[1], fo[2], ks[0], ks[1], ks[2], fc[0], fc[1], fc[2],
         m_sat, m_stop, fh[0], fh[1], fh[2], r_scheme, limited, r_guard, r_master) = b
        station.stiffness = self._stiffness_out  # the scheme's own list, or None
        f_fb = dev.f_fb
        f_fb[0], f_fb[1], f_fb[2] = fo[0], fo[1], fo[2]
        dev.obs.f_felt = f_fb
        self._count(r_scheme, limited, r_guard)
        if m_sat != self._masks[0] or m_stop != self._masks[1]:
            self._masks = (m_sat, m_stop)
            sat, stop = int(m_sat), int(m_stop)
            st.saturated[:] = [bool(sat >> i & 1) for i in range(3)]
            st.at_stop[:] = [bool(stop >> i & 1) for i in range(3)]
        if r_master:
            st.rejected += 1
        st.t += self._dt
