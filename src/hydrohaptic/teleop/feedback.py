"""Feedback laws: how the endpoint force reaches the hand (seed 000 section 3).

Every law works per master axis on the endpoint force projected on that axis, ``f_e``
(N): the force the machine applies **on** the environment, the sign convention of seed
000's eq. 3.4 (f_e = m_l ẍ_e + B_e ẋ_e + K_e x_e: positive when the tip pushes along the
axis). The master applies −f_fb, so a positive f_fb opposes a positive handle
displacement.

- :class:`NoFeedback`: f_fb = 0.
- :class:`DirectForce`: f_fb = K_for f_e (eq. 3.2-3.3 and 3.7-3.8 with the gain K_for).
- :class:`ForceDerivative`: f_fb = K_for s/(τ s + 1) f_e, the "s K_for" of section 3.2.1
  with a first-order filter (K_for in seconds here); discretised by backward Euler:
  y_k = (τ y_{k−1} + f_k − f_{k−1}) / (τ + dt).
- :class:`StiffnessFeedback`: no force; the handle stiffness becomes
  K_c = K_nom + K_r f_e (eq. 3.12), saturated to [K_min, K_max] and rate-limited to
  |dK_c/dt| <= Kdot_max. With ``magnitude=True`` (default) |f_e| is used, so pushing and
  pulling both stiffen the handle; ``magnitude=False`` is eq. 3.12 verbatim (a pull,
  f_e < 0, softens it).
- :class:`ImpedanceMatching`: f_fb = K_for f_e and the master impedance set by eq. 3.6:
  m_m = K_pos K_for m_l, B_c = K_pos K_for B_e, K_c = K_pos K_for K_e, so that
  (m_m s² + B_c s + K_c) / (m_l s² + B_e s + K_e) = K_pos K_for (eq. 3.5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


def _pos(name: str, v: float, *, strict: bool = False) -> float:
    v = float(v)
    if not math.isfinite(v) or v < 0.0 or (strict and v == 0.0):
        raise ValueError(f"{name} must be finite and {'>' if strict else '>='} 0, got {v}")
    return v


class FeedbackLaw:
    """Base class: per-axis feedback force and, optionally, rendered impedance.

    Subclasses set ``sets_stiffness`` / ``sets_impedance`` when they program the master.
    """

    kind = "none"
    sets_stiffness = False
    sets_impedance = False

    def reset(self, n: int, dt: float) -> None:
        """Clear the state for ``n`` axes stepped every ``dt`` seconds."""
        self.n = n
        self.dt = dt
        self._zeros = [0.0] * n

    def force(self, f_e: list[float], out: list[float]) -> None:
        """Write the feedback force per axis (N) into ``out``."""
        out[: self.n] = self._zeros

    def stiffness(self, f_e: list[float], out: list[float]) -> None:
        """Write the handle stiffness per axis (N/m) into ``out`` (laws that set it)."""

    def neutral_stiffness(self) -> float:
        """Stiffness to render on rejected input."""
        return 0.0


class NoFeedback(FeedbackLaw):
    """No force feedback (f_fb = 0)."""

    kind = "none"


class DirectForce(FeedbackLaw):
    """f_fb = K_for f_e, clipped to ±f_max.

    Parameters
    ----------
    K_for : float
        Force scale, N at the hand per N at the endpoint.
    f_max : float
        Clip of the feedback force, N.
    """

    kind = "force"

    def __init__(self, K_for: float, f_max: float = math.inf) -> None:
        self.K_for = _pos("K_for", K_for)
        self.f_max = float(f_max)

    def force(self, f_e: list[float], out: list[float]) -> None:
        """K_for f_e per axis, clipped."""
        k, fm = self.K_for, self.f_max
        for i in range(self.n):
            f = k * f_e[i]
            out[i] = fm if f > fm else -fm if f < -fm else f


class ForceDerivative(FeedbackLaw):
    """f_fb = K_for s/(τ s + 1) f_e: filtered force derivative, clipped to ±f_max.

    Parameters
    ----------
    K_for : float
        Derivative gain, N at the hand per N/s at the endpoint (s).
    tau : float
        Filter time constant, s.
    f_max : float
        Clip, N.
    """

    kind = "derivative"

    def __init__(self, K_for: float, tau: float = 0.05, f_max: float = math.inf) -> None:
        self.K_for = _pos("K_for", K_for)
        self.tau = _pos("tau", tau, strict=True)
        self.f_max = float(f_max)

    def reset(self, n: int, dt: float) -> None:
        """Filter state to zero; the first sample only primes the filter."""
        super().reset(n, dt)
        self._y = [0.0] * n
        self._f_prev = [0.0] * n
        self._primed = False

    def force(self, f_e: list[float], out: list[float]) -> None:
        """Filtered derivative times K_for, clipped."""
        if not self._primed:
            self._f_prev = list(f_e)
            self._primed = True
        tau, dt, k, fm = self.tau, self.dt, self.K_for, self.f_max
        y, fp = self._y, self._f_prev
        for i in range(self.n):
            fi = f_e[i]
            y[i] = (tau * y[i] + fi - fp[i]) / (tau + dt)
            fp[i] = fi
            f = k * y[i]
            out[i] = fm if f > fm else -fm if f < -fm else f


class StiffnessFeedback(FeedbackLaw):
    """K_c = K_nom + K_r f_e, saturated and rate-limited (seed 000 eq. 3.12).

    Parameters
    ----------
    K_nom : float
        Stiffness with no endpoint force, N/m.
    K_r : float
        Stiffness per newton of endpoint force, N/m/N.
    K_min, K_max : float
        Saturation, N/m (K_min > 0 keeps the handle a spring).
    Kdot_max : float
        Rate limit, N/m/s.
    magnitude : bool
        Use |f_e| (default) or the signed f_e of eq. 3.12.
    """

    kind = "stiffness"
    sets_stiffness = True

    def __init__(self, K_nom: float, K_r: float, K_min: float | None = None,
                 K_max: float = math.inf, Kdot_max: float = math.inf,
                 magnitude: bool = True) -> None:
        self.K_nom = _pos("K_nom", K_nom, strict=True)
        self.K_r = float(K_r)
        if not math.isfinite(self.K_r):
            raise ValueError(f"K_r must be finite, got {K_r}")
        self.K_min = _pos("K_min", self.K_nom if K_min is None else K_min, strict=True)
        self.K_max = float(K_max)
        if not (self.K_min <= self.K_nom <= self.K_max):
            raise ValueError(f"need K_min <= K_nom <= K_max, got {self.K_min}, {self.K_nom}, "
                             f"{self.K_max}")
        if not (float(Kdot_max) > 0.0):
            raise ValueError(f"Kdot_max must be > 0 (inf: no rate limit), got {Kdot_max}")
        self.Kdot_max = float(Kdot_max)
        self.magnitude = magnitude

    def reset(self, n: int, dt: float) -> None:
        """Stiffness back to K_nom."""
        super().reset(n, dt)
        self.K_c = [self.K_nom] * n

    def target(self, f_e: float) -> float:
        """Saturated K_nom + K_r f_e (before the rate limit), N/m."""
        k = self.K_nom + self.K_r * (abs(f_e) if self.magnitude else f_e)
        return self.K_max if k > self.K_max else self.K_min if k < self.K_min else k

    def stiffness(self, f_e: list[float], out: list[float]) -> None:
        """Rate-limited step of K_c towards :meth:`target`."""
        step = self.Kdot_max * self.dt
        kc = self.K_c
        K_nom, K_r, K_min, K_max, mag = (self.K_nom, self.K_r, self.K_min, self.K_max,
                                         self.magnitude)
        for i in range(self.n):
            # self.target(f_e[i]), inlined
            f = f_e[i]
            tgt = K_nom + K_r * (abs(f) if mag else f)
            tgt = K_max if tgt > K_max else K_min if tgt < K_min else tgt
            d = tgt - kc[i]
            kc[i] += step if d > step else -step if d < -step else d
            out[i] = kc[i]

    def neutral_stiffness(self) -> float:
        """K_nom."""
        return self.K_nom


@dataclass(frozen=True)
class EnvironmentImpedance:
    """Endpoint environment of seed 000 eq. 3.4: f_e = m_l ẍ_e + B_e ẋ_e + K_e x_e.

    Attributes
    ----------
    m_l : float
        Load mass, kg.
    B_e : float
        Damping, N s/m.
    K_e : float
        Stiffness, N/m.
    """

    m_l: float
    B_e: float
    K_e: float


def impedance_match(
    K_pos: float, K_for: float, env: EnvironmentImpedance
) -> tuple[float, float, float]:
    """Seed 000 eq. 3.6: (m_m, B_c, K_c) = K_pos K_for (m_l, B_e, K_e)."""
    g = K_pos * K_for
    return g * env.m_l, g * env.B_e, g * env.K_e


class ImpedanceMatching(FeedbackLaw):
    """Direct force feedback plus a master impedance matched to the environment (eq. 3.6).

    Parameters
    ----------
    K_pos : float
        Position scale of the command law, m/m.
    K_for : float
        Force scale, N/N.
    env : EnvironmentImpedance
        Estimated environment; change it at run time with :meth:`set_environment`.
    mass_min : float
        The device's physical mass, kg: a matched mass below it cannot be rendered and is
        raised to it (``mass_clamped`` tells).
    """

    kind = "impedance"
    sets_impedance = True

    def __init__(self, K_pos: float, K_for: float, env: EnvironmentImpedance,
                 mass_min: float = 0.0) -> None:
        self.K_pos = _pos("K_pos", K_pos, strict=True)
        self.K_for = _pos("K_for", K_for)
        self.mass_min = _pos("mass_min", mass_min)
        self.set_environment(env)

    def set_environment(self, env: EnvironmentImpedance) -> None:
        """New environment estimate; recomputes the matched impedance."""
        for v in (env.m_l, env.B_e, env.K_e):
            _pos("environment impedance", v)
        self.env = env
        m, b, k = impedance_match(self.K_pos, self.K_for, env)
        self.mass_clamped = m < self.mass_min
        self.m_m, self.B_c, self.K_c = max(m, self.mass_min), b, k

    def force(self, f_e: list[float], out: list[float]) -> None:
        """K_for f_e per axis."""
        k = self.K_for
        for i in range(self.n):
            out[i] = k * f_e[i]

    def stiffness(self, f_e: list[float], out: list[float]) -> None:
        """The matched K_c on every axis."""
        for i in range(self.n):
            out[i] = self.K_c

    def neutral_stiffness(self) -> float:
        """The matched K_c."""
        return self.K_c
