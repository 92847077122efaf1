"""Joint velocity and acceleration from encoder angles.

Two filters, both a Butterworth low-pass of order 2 (cutoff ``f_c``) followed by finite
differences:

- **Causal** (live loop, :func:`causal_derivatives`, :class:`CausalDifferentiator`):
  ``lfilter`` then backward differences. The low-pass delays slow signals by its group
  delay at DC, ``sqrt(2) / (2 pi f_c)`` (22.5 ms at 10 Hz); each backward difference adds
  half a sample. :func:`causal_lag` returns the total, s.
- **Zero-phase** (logs, :func:`zero_phase_derivatives`): ``filtfilt`` (forward and
  backward, so the magnitude response is squared and the phase is zero) then central
  differences: no lag.

Example
-------
>>> import numpy as np
>>> from hydrohaptic.estimation.filters import zero_phase_derivatives
>>> t = np.arange(0.0, 10.0, 0.005)
>>> qd, qdd = zero_phase_derivatives(np.sin(t)[:, None], 0.005, f_c=5.0)
>>> bool(np.max(np.abs(qd[200:-200, 0] - np.cos(t[200:-200]))) < 1e-3)
True
"""

from __future__ import annotations

import numpy as np
import scipy.signal

from hydrohaptic.chain import FloatArray

ORDER = 2


def _butter(f_c: float, dt: float) -> tuple[FloatArray, FloatArray]:
    nyq = 0.5 / dt
    if not (0.0 < f_c < nyq):
        raise ValueError(f"cutoff f_c must be in (0, {nyq:g}) Hz for dt = {dt:g} s, got {f_c!r}")
    b, a = scipy.signal.butter(ORDER, f_c / nyq)
    return np.asarray(b), np.asarray(a)


def causal_lag(f_c: float, dt: float, derivative: int = 1) -> float:
    """Delay (s) of the causal estimate of the ``derivative``-th derivative for slow
    signals: the low-pass's group delay at DC plus half a sample per backward difference."""
    b, a = _butter(f_c, dt)
    _, gd = scipy.signal.group_delay((b, a), w=[1e-6])
    return float(gd[0]) * dt + 0.5 * derivative * dt


def causal_derivatives(q: FloatArray, dt: float, f_c: float = 10.0
                       ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Causal low-passed angle, rate and acceleration of sampled angles.

    Parameters
    ----------
    q : (N, n) array
        Angles, rad, sampled every ``dt`` s.
    dt : float
        Sample period, s.
    f_c : float
        Cutoff, Hz.

    Returns
    -------
    q_f, qd, qdd : (N, n) arrays
        rad, rad/s, rad/s^2, each late by :func:`causal_lag` (derivative 0, 1, 2).
    """
    b, a = _butter(f_c, dt)
    Q = np.asarray(q, dtype=float)
    zi = scipy.signal.lfilter_zi(b, a)[:, None] * Q[:1]
    q_f = scipy.signal.lfilter(b, a, Q, axis=0, zi=zi)[0]
    qd = np.zeros_like(q_f)
    qd[1:] = np.diff(q_f, axis=0) / dt
    qdd = np.zeros_like(q_f)
    qdd[1:] = np.diff(qd, axis=0) / dt
    return q_f, qd, qdd


def zero_phase_lowpass(q: FloatArray, dt: float, f_c: float = 5.0) -> FloatArray:
    """Zero-phase low-passed angles (N, n), rad: ``filtfilt`` Butterworth (order 2 each
    way, cutoff ``f_c`` Hz) of angles sampled every ``dt`` s."""
    b, a = _butter(f_c, dt)
    Q = np.asarray(q, dtype=float)
    if Q.shape[0] < 12:
        raise ValueError(f"need at least 12 samples for the zero-phase filter, got {Q.shape[0]}")
    return np.asarray(scipy.signal.filtfilt(b, a, Q, axis=0, padtype="odd",
                                            padlen=min(3 * 50, Q.shape[0] - 1)))


def zero_phase_derivatives(q: FloatArray, dt: float, f_c: float = 5.0
                           ) -> tuple[FloatArray, FloatArray]:
    """Zero-phase rate (rad/s) and acceleration (rad/s^2) of sampled angles (N, n), rad:
    :func:`zero_phase_lowpass` then central differences.
    """
    q_f = zero_phase_lowpass(q, dt, f_c)
    qd = np.gradient(q_f, dt, axis=0)
    qdd = np.gradient(qd, dt, axis=0)
    return qd, qdd


class CausalDifferentiator:
    """Streaming version of :func:`causal_derivatives` for the live loop.

    Parameters
    ----------
    n : int
        Number of joints.
    dt : float
        Step, s.
    f_c : float
        Cutoff, Hz. ``lag`` holds the rate estimate's delay, s.
    """

    def __init__(self, n: int, dt: float, f_c: float = 10.0) -> None:
        self.b, self.a = _butter(f_c, dt)
        self.dt = dt
        self.lag = causal_lag(f_c, dt)
        self._lowpass = CausalLowpass(n, dt, f_c)
        self._q_prev = np.zeros(n)
        self._qd_prev = np.zeros(n)
        self._started = False

    def update(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Feed the angles (rad); returns (qd, qdd), rad/s and rad/s^2."""
        q = np.asarray(q, dtype=float)
        if not self._started:
            self._q_prev = q.copy()
            self._started = True
        y = np.array(self._lowpass.update(q.tolist()))
        qd = (y - self._q_prev) / self.dt
        qdd = (qd - self._qd_prev) / self.dt
        self._q_prev = y
        self._qd_prev = qd
        return qd, qdd

    @property
    def q_f(self) -> FloatArray:
        """The low-passed angles of the last :meth:`update`, rad (late by
        ``causal_lag(f_c, dt, 0)`` for slow signals, as :func:`causal_derivatives`'s); a
        copy. Zeros before the first update."""
        return self._q_prev.copy()


class CausalLowpass:
    """The causal low-pass of :func:`causal_derivatives` (Butterworth order 2 at ``f_c``,
    direct form II transposed, started at the first sample's steady state), sample by
    sample in Python floats (a handful of channels at 100 Hz);
    :class:`CausalDifferentiator` filters the angles with it.

    Filtering the pressures with it, as the angles are, keeps every term of a force
    balance equally late (``causal_lag(f_c, dt, 0)``).

    Parameters
    ----------
    n : int
        Number of channels.
    dt : float
        Step, s.
    f_c : float
        Cutoff, Hz.
    """

    def __init__(self, n: int, dt: float, f_c: float) -> None:
        b, a = _butter(f_c, dt)
        self._b = [float(x) for x in b]
        self._a = [float(x) for x in a]
        zi = scipy.signal.lfilter_zi(b, a)
        self._zi = [float(x) for x in zi]
        self.n = int(n)
        self.lag = causal_lag(f_c, dt, derivative=0)
        self._z0 = [0.0] * self.n
        self._z1 = [0.0] * self.n
        self._started = False

    def reset(self) -> None:
        """Forget the state: the next :meth:`update` starts at its sample's steady state."""
        self._started = False

    def update(self, x: list[float]) -> list[float]:
        """Feed one sample of every channel; returns the filtered sample (a new list).

        Raises
        ------
        ValueError
            ``x`` does not have :attr:`n` channels.
        """
        if len(x) != self.n:
            raise ValueError(f"x: need {self.n} channels, got {len(x)}")
        if not self._started:
            self._z0 = [self._zi[0] * v for v in x]
            self._z1 = [self._zi[1] * v for v in x]
            self._started = True
        b0, b1, b2 = self._b
        _, a1, a2 = self._a
        z0, z1 = self._z0, self._z1
        out = [0.0] * self.n
        for i in range(self.n):
            v = x[i]
            y = b0 * v + z0[i]
            z0[i] = b1 * v - a1 * y + z1[i]
            z1[i] = b2 * v - a2 * y
            out[i] = y
        return out


