"""The reach operator: moves the tool tip to a point by sight."""

from __future__ import annotations

import math
from collections.abc import Sequence

from hydrohaptic.operator.action import Intent
from hydrohaptic.operator.base import _Operator
from hydrohaptic.operator.perception import Observation, PerceptNoise
from hydrohaptic.operator.subjects import Subject


def _finite(v: Sequence[float] | None) -> bool:
    """True for None or a sequence of finite values."""
    if v is None:
        return True
    return all(math.isfinite(a) for a in v)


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
        As in :class:`~hydrohaptic.operator.ForceTargetOperator`.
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
        self._noise = [PerceptNoise(float(z0), subject.percept_tau, dt)
                       for z0 in self.rng.standard_normal(3)]
        self.t = 0.0
        self.done = False
        self.clutch = True
        self._inside = 0.0
        self._i = [0.0] * self.n
        self._goal = [0.0] * self.n
        self.distance = math.inf

    def update(self, obs: Observation) -> Intent:
        """One step; a missing or non-finite tip position counts as rejected (no news).
        Returns the operator's own :class:`Intent` updated in place (valid until the next
        call); :meth:`step` returns a new one."""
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
        seen = self._delay.push(sample)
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
        self._lag.step(goal, z, 3)
        it = self._intent
        it.target_force = None
        it.clutch = self.clutch
        it.done = self.done
        return it

    def _index(self, goal: list[float], x_m: Sequence[float]) -> list[float]:
        """Indexing: intent at the edge with error left: release, re-centre, engage near 0."""
        xm = self.x_max
        if self.clutch:
            if any(abs(self._lag.x[i]) >= 0.95 * xm and abs(goal[i]) > xm
                   for i in range(self.n)):
                self.clutch = False
        if not self.clutch:
            if all(abs(x) <= 0.1 * xm for x in x_m):
                self.clutch = True
                return goal
            return [0.0] * self.n
        return goal
