"""A simulated operator holding a master model: the handle device of a simulated session.

:class:`OperatorModelHandle` puts any simulated operator (an object with ``update(obs) ->
Intent`` and a ``hand``, e.g. :class:`~hydrohaptic.operator.ForceTargetOperator`,
:class:`~hydrohaptic.operator.ReachOperator`) and its passive hand on any
:class:`~hydrohaptic.master.MasterDevice` (the maglev wrist, the seed-001 gimbal
joystick) behind the :class:`~hydrohaptic.devices.base.HandleDevice` interface, so that
the operator station runs it exactly as it runs a gamepad or a real haptic device.

One base tick of the operator station, in order (the order of seed 000's loop):

1. :meth:`feedback` and :meth:`machine_status` (when a feedback frame arrives): the
   endpoint force shown to the operator, the tip position seen, whether the machine is
   armed (the operator holds the handle centred and presses enable until it is, then
   begins the task);
2. :meth:`read`: the operator perceives (handle position and rate, the force and
   stiffness felt during the last tick, the display) and sets its intent; the reading is
   the handle position as a fraction of the master's range and the intent's clutch;
3. the station's scheme computes the feedback force and stiffness;
4. :meth:`render`: the stiffness cue is set on the master, the hand pushes towards the
   intent and the master integrates one tick under hand and feedback force.

Example
-------
>>> from hydrohaptic.master import MaglevMaster
>>> from hydrohaptic.operator import PassiveHand
>>> class Hold:  # an operator that keeps the handle 1 mm forward
...     hand = PassiveHand(); done = False; rejected = 0
...     def update(self, obs):
...         from hydrohaptic.operator import Intent
...         return Intent([1e-3, 0.0, 0.0], [0.0] * 3, None, True, False)
>>> dev = OperatorModelHandle(Hold(), MaglevMaster(3))
>>> dev.machine_status(True)  # the machine is armed: the task begins
>>> for k in range(2000):
...     _ = dev.read(k * 1e-3); dev.render([0.0] * 3, None)
>>> round(dev.state.x[0] * 1e3, 3)  # mm: K_h x_des / (K_h + K_c) = 200 * 1 / (200 + 300)
0.4
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

from hydrohaptic.devices.base import HandleDevice, HandleReading
from hydrohaptic.master import MasterDevice
from hydrohaptic.operator import Intent, Observation


class OperatorModelHandle(HandleDevice):
    """A simulated operator and hand on a master model, as a handle device.

    Parameters
    ----------
    operator : object
        ``update(obs: Observation) -> Intent`` and ``hand`` (a
        :class:`~hydrohaptic.operator.PassiveHand`); ``done`` and ``rejected`` are read
        when present.
    master : MasterDevice
        Stepped once per :meth:`render` (its ``rate_hz`` must be the station's base rate).
    to_master : callable, optional
        Cabin-frame force (3,) -> master axes: what the display shows (default the
        first ``master.n`` components).
    sees_tip : bool
        The operator watches the tip (``Observation.p_tip``; reach tasks).
    t_enable : float
        How long after the first feedback frame (the machine paired and answering) the
        operator presses enable, s: the machine arms on a rising edge of enable, so the
        station must have sent at least one command with enable released by then (two
        command periods is enough).
    """

    name = "operator-model"

    def __init__(self, operator: Any, master: MasterDevice, *,
                 to_master: Callable[[Sequence[float]], list[float]] | None = None,
                 sees_tip: bool = False, t_enable: float = 0.0) -> None:
        super().__init__()
        if not (math.isfinite(t_enable) and t_enable >= 0.0):
            raise ValueError(f"t_enable must be finite and >= 0 s, got {t_enable!r}")
        self.op = operator
        self.hand = operator.hand
        self.master = master
        self.state = master.initial_state()
        n = master.dof
        # (axis, 1 / half-range) of the handle axes reported (at most three)
        self._inv_range = [(i, 1.0 / lim.upper) for i, lim in enumerate(master.limits[:3])]
        self._to_master = to_master
        self._render_k = True
        self.f_fb = [0.0] * n
        self.f_hand = [0.0] * n
        self.obs = Observation(self.state.x, self.state.xd, None, master.stiffness,
                               None, None)
        self._sees_tip = bool(sees_tip)
        self.t_enable = float(t_enable)
        self.intent: Intent | None = None
        #: Station time the operator first pressed "stop", s (None: not yet).
        self.t_done: float | None = None
        #: Called with that time, once.
        self.on_done: Callable[[float], None] | None = None
        #: The machine has reported motion enabled: the task runs.
        self.machine_active = False
        self._hold = Intent([0.0] * n, [0.0] * n, None, True, False)
        #: Feedback frames seen.
        self.feedback_count = 0
        #: Station time of the first feedback frame, s.
        self.t_first_feedback: float | None = None
        self._t = 0.0
        self._reading = HandleReading(x=[0.0] * 3, xd=[0.0] * 3)

    # ------------------------------------------------------------------ HandleDevice

    @property
    def force_max(self) -> float:
        """The master's smallest per-axis force limit, N."""
        return float(min(lim.force_max for lim in self.master.limits))

    def set_impedance(self, mass: float | None, damping: float | Sequence[float] | None,
                      stiffness: float | Sequence[float] | None) -> None:
        """Program the master's impedance (impedance matching); the scheme then sets it,
        not a stiffness cue per tick."""
        m = max(mass or 0.0, self.master.mass_min[0])
        self.master.set_impedance(mass=m, damping=damping, stiffness=stiffness)
        self._render_k = False

    def feedback(self, p_tip: Sequence[float], f_e: Sequence[float]) -> None:
        """A feedback frame: the display shows ``f_e`` (cabin, N), the tip is seen at
        ``p_tip`` (cabin, m)."""
        self.feedback_count += 1
        if self.t_first_feedback is None:
            self.t_first_feedback = self._t
        f = list(f_e)
        self.obs.display_force = (self._to_master(f) if self._to_master is not None
                                  else f[: self.master.dof])
        if self._sees_tip:
            self.obs.p_tip = list(p_tip)

    def machine_status(self, active: bool) -> None:
        """The operator starts the task once the machine reports motion enabled."""
        if active:
            self.machine_active = True

    def read(self, t: float) -> HandleReading:
        """The operator's step at ``t``; the handle as a fraction of the master's range.

        Until the machine reports motion enabled the operator holds the handle centred
        (the machine arms only on enable pressed with the handle centred) and the task
        has not begun."""
        self._t = t
        intent = self.op.update(self.obs) if self.machine_active else self._hold
        self.intent = intent
        if intent.done and self.t_done is None:
            self.t_done = t
            if self.on_done is not None:
                self.on_done(t)
        st, r = self.state, self._reading
        x, xd, rx, rxd = st.x, st.xd, r.x, r.xd
        for i, inv in self._inv_range:
            rx[i] = x[i] * inv
            rxd[i] = xd[i] * inv
        if not r.enable:
            t_fb = self.t_first_feedback
            r.enable = t_fb is not None and t >= t_fb + self.t_enable
        r.clutch = intent.clutch
        return r

    def render(self, f: Sequence[float], stiffness: Sequence[float] | None) -> None:
        """Stiffness cue, hand force and one master step under the feedback force."""
        master, st = self.master, self.state
        if stiffness is not None and self._render_k:
            K = master.stiffness
            for i in range(len(K)):
                k_i = stiffness[i]
                if k_i - k_i == 0.0 and k_i >= 0.0:  # finite and >= 0, else keep
                    K[i] = k_i
        f_fb = self.f_fb
        for i in range(len(f_fb)):
            f_fb[i] = f[i]
        self.obs.f_felt = f_fb
        intent = self.intent
        if intent is None:  # render before any read: nothing intended yet
            return
        self.hand.force_into(intent.x_des, intent.xd_des, st.x, st.xd, self.f_hand)
        master.step(st, self.f_hand, f_fb, self.hand.m_h)

    @property
    def done(self) -> bool:
        """The operator pressed "stop" (a force-target trial is over)."""
        return bool(getattr(self.op, "done", False))
