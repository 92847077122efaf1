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

from hydrohaptic.teleop.axes import AxisMap
from hydrohaptic.teleop.commands import PositionCommand, RateCommand
from hydrohaptic.teleop.feedback import FeedbackLaw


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
    """

    def __init__(
        self,
        name: str,
        command: PositionCommand | RateCommand,
        feedback: FeedbackLaw,
        axes: AxisMap | None = None,
        rate_hz: float = 1000.0,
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
        """
        n = self.n
        if not (_finite(x_m, n) and _finite(xd_m, n) and _finite(f_e_C, 3)):
            self.rejected += 1
            return self.neutral()
        f_e = self._f_e_m
        self.axes.to_master_into(f_e_C, f_e)
        x = x_m if isinstance(x_m, list) else list(x_m)
        cmd = self.command_law.update(x)
        fb = self._f_fb
        self.feedback.force(f_e, fb)
        K = self._K
        if K is not None:
            self.feedback.stiffness(f_e, K)
        b, m = self._impedance()
        return SchemeOutput(self.mode, self.axes.to_cabin(cmd), list(fb),
                            None if K is None else list(K), b, m, False)
