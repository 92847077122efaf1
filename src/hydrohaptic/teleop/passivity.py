"""Time-domain passivity observer and controller at a port (after Ryu & Hannaford).

A control block: :class:`~hydrohaptic.teleop.scheme.Scheme` (``passivity=True``) and the
1-D loop of :func:`hydrohaptic.onedim.simulate` wrap the master port in one. Llewellyn's
frequency-domain criterion is in :mod:`hydrohaptic.analysis.passivity`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


class PassivityController:
    """Time-domain passivity observer and controller at one port (Ryu & Hannaford style).

    The observer integrates the energy that flows *into* the network behind the port,
    ``W(n) = W(n-1) + f(n) v(n) dt + alpha(n-1) v(n-1)^2 dt``; the controller adds a
    variable damper ``alpha(n) = -W(n) / (v(n)^2 dt)`` whenever ``W(n) < 0`` so the
    network never returns more energy than it received:
    ``sum f_out v dt >= 0`` at every step, whatever the delay behind the port (the bound
    uses only local measurements, so it holds for any transport delay). ``alpha`` may be
    capped by ``alpha_max`` (actuator limits), at the price of the guarantee.

    Works on floats or numpy arrays (one controller per grid point, vectorised).

    Parameters
    ----------
    alpha_max : float
        Largest damping the controller may add [N s/m].

    Examples
    --------
    >>> pc = PassivityController()
    >>> f = pc.step(force=-2.0, velocity=0.1, dt=1e-3)   # network pushes energy out
    >>> abs(float(f)) < 1e-9, float(pc.energy) >= 0.0   # the damper cancels the force
    (True, True)
    """

    def __init__(self, alpha_max: float = np.inf) -> None:
        if not alpha_max > 0:
            raise ValueError("alpha_max must be > 0")
        self.alpha_max = float(alpha_max)
        self.reset()

    def reset(self, shape: tuple[int, ...] = ()) -> None:
        """Zero the observed energy [J] and the damping [N s/m] (grid ``shape``)."""
        self.energy: FloatArray = np.zeros(shape)
        self.alpha: FloatArray = np.zeros(shape)
        self.dissipated: FloatArray = np.zeros(shape)

    def step(self, force: ArrayLike, velocity: ArrayLike, dt: float) -> FloatArray:
        """One sample: observe ``force * velocity`` and return the corrected force [N].

        Parameters
        ----------
        force : float or array
            Force the network applies at the port, positive opposing ``velocity`` [N]
            (power into the network is ``force * velocity``).
        velocity : float or array
            Port velocity [m/s].
        dt : float
            Sample time [s].
        """
        f = np.asarray(force, dtype=float)
        v = np.asarray(velocity, dtype=float)
        W = self.energy + f * v * dt
        v2 = v * v
        need = (W < 0.0) & (v2 > 0.0)
        alpha = np.where(need, -W / np.where(v2 > 0.0, v2 * dt, 1.0), 0.0)
        alpha = np.minimum(alpha, self.alpha_max)
        extra = alpha * v2 * dt
        self.energy = W + extra
        self.dissipated = self.dissipated + extra
        self.alpha = alpha
        return np.asarray(f + alpha * v)
