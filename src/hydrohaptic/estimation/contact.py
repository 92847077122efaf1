"""Contact detection on the external-force residual.

A contact starts when the residual (e.g. ``|F_end_B|``, N, or ``|tau_ext|``) has stayed above
``on`` for at least ``min_duration`` s, and ends when it falls below ``off`` (< ``on``:
hysteresis, so noise around one threshold does not chatter). Seed 001's reflected force is
the same residual: real minus estimated free-motion joint torque
(:func:`reflected_torque`).

Example
-------
>>> import numpy as np
>>> from hydrohaptic.estimation.contact import detect_contact
>>> t = np.arange(0.0, 1.0, 0.01)
>>> r = np.where((t > 0.3) & (t < 0.7), 5000.0, 100.0)
>>> c = detect_contact(t, r, on=2000.0, off=1000.0, min_duration=0.05)
>>> round(float(t[c][0]), 3), round(float(t[c][-1]), 3)
(0.36, 0.69)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hydrohaptic.chain import FloatArray


def reflected_torque(tau_meas: FloatArray, tau_free: FloatArray) -> FloatArray:
    """Seed 001: reflected joint torque = measured minus estimated free-motion torque, N m."""
    return np.asarray(tau_meas) - np.asarray(tau_free)


@dataclass
class ContactDetector:
    """Streaming detector: residual threshold with hysteresis and a minimum duration.

    Parameters
    ----------
    on, off : float
        Thresholds on the residual (its units, e.g. N); ``0 <= off <= on``.
    min_duration : float
        Time the residual must stay above ``on`` before a contact is declared, s.
    """

    on: float
    off: float
    min_duration: float = 0.05
    in_contact: bool = False
    _above_since: float | None = None

    def __post_init__(self) -> None:
        if not (0.0 <= self.off <= self.on):
            raise ValueError(f"need 0 <= off <= on, got on={self.on!r}, off={self.off!r}")
        if self.min_duration < 0.0:
            raise ValueError(f"min_duration must be >= 0 s, got {self.min_duration!r}")

    def update(self, t: float, residual: float) -> bool:
        """Feed one sample (time s, residual); returns whether in contact now."""
        if self.in_contact:
            if residual < self.off:
                self.in_contact = False
                self._above_since = None
            return self.in_contact
        if residual >= self.on:
            if self._above_since is None:
                self._above_since = t
            if t - self._above_since >= self.min_duration - 1e-12:
                self.in_contact = True
        else:
            self._above_since = None
        return self.in_contact


def detect_contact(t: FloatArray, residual: FloatArray, on: float, off: float,
                   min_duration: float = 0.05) -> np.ndarray:
    """Contact flag (N,) bool for a residual series (runs :class:`ContactDetector`)."""
    det = ContactDetector(on, off, min_duration)
    return np.array([det.update(float(a), float(r)) for a, r in zip(t, residual, strict=True)],
                    dtype=bool)


def contact_onsets(flags: np.ndarray) -> int:
    """Number of contact starts (rising edges) in a flag series."""
    f = np.asarray(flags, dtype=bool)
    return int(np.sum(f[1:] & ~f[:-1]) + (1 if f.size and f[0] else 0))
