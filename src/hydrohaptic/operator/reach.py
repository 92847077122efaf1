"""The reach operator: moves the tool tip to a point by sight."""

from __future__ import annotations

import math
from collections.abc import Sequence

from hydrohaptic.operator.action import Intent
from hydrohaptic.operator.base import _Operator
from hydrohaptic.operator.perception import Observation, PerceptNoise, VectorDelay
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
        # the seen error, three numbers: the same delay line on a ring of floats (a
        # compiled step of the station pushes into it: hydrohaptic.operator.reach_kernel)
        self._delay = VectorDelay(subject.reaction_delay, self.dt, 3)  # type: ignore[assignment]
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
        # The 1 kHz loop: every operation of the reference form (the list comprehensions,
        # min() / max(), sum()) written out in the same order on the same floats, so a
        # run is the same to the bit (tests/test_operator_bitwise.py: against the plain form).
        dt = self.dt
        self.t += dt
        z = self._normals()
        ou0, ou1, ou2 = self._noise
        n0 = ou0.value = ou0.a * ou0.value + ou0.b * z[0]
        n1 = ou1.value = ou1.a * ou1.value + ou1.b * z[1]
        n2 = ou2.value = ou2.a * ou2.value + ou2.b * z[2]
        p = obs.p_tip
        sample: tuple[float, float, float] | None = None
        if p is not None and len(p) == 3:
            p0, p1, p2 = p
            # finite: x - x is 0 for a finite x, NaN for NaN and ±inf
            if p0 - p0 == 0.0 and p1 - p1 == 0.0 and p2 - p2 == 0.0:
                x_m = obs.x_m
                for v in () if x_m is None else x_m:
                    if not v - v == 0.0:
                        break
                else:
                    tg = self.target
                    sample = (tg[0] - p0, tg[1] - p1, tg[2] - p2)
        if sample is None:
            self.rejected += 1
        seen = self._delay.push(sample)
        n = self.n
        if seen is None:
            goal = list(self._goal)
        else:
            vn = self.visual_noise
            e = (seen[0] * (1.0 + vn * n0), seen[1] * (1.0 + vn * n1),
                 seen[2] * (1.0 + vn * n2))
            e0, e1, e2 = e
            # sum() itself, not a + b + c: Python >= 3.12 sums floats with compensation
            distance = self.distance = math.sqrt(sum((e0 * e0, e1 * e1, e2 * e2)))
            inside = self._inside = self._inside + dt if distance < self.tolerance else 0.0
            subj = self.subject
            if inside >= subj.dwell:
                self.done = True
            if self.done:
                goal = [0.0] * n
            elif self.mode == "rate":
                goal = [0.0] * n
                # proportional-integral, as the force law (integral with anti-windup)
                g_d = subj.gain
                d_ref = self.d_ref
                k_i = dt * subj.integral
                xm = self.x_max
                acc = self._i
                for i, (j, s) in enumerate(self.axes):
                    r = g_d * e[j] / d_ref
                    a = acc[i] + k_i * r
                    # max(-1, min(1, a)) written out: the same choices, NaN included
                    a = a if a < 1.0 else 1.0
                    a = a if a > -1.0 else -1.0
                    acc[i] = a
                    u = r + a
                    u = u if u < 1.0 else 1.0
                    goal[i] = s * xm * (u if u > -1.0 else -1.0)
            else:
                # move the intended handle position towards where the error says it
                # should be, at the subject's bandwidth (gain, 1/s)
                rate = 0.25 * subj.gain / (subj.reaction_delay + dt)
                k_r = dt * rate
                K_pos = self.K_pos
                prev = self._goal
                goal = [0.0] * n
                for i, (j, s) in enumerate(self.axes):
                    goal[i] = prev[i] + k_r * s * e[j] / K_pos
                goal = self._index(goal, obs.x_m)
                xm = self.x_max
                clipped = [0.0] * n
                for i in range(n):
                    v = goal[i]
                    v = v if v < xm else xm
                    clipped[i] = v if v > -xm else -xm
                self._goal = clipped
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
            x = self._lag.x
            for i in range(self.n):
                if abs(x[i]) >= 0.95 * xm and abs(goal[i]) > xm:
                    self.clutch = False
                    break
        if not self.clutch:
            for v in x_m:
                if not abs(v) <= 0.1 * xm:
                    return [0.0] * self.n
            self.clutch = True
            return goal
        return goal
