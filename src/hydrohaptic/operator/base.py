"""What every simulated operator shares: its subject, its noise stream, its reaction delay
and its neuromuscular lag.

Every random draw comes from a numpy :class:`~numpy.random.Generator` seeded by the
caller (:func:`operator_rng`), so a run is reproducible. The standard normals of the
perception and motor noise are drawn :data:`NOISE_BLOCK` steps at a time (one row per
step: a block of numpy draws costs far less in the 1 kHz loop than a ``random.gauss`` call
per draw).
"""

from __future__ import annotations

import math
import random
from typing import Any

import numpy as np

from hydrohaptic.operator.action import Intent, NeuromuscularLag
from hydrohaptic.operator.hand import PassiveHand
from hydrohaptic.operator.perception import Observation, ReactionDelay
from hydrohaptic.operator.subjects import Subject

#: Steps of standard normals an operator draws at a time.
NOISE_BLOCK = 1024


def operator_rng(seed: int | str | bytes | None) -> np.random.Generator:
    """The numpy generator of an operator seeded with ``seed`` (anything
    :class:`random.Random` takes): seeded through ``random.Random(seed)``, so that its
    stream is not the one ``np.random.default_rng(seed)`` gives the plant's sensors."""
    return np.random.default_rng(random.Random(seed).getrandbits(128))


class _Operator:
    """Shared machinery: the reaction delay (:attr:`_delay`), the neuromuscular lag and
    motor noise (:attr:`_lag`), and the noise stream: ``n_noise`` standard normals a step
    (:meth:`_normals`), drawn :data:`NOISE_BLOCK` steps at a time from :attr:`rng`.

    Parameters
    ----------
    subj : Subject
    n_axes : int
        Master axes.
    x_max : float
        Largest intended handle excursion, m.
    seed : int
    dt : float
        Step, s.
    n_noise : int
        Standard normals a step.
    """

    def __init__(self, subj: Subject, n_axes: int, x_max: float, seed: int,
                 dt: float, n_noise: int) -> None:
        if not (math.isfinite(x_max) and x_max > 0.0):
            raise ValueError(f"x_max must be finite and > 0, got {x_max}")
        self.subject = subj
        self.n = n_axes
        self.x_max = float(x_max)
        self.dt = float(dt)
        self.rng = operator_rng(seed)
        self._n_noise = n_noise
        #: The current block's rows not yet used, the next one last (the first call of
        #: _normals draws a block).
        self._noise_rows: list[list[float]] = []
        # percepts: tuples (reach), floats (force)
        self._delay: ReactionDelay[Any] = ReactionDelay(subj.reaction_delay, self.dt)
        self._lag = NeuromuscularLag(n_axes, subj.neuro_cutoff_hz, self.x_max,
                                     subj.motor_noise, self.dt)
        self.rejected = 0
        #: The intent :meth:`update` returns: one object, its lists the operator's own.
        self._intent = Intent(self._lag.x, self._lag.xd, None, True, False)

    @property
    def hand(self) -> PassiveHand:
        """The subject's hand."""
        return self.subject.hand

    def _normals(self) -> list[float]:
        """This step's ``n_noise`` standard normals (one row of the current block)."""
        rows = self._noise_rows
        if not rows:
            block = self._noise_block = self.rng.standard_normal((NOISE_BLOCK, self._n_noise))
            rows = self._noise_rows = block.tolist()
            rows.reverse()  # the rows in order, from the end: list.pop() a step
        return rows.pop()

    #: The current block of normals as drawn (NOISE_BLOCK x n_noise): its row
    #: ``NOISE_BLOCK - len(_noise_rows)`` is the next :meth:`_normals` returns (what a
    #: compiled twin of a step reads; it then drops the rows it used from the list).
    _noise_block: np.ndarray | None = None

    def step(self, obs: Observation) -> Intent:
        """One step; returns a new :class:`Intent` (see :meth:`update`)."""
        it = self.update(obs)
        return Intent(list(it.x_des), list(it.xd_des), it.target_force, it.clutch, it.done)

    def update(self, obs: Observation) -> Intent:
        """As :meth:`step`, returning the operator's own :class:`Intent`, updated in
        place (valid until the next call; for the 1 kHz loop)."""
        raise NotImplementedError
