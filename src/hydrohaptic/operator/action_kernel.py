"""The neuromuscular lag's step compiled: the twin of :meth:`NeuromuscularLag.step
<hydrohaptic.operator.action.NeuromuscularLag.step>`, for the operators' compiled steps
(:mod:`hydrohaptic.operator.force_target_kernel`, :mod:`hydrohaptic.operator.reach_kernel`).

The same operations in the same order (no fast-math): the goal clipped to ±x_max, an axis
whose goal equals its command left at rest, else the backward-Euler step of the lag and
the motor noise that scales with the distance; the operators' twins are checked to the bit
against their Python steps, this step included (``tests/runtime/test_operator_span.py``,
``tests/test_reach_kernel.py``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from hydrohaptic.hydraulics import _jit

FloatArray = NDArray[np.float64]


@_jit
def lag_step_kernel(x: FloatArray, xd: FloatArray, goal: FloatArray, z: FloatArray,
                    z_first: int | np.int64, k: float, x_max: float, sdk: float, noisy: bool,
                    dt: float) -> None:
    """One step of the lag's intended position ``x`` (m) and velocity ``xd`` (m/s), in
    place, towards ``goal`` (m per axis) with the standard normals ``z[z_first + i]``;
    ``k`` the fraction of the distance covered a step, ``sdk`` the motor noise's relative
    SD times ``k``, ``noisy`` whether there is any, ``dt`` the step (s)."""
    for i in range(x.size):
        g = goal[i]
        g = x_max if g > x_max else -x_max if g < -x_max else g
        prev = x[i]
        if g == prev:
            xd[i] = 0.0
        else:
            d = g - prev
            new = prev + k * d
            if noisy:
                new += sdk * abs(d) * z[z_first + i]
            xd[i] = (new - prev) / dt
            x[i] = new
