"""Feedback laws of the built-in schemes in seed 000's 1-D loop (numpy, vectorised).

Each class is a :class:`~hydrohaptic.teleop.spec.OneDimFeedback`, made per run from the
parameter arrays ``P`` (fields of :class:`hydrohaptic.onedim.OneDimParams` broadcast to
the run's grid) by :func:`hydrohaptic.onedim.simulate`:

- :class:`DirectForce1D`: ``f_fb = K_for f_e``;
- :class:`ForceDerivative1D`: ``f_fb = K_for s/(tau_f s + 1) f_e``, the filter state
  starting at the first force (no kick at t = 0), advanced by explicit Euler;
- :class:`Stiffness1D`: ``f_fb = 0`` and ``K_c -> clip(K_c + K_r |f_e|, K_c, K_max)``.
"""

from __future__ import annotations

import numpy as np

from hydrohaptic.teleop.spec import FloatArray, OneDimArrays


class DirectForce1D:
    """``f_fb = K_for f_e`` [N]; the stiffness is left as it is."""

    def __init__(self, P: OneDimArrays) -> None:
        self.K_for = P["K_for"]

    def force(self, f_e: FloatArray, K_c: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``(K_for f_e, K_c)``."""
        return self.K_for * f_e, K_c

    def advance(self, f_e: FloatArray, dt: float) -> None:
        """No state."""


class ForceDerivative1D:
    """``f_fb = K_for (f_e - z) / tau_f`` with ``z' = (f_e - z) / tau_f`` [N].

    That is ``K_for s/(tau_f s + 1) f_e``: the hand feels force changes only.
    """

    def __init__(self, P: OneDimArrays) -> None:
        self.K_for = P["K_for"]
        self.tau_f = P["tau_f"]
        self.z: FloatArray | None = None

    def force(self, f_e: FloatArray, K_c: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The filtered derivative; the state starts at the first ``f_e``."""
        if self.z is None:
            self.z = f_e.copy()
        return self.K_for * (f_e - self.z) / self.tau_f, K_c

    def advance(self, f_e: FloatArray, dt: float) -> None:
        """Explicit Euler step of the filter state."""
        z = f_e.copy() if self.z is None else self.z
        self.z = z + dt * (f_e - z) / self.tau_f


class Stiffness1D:
    """No force; the master stiffness ``clip(K_c + K_r |f_e|, K_c, max(K_max, K_c))`` [N/m]
    (seed 000 eq. 3.12 on the magnitude, saturated)."""

    def __init__(self, P: OneDimArrays) -> None:
        self.K_c = P["K_c"]
        self.K_r = P["K_r"]
        self.K_top = np.maximum(P["K_max"], P["K_c"])

    def force(self, f_e: FloatArray, K_c: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``(0, clip(K_c + K_r |f_e|, K_c, K_max))``."""
        return np.zeros(f_e.shape), np.clip(self.K_c + self.K_r * np.abs(f_e), self.K_c,
                                            self.K_top)

    def advance(self, f_e: FloatArray, dt: float) -> None:
        """No state."""
