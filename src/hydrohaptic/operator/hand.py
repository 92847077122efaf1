"""The operator's hand: a passive impedance following an intended handle position.

Seed 000 (section 3, after its ref. [10]) models the operator's arm as a passive
impedance that follows an intended position: f_hand = B_h (ẋ_des − ẋ_m) + K_h (x_des − x_m)
(:class:`PassiveHand`); an optional hand mass ``m_h`` moves with the handle (pass it to
:meth:`hydrohaptic.master.MasterDevice.step` as ``m_added``). Default figures are of the
order Tsuji et al. measured for the human hand in posture (Biol. Cybern. 72:475-485,
1995: stiffness of a few hundred N/m, viscosity of a few N s/m, mass about 1-2 kg); for
a wrist/finger grip on a small maglev handle the lower end is used.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class PassiveHand:
    """Passive hand following an intended position (seed 000 section 3).

    Attributes
    ----------
    K_h : float
        Stiffness, N/m (N m/rad on a rotary axis).
    B_h : float
        Damping, N s/m.
    m_h : float
        Mass moving with the handle, kg (0: none).
    f_max : float
        Largest hand force per axis, N (neuromuscular limit).
    """

    K_h: float = 200.0
    B_h: float = 4.0
    m_h: float = 0.0
    f_max: float = 40.0

    def __post_init__(self) -> None:
        for name in ("K_h", "B_h", "m_h", "f_max"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"PassiveHand.{name} must be finite and >= 0, got {v}")

    def force_axis(self, x_des: float, xd_des: float, x_m: float, xd_m: float) -> float:
        """B_h (ẋ_des − ẋ_m) + K_h (x_des − x_m), clipped to ±f_max, N.

        Parameters
        ----------
        x_des, xd_des : float
            Intended handle position (m) and velocity (m/s) of the axis.
        x_m, xd_m : float
            Handle position (m) and velocity (m/s) of the axis.
        """
        f = self.B_h * (xd_des - xd_m) + self.K_h * (x_des - x_m)
        fm = self.f_max
        return fm if f > fm else -fm if f < -fm else f

    def force(
        self,
        x_des: Sequence[float],
        xd_des: Sequence[float],
        x_m: Sequence[float],
        xd_m: Sequence[float],
    ) -> list[float]:
        """Hand force per axis, N; zero on an axis with a non-finite input.

        Parameters
        ----------
        x_des, xd_des : sequence of float
            Intended handle position (m) and velocity (m/s) per axis.
        x_m, xd_m : sequence of float
            Handle position (m) and velocity (m/s) per axis, of the same length.

        Raises
        ------
        ValueError
            The four sequences differ in length.
        """
        n = len(x_des)
        if len(xd_des) != n or len(x_m) != n or len(xd_m) != n:
            raise ValueError("force(): x_des, xd_des, x_m and xd_m must have the same length")
        out = [0.0] * n
        self.force_into(x_des, xd_des, x_m, xd_m, out)
        return out

    def force_into(
        self,
        x_des: Sequence[float],
        xd_des: Sequence[float],
        x_m: Sequence[float],
        xd_m: Sequence[float],
        out: list[float],
    ) -> list[float]:
        """As :meth:`force`, writing into ``out`` (same length as the inputs, not
        checked); returns ``out`` (N per axis)."""
        K, B, fm = self.K_h, self.B_h, self.f_max
        for i in range(len(out)):
            f = B * (xd_des[i] - xd_m[i]) + K * (x_des[i] - x_m[i])
            f = fm if f > fm else -fm if f < -fm else f
            out[i] = f if f - f == 0.0 else 0.0
        return out
