"""A teleoperation scheme written outside the package, as a user would: rate control with
the endpoint force fed back through a first-order low-pass, f_fb = K_for/(tau s + 1) f_e.

Importing this module registers the scheme ``rate-lowpass`` (by a call); its ``SPEC`` can
also be named by a ``hydrohaptic.schemes`` entry point. The tests copy it to a temporary
folder and import it from there: nothing of it is in the package.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from functools import partial
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hydrohaptic.teleop import (
    Cue,
    FeedbackLaw,
    Gain,
    LinearModel,
    OneDimLaw,
    SchemeSpec,
    register_scheme,
)
from hydrohaptic.teleop.registry import F_MAX, K_FOR, K_VEL, V_MAX, X_DB, rate_command

FloatArray = NDArray[np.float64]

#: The scheme's own gain: the low-pass time constant of the full scheme.
TAU_LP = Gain("tau_lp", 0.2, "s", "time constant of the force low-pass")
#: The same time constant in the 1-D law and the linear model, s.
TAU_1D = 0.2


class LowPassForce(FeedbackLaw):
    """f_fb = K_for/(tau s + 1) f_e per axis, backward Euler, clipped to ±f_max [N]."""

    kind = "lowpass"

    def __init__(self, K_for: float, tau: float, f_max: float = math.inf) -> None:
        if not (K_for >= 0.0 and tau > 0.0):
            raise ValueError(f"need K_for >= 0 and tau > 0, got {K_for}, {tau}")
        self.K_for, self.tau, self.f_max = float(K_for), float(tau), float(f_max)

    def reset(self, n: int, dt: float) -> None:
        """Filter state to zero."""
        super().reset(n, dt)
        self._y = [0.0] * n

    def force(self, f_e: list[float], out: list[float]) -> None:
        """The filtered force times K_for, clipped."""
        tau, dt, k, fm, y = self.tau, self.dt, self.K_for, self.f_max, self._y
        for i in range(self.n):
            y[i] = (tau * y[i] + dt * f_e[i]) / (tau + dt)
            f = k * y[i]
            out[i] = fm if f > fm else -fm if f < -fm else f


class LowPass1D:
    """The 1-D law: ``f_fb = K_for z``, ``z' = (f_e - z) / tau`` (explicit Euler)."""

    def __init__(self, P: Mapping[str, FloatArray], tau: float) -> None:
        self.K_for = P["K_for"]
        self.tau = tau
        self.z = np.zeros(np.shape(P["K_for"]))

    def force(self, f_e: FloatArray, K_c: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(K_for z, K_c unchanged)."""
        return self.K_for * self.z, K_c

    def advance(self, f_e: FloatArray, dt: float) -> None:
        """One Euler step of the filter."""
        self.z = self.z + dt * (f_e - self.z) / self.tau


def _loop(P: Mapping[str, Any]) -> tuple[tuple[Any, ...], tuple[Any, ...]]:
    # F C / G = 1 / ((tau s + 1) s)
    return (1.0,), (TAU_1D, 1.0, 0.0)


def _path(P: Mapping[str, Any], s: NDArray[np.complex128]) -> NDArray[np.complex128]:
    return np.asarray(P["K_for"] / (TAU_1D * s + 1.0))


SPEC = SchemeSpec(
    name="rate-lowpass",
    mode="rate",
    command=rate_command,
    feedback=lambda p: LowPassForce(p["K_for"], p["tau_lp"], p["f_max"]),
    cue=lambda p: Cue("force", 1.0 / p["K_for"], 0.0),
    gains=(K_VEL, X_DB, V_MAX, K_FOR, F_MAX, TAU_LP),
    oned=OneDimLaw("rate", partial(LowPass1D, tau=TAU_1D)),
    linear=LinearModel("rate", _loop, _path),
    summary="rate control, low-passed force feedback (a user's scheme)",
    comparison=(("rate-lowpass", {}),),
)

register_scheme(SPEC)
