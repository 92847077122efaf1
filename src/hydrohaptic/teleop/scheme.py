"""A teleoperation scheme: a command law, a feedback law and an axis map, composed.

:class:`Scheme` is the master-side computation of one 1 kHz step: from the handle state
and the latest endpoint-force estimate it gives the slave command in the cabin frame
(a tip displacement reference for position schemes, a tip velocity for rate schemes),
the feedback force for the master and, for stiffness or impedance schemes, the
impedance the master must render. Plain Python floats throughout (design.md section 8).

Bad input never reaches an actuator: a step whose handle state or force holds NaN/inf
(or has the wrong length) returns the neutral output — position: hold the reference;
rate: zero velocity; no feedback force; the nominal stiffness — and counts the rejection
in :attr:`Scheme.rejected`.

Example
-------
>>> from hydrohaptic.teleop import make_scheme
>>> s = make_scheme("rate-stiffness")
>>> out = s.step([0.002, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 5.0e4])
>>> out.mode, out.command[0] > 0.0
('rate', True)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from hydrohaptic.teleop.axes import AxisMap
from hydrohaptic.teleop.commands import PositionCommand, RateCommand
from hydrohaptic.teleop.feedback import FeedbackLaw
from hydrohaptic.teleop.passivity import PassivityController


@dataclass(slots=True)
class SchemeOutput:
    """One step's output.

    Attributes
    ----------
    mode : {"position", "rate"}
    command : list of float
        Cabin-frame tip displacement reference (m, position) or tip velocity (m/s, rate),
        x/y/z; undriven components 0.
    f_fb : list of float
        Feedback force per master axis, N (the master applies −f_fb).
    stiffness : list of float or None
        Handle stiffness per axis to render, N/m, or None to leave it.
    damping, mass : float or None
        Damping (N s/m) and mass (kg) to render on every axis, or None.
    rejected : bool
        True when this step's input was rejected and the output is neutral.
    """

    mode: str
    command: list[float]
    f_fb: list[float]
    stiffness: list[float] | None
    damping: float | None
    mass: float | None
    rejected: bool


def _finite(v: Sequence[float], n: int) -> bool:
    if len(v) != n:
        return False
    for a in v:
        if not math.isfinite(a):
            return False
    return True


class Scheme:
    """Command law + feedback law + axis map, stepped at ``rate_hz``.

    Parameters
    ----------
    name : str
        E.g. ``"rate-stiffness"``.
    command : PositionCommand or RateCommand
    feedback : FeedbackLaw
    axes : AxisMap, optional
        Master axes -> cabin frame; default identity on ``command.n`` axes.
    rate_hz : float
        Step rate, Hz (1000).
    passivity : bool
        Pass the feedback force of every master axis through a time-domain passivity
        observer/controller at the master port
        (:class:`hydrohaptic.teleop.passivity.PassivityController`, Ryu & Hannaford): the
        energy the teleoperator returns to the hand never exceeds what it received, so the
        loop stays passive whatever the link and machine delay. Power into the network is
        ``f_fb * xd_m`` per axis.
    alpha_max : float
        Cap on the controller's added damping, N s/m (inf: the passivity guarantee holds).
    """

    def __init__(
        self,
        name: str,
        command: PositionCommand | RateCommand,
        feedback: FeedbackLaw,
        axes: AxisMap | None = None,
        rate_hz: float = 1000.0,
        *,
        passivity: bool = False,
        alpha_max: float = math.inf,
    ) -> None:
        self.name = name
        self.command_law = command
        self.feedback = feedback
        self.axes = axes if axes is not None else AxisMap.identity(command.n)
        if self.axes.n != command.n:
            raise ValueError(f"axis map has {self.axes.n} axes, command law {command.n}")
        if not (math.isfinite(rate_hz) and rate_hz > 0.0):
            raise ValueError(f"rate_hz must be finite and > 0, got {rate_hz}")
        self.rate_hz = float(rate_hz)
        self.dt = 1.0 / self.rate_hz
        self.n = command.n
        self.rejected = 0
        self.passivity = bool(passivity)
        self.alpha_max = float(alpha_max)
        self.reset()

    @property
    def mode(self) -> str:
        """``"position"`` or ``"rate"``."""
        return self.command_law.mode

    def reset(self) -> None:
        """Clear the command and feedback state (the rejection count stays)."""
        self.command_law.reset()
        self.feedback.reset(self.n, self.dt)
        self._f_e_m = [0.0] * self.n
        self._f_fb = [0.0] * self.n
        self._K = [self.feedback.neutral_stiffness()] * self.n if (
            self.feedback.sets_stiffness or self.feedback.sets_impedance) else None
        self._out = SchemeOutput(self.mode, [0.0, 0.0, 0.0], [0.0] * self.n,
                                 None if self._K is None else list(self._K), None, None, False)
        axes = self.axes.axes
        self._identity = axes == ((0, 1.0), (1, 1.0), (2, 1.0))
        self._axes = axes
        self._sets_impedance = self.feedback.sets_impedance  # looked up once
        self.port: Any = None
        if self.passivity:
            self.port = PassivityController(self.alpha_max)
            self.port.reset((self.n,))

    def set_clutch(self, engaged: bool) -> None:
        """Release or engage the clutch (indexing for position schemes)."""
        self.command_law.set_clutch(engaged)

    def _impedance(self) -> tuple[float | None, float | None]:
        fb = self.feedback
        if fb.sets_impedance:
            return getattr(fb, "B_c", None), getattr(fb, "m_m", None)
        return None, None

    def neutral(self) -> SchemeOutput:
        """The output of a rejected step."""
        K = [self.feedback.neutral_stiffness()] * self.n if self._K is not None else None
        b, m = self._impedance()
        return SchemeOutput(self.mode, self.axes.to_cabin(self.command_law.neutral()),
                            [0.0] * self.n, K, b, m, True)

    def step(
        self, x_m: Sequence[float], xd_m: Sequence[float], f_e_C: Sequence[float]
    ) -> SchemeOutput:
        """One master-side step.

        Parameters
        ----------
        x_m, xd_m : sequence of float
            Handle position and velocity per master axis (m, m/s or rad, rad/s).
        f_e_C : sequence of 3 float
            Endpoint force estimate in the cabin frame, N: the force the machine applies on
            the environment (seed 000 eq. 3.4 convention).

        Returns
        -------
        SchemeOutput
            A new object (:meth:`update` is the same step without the copies).
        """
        o = self.update(x_m, xd_m, f_e_C)
        return SchemeOutput(o.mode, list(o.command), list(o.f_fb),
                            None if o.stiffness is None else list(o.stiffness), o.damping,
                            o.mass, o.rejected)

    def update(
        self, x_m: Sequence[float], xd_m: Sequence[float], f_e_C: Sequence[float]
    ) -> SchemeOutput:
        """:meth:`step`, returning the scheme's own :class:`SchemeOutput` updated in
        place (its lists included; valid until the next call; for the 1 kHz loop)."""
        n = self.n
        out = self._out
        ok = len(x_m) == n and len(xd_m) == n and len(f_e_C) == 3
        if ok:
            # a - a == 0.0 exactly when a is finite
            for a in x_m:
                if not (a - a == 0.0):
                    ok = False
            for a in xd_m:
                if not (a - a == 0.0):
                    ok = False
            for a in f_e_C:
                if not (a - a == 0.0):
                    ok = False
        fb_law = self.feedback
        if not ok:
            self.rejected += 1
            cmd_m = self.command_law.neutral()
            f_fb = out.f_fb
            for i in range(n):
                f_fb[i] = 0.0
            if self._K is not None:
                k0 = fb_law.neutral_stiffness()
                K_out = out.stiffness
                assert K_out is not None
                for i in range(n):
                    K_out[i] = k0
            out.rejected = True
        else:
            f_e = self._f_e_m
            axes = self._axes
            if self._identity:
                f_e[0] = 1.0 * f_e_C[0]
                f_e[1] = 1.0 * f_e_C[1]
                f_e[2] = 1.0 * f_e_C[2]
            else:
                for i in range(n):
                    j, sg = axes[i]
                    f_e[i] = sg * f_e_C[j]
            cmd_m = self.command_law.update(x_m if type(x_m) is list else list(x_m))
            fb_law.force(f_e, out.f_fb)
            if self.port is not None:
                f_pc = self.port.step(out.f_fb, xd_m, self.dt)
                f_fb_out = out.f_fb
                for i in range(n):
                    f_fb_out[i] = float(f_pc[i])
            K = self._K
            if K is not None:
                fb_law.stiffness(f_e, K)
                K_out = out.stiffness
                assert K_out is not None
                K_out[:] = K  # both n long
            out.rejected = False
        # command to the cabin frame (AxisMap.to_cabin, undriven components 0)
        c = out.command
        if self._identity:
            c[0] = 1.0 * cmd_m[0]
            c[1] = 1.0 * cmd_m[1]
            c[2] = 1.0 * cmd_m[2]
        else:
            c[0] = c[1] = c[2] = 0.0
            axes = self._axes
            for i in range(n):
                j, sg = axes[i]
                c[j] = sg * cmd_m[i]
        if self._sets_impedance:
            out.damping = getattr(fb_law, "B_c", None)
            out.mass = getattr(fb_law, "m_m", None)
        return out
