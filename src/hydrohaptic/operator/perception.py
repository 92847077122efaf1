"""What a simulated operator senses, with its noise and its delay.

A simulated operator perceives what the feedback conveys (:class:`Observation`) with a
relative noise given by the Weber fraction W of the channel (the just-noticeable
difference over the reference; the cited figures:
:mod:`hydrohaptic.operator.subjects`). The JND is taken at 75 % correct in a two-interval
comparison of two noisy percepts, so the relative standard deviation of one percept is
σ = W / (√2 · 0.6745) ≈ 1.05 W (:func:`weber_sigma`). The noise is slowly varying (an
Ornstein-Uhlenbeck process, :class:`PerceptNoise`, with a correlation time of 0.5 s),
since a judgement does not average away over 1 ms samples.

Percepts reach the operator after the subject's reaction delay (:class:`ReactionDelay`,
the one delay line of every operator; :class:`FloatDelay` is the same line for scalar
percepts, on a ring of floats that a compiled twin can step too).
"""

from __future__ import annotations

import math
from array import array
from collections import deque
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

#: z-score of 75 % correct.
_Z75 = 0.6744897501960817

_P = TypeVar("_P")


def weber_sigma(weber: float) -> float:
    """Relative standard deviation of one percept for a Weber fraction (75 % JND).

    Parameters
    ----------
    weber : float
        Weber fraction, dimensionless.

    Returns
    -------
    float
        σ = W / (√2 z_75), dimensionless.
    """
    return weber / (math.sqrt(2.0) * _Z75)


@dataclass(slots=True)
class Observation:
    """What the operator can sense at one instant; channels not available are None.

    Attributes
    ----------
    x_m, xd_m : list of float
        Handle position and velocity (proprioception), per master axis, m and m/s.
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


class PerceptNoise:
    """Unit-variance Ornstein-Uhlenbeck noise sampled every dt, driven by the standard
    normals it is given.

    Parameters
    ----------
    z0 : float
        Initial value (a standard normal: the process starts stationary).
    tau : float
        Correlation time, s (<= 0: white).
    dt : float
        Sample period, s.

    Attributes
    ----------
    a, b : float
        ``value <- a value + b z`` with ``a = exp(-dt / tau)``, ``b = sqrt(1 - a^2)``.
    value : float
        The current sample.
    """

    __slots__ = ("a", "b", "value")

    def __init__(self, z0: float, tau: float, dt: float) -> None:
        self.a = math.exp(-dt / tau) if tau > 0.0 else 0.0
        self.b = math.sqrt(1.0 - self.a * self.a)
        self.value = z0

    def step(self, z: float) -> float:
        """Advance one sample with the standard normal ``z``; returns the new value."""
        self.value = self.a * self.value + self.b * z
        return self.value


class ReactionDelay(Generic[_P]):
    """The perception-to-action delay line: a percept pushed now comes out
    ``round(delay / dt)`` pushes later.

    Parameters
    ----------
    delay : float
        Reaction delay, s.
    dt : float
        Step, s.

    Attributes
    ----------
    steps : int
        The delay in steps (>= 0).
    """

    def __init__(self, delay: float, dt: float) -> None:
        self.steps = max(0, round(delay / dt))
        self._queue: deque[_P | None] = deque()

    def push(self, percept: _P | None) -> _P | None:
        """Push this instant's percept (None: nothing perceived), pop the one from the
        delay ago (None while the line fills)."""
        q = self._queue
        q.append(percept)
        return q.popleft() if len(q) > self.steps else None

    def clear(self) -> None:
        """Empty the line (a new trial: nothing perceived yet)."""
        self._queue.clear()


class FloatDelay:
    """:class:`ReactionDelay` (the same parameters, ``steps`` and pushes) for scalar
    percepts, on a ring of ``steps`` floats (NaN: nothing perceived) instead of a queue of
    objects: None goes in for nothing perceived and comes out as None (a NaN percept, never
    produced by the operators, would come out as None too). The ring is an ``array('d')``
    with a numpy view (:attr:`ring_view`) over the same memory, so that a compiled step
    (:mod:`hydrohaptic.operator.force_target_kernel`) pushes into the same line;
    :attr:`head` is the index of the oldest percept in it (the next to come out)."""

    __slots__ = ("steps", "head", "_ring")

    def __init__(self, delay: float, dt: float) -> None:
        self.steps = max(0, round(delay / dt))
        self._ring = array("d", [math.nan]) * max(self.steps, 1)
        self.head = 0

    @property
    def ring_view(self) -> NDArray[np.float64]:
        """The ring as a numpy array over the same memory (NaN: nothing perceived)."""
        return np.frombuffer(self._ring, dtype=np.float64)

    def push(self, percept: float | None) -> float | None:
        """Push this instant's percept (None: nothing perceived), pop the one from the
        delay ago (None while the line fills)."""
        s = self.steps
        if s == 0:
            return percept
        ring, i = self._ring, self.head
        out = ring[i]
        ring[i] = math.nan if percept is None else percept
        self.head = i + 1 if i + 1 < s else 0
        return None if out != out else out

    def clear(self) -> None:
        """Empty the line (a new trial: nothing perceived yet)."""
        self.ring_view[:] = math.nan
        self.head = 0


class VectorDelay(FloatDelay):
    """:class:`FloatDelay` for percepts of ``width`` numbers (a tuple, or None for nothing
    perceived): ``width`` floats a step on the ring, the first NaN for nothing; a pushed
    tuple comes out as a tuple of the same floats."""

    __slots__ = ("width",)

    def __init__(self, delay: float, dt: float, width: int) -> None:
        super().__init__(delay, dt)
        self.width = int(width)
        self._ring = array("d", [math.nan]) * (max(self.steps, 1) * self.width)

    def push(self, percept: tuple[float, ...] | None  # type: ignore[override]
             ) -> tuple[float, ...] | None:
        """Push this instant's percept (None: nothing perceived), pop the one from the
        delay ago (None while the line fills)."""
        s = self.steps
        if s == 0:
            return percept
        ring, i, w = self._ring, self.head, self.width
        a = i * w
        out = tuple(ring[a:a + w])
        if percept is None:
            ring[a] = math.nan
        else:
            ring[a:a + w] = array("d", percept)
        self.head = i + 1 if i + 1 < s else 0
        return None if out[0] != out[0] else out
