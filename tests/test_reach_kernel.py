"""operator.reach_kernel: the rate-mode reach step compiled, against ReachOperator.update.

A tip that answers the operator's intent (with noise), the tip missing, not finite or the
handle's position not finite at times, the reach's end left to Python: every step's state
equal to the bit, for a delay line of several steps and of none.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import random

import numpy as np
import pytest

from hydrohaptic.hydraulics import HAVE_NUMBA
from hydrohaptic.operator import Observation, ReachOperator, subject
from hydrohaptic.operator.reach_kernel import (
    R_FULL,
    R_LAG_X,
    pack_reach,
    reach_step_kernel,
    reach_step_needs_python,
    supported,
    unpack_reach,
)

pytestmark = pytest.mark.skipif(not (HAVE_NUMBA and supported(ReachOperator(
    subject("nominal"), [1.0, 0.0, 0.5]))), reason="needs numba and a Python before 3.12")


@pytest.mark.parametrize(("delay", "axes"), [
    (0.2, ((0, 1.0), (1, 1.0), (2, 1.0))),
    (0.0, ((2, -1.0), (0, 1.0), (1, 1.0))),
])
def test_reach_step_twin(delay: float, axes: tuple[tuple[int, float], ...]) -> None:
    subj = dataclasses.replace(subject("trained"), reaction_delay=delay)
    ref = ReachOperator(subj, [2.0, -0.5, 1.2], axes, seed=9, tolerance=0.1)
    twin = copy.deepcopy(ref)
    rng = random.Random(4)
    O = np.zeros(R_FULL)
    buf = memoryview(O.data).cast("B")
    tip = [0.5, 0.3, 0.1]
    kernel_steps = python_steps = reached = stopped = 0
    for k in range(7000):
        # the tip moves with the intent (2 m/s at full excursion), plus noise
        for i, (j, s) in enumerate(axes):
            tip[j] += 1e-3 * 2.0 * s * ref._lag.x[i] / ref.x_max + rng.gauss(0.0, 2e-5)
        p: list[float] | None = list(tip)
        if k % 101 == 3:
            p = None
        elif k % 97 == 11:
            p = [math.nan, tip[1], tip[2]]
        x_m = [rng.uniform(-4e-3, 4e-3) for _ in range(3)]
        if k % 89 == 17:
            x_m[1] = math.inf
        obs = Observation(x_m, [0.0] * 3, p_tip=p)
        ref.update(obs)
        pack_reach(twin, buf)
        if reach_step_needs_python(O) or not twin._noise_rows:
            twin.update(obs)
            python_steps += 1
        else:
            block = twin._noise_block
            assert block is not None
            i = block.shape[0] - len(twin._noise_rows)
            reach_step_kernel(O, O[R_LAG_X:R_LAG_X + 3], O[R_LAG_X + 3:R_LAG_X + 6],
                              twin._delay.ring_view, block[i],
                              np.array(p if p is not None else [0.0] * 3), p is not None,
                              np.array(x_m), np.empty(3))
            unpack_reach(twin, buf, 1)
            kernel_steps += 1
        for name in ("t", "distance", "_inside", "rejected", "done", "clutch"):
            assert getattr(twin, name) == getattr(ref, name), (k, name)
        assert twin._i == ref._i, k
        assert twin._lag.x == ref._lag.x and twin._lag.xd == ref._lag.xd, k
        assert [n.value for n in twin._noise] == [n.value for n in ref._noise], k
        assert len(twin._noise_rows) == len(ref._noise_rows), k
        assert twin._delay.head == ref._delay.head, k
        stopped = stopped + 1 if ref.done else 0
        if stopped > 300:  # done for 0.3 s (compiled: to the centre), then a new target
            stopped = 0
            reached += 1
            for op in (ref, twin):
                op.target = [-tip[0], tip[1] + 0.5, tip[2] - 0.3]
                op.done = False
                op._inside = 0.0
    assert kernel_steps > 3000 and python_steps > 0
    assert reached >= 1, ref.distance  # the reach ended (in Python), then went on done
    assert ref.rejected > 50
