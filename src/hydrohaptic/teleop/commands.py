"""Master-to-slave command laws of seed 000 eq. 3.1: position and rate.

Both work per master axis on plain floats and have a clutch: while it is released the
slave command is neutral (position: hold the reference; rate: zero velocity).

- :class:`PositionCommand`: x_e = K_pos x_m (eq. 3.1, H_sp = 1) with *indexing*: releasing
  the clutch freezes the slave reference, the operator re-centres the handle, and on
  re-engaging the reference continues from where it stopped (anchors re-taken), so a
  small master covers a large slave workspace (seed 000 section 2).
- :class:`RateCommand`: ẋ_e = K_vel (x_m − x_db) for |x_m| > x_db, 0 inside (eq. 3.17,
  applied symmetrically: ẋ_e = K_vel (x_m − x_db sign x_m)), saturated at ``v_max``.
"""

from __future__ import annotations

import math


def deadband(x: float, x_db: float) -> float:
    """Seed 000 eq. 3.17 without the gain: x − x_db sign(x) outside |x| <= x_db, else 0."""
    if x > x_db:
        return x - x_db
    if x < -x_db:
        return x + x_db
    return 0.0


def _check(name: str, value: float, *, positive: bool = False) -> float:
    v = float(value)
    if not math.isfinite(v) or v < 0.0 or (positive and v == 0.0):
        raise ValueError(f"{name} must be finite and {'>' if positive else '>='} 0, got {value}")
    return v


class PositionCommand:
    """Position control with indexing: ``ref = ref_anchor + K_pos (x_m − x_anchor)``.

    Parameters
    ----------
    K_pos : float
        Position scale, slave metres per master unit (m/m or m/rad).
    n : int
        Number of master axes.
    """

    mode = "position"

    def __init__(self, K_pos: float, n: int = 3) -> None:
        self.K_pos = _check("K_pos", K_pos, positive=True)
        self.n = n
        self.engaged = True
        self._anchor_m = [0.0] * n
        self._anchor_ref = [0.0] * n
        self.ref = [0.0] * n
        self._retake = False

    def reset(self) -> None:
        """Reference and anchors back to zero, clutch engaged."""
        self.__init__(self.K_pos, self.n)  # type: ignore[misc]

    def set_clutch(self, engaged: bool) -> None:
        """Release (False) or engage (True) the clutch; re-engaging re-takes the anchors."""
        if engaged and not self.engaged:
            self._retake = True
        self.engaged = engaged

    def update(self, x_m: list[float]) -> list[float]:
        """Slave displacement reference per axis (m); updates the held reference."""
        if not self.engaged:
            return self.ref
        if self._retake:
            self._anchor_m = list(x_m)
            self._anchor_ref = list(self.ref)
            self._retake = False
        k = self.K_pos
        a_m, a_r, ref = self._anchor_m, self._anchor_ref, self.ref
        for i in range(self.n):
            ref[i] = a_r[i] + k * (x_m[i] - a_m[i])
        return ref

    def neutral(self) -> list[float]:
        """Command on rejected input: hold the last reference."""
        return self.ref


class RateCommand:
    """Rate control with a deadband (seed 000 eq. 3.17) and velocity saturation.

    Parameters
    ----------
    K_vel : float
        Rate gain, slave m/s per master unit (1/s or m/(s rad)).
    x_db : float
        Deadband half-width, master units (m or rad).
    v_max : float
        Largest commanded slave speed per axis, m/s.
    n : int
        Number of master axes.
    """

    mode = "rate"

    def __init__(self, K_vel: float, x_db: float = 0.0, v_max: float = math.inf,
                 n: int = 3) -> None:
        self.K_vel = _check("K_vel", K_vel, positive=True)
        self.x_db = _check("x_db", x_db)
        if not (v_max > 0.0):
            raise ValueError(f"v_max must be > 0, got {v_max}")
        self.v_max = float(v_max)
        self.n = n
        self.engaged = True
        self._out = [0.0] * n
        self._zero = [0.0] * n

    def reset(self) -> None:
        """Clutch engaged, last output zero."""
        self.engaged = True
        self._out = [0.0] * self.n

    def set_clutch(self, engaged: bool) -> None:
        """Release (False: zero velocity) or engage the clutch."""
        self.engaged = engaged

    def update(self, x_m: list[float]) -> list[float]:
        """Slave velocity per axis, m/s."""
        if not self.engaged:
            return self._zero
        k, db, vmax, out = self.K_vel, self.x_db, self.v_max, self._out
        for i in range(self.n):
            x = x_m[i]
            v = k * (x - db if x > db else x + db if x < -db else 0.0)
            out[i] = vmax if v > vmax else -vmax if v < -vmax else v
        return out

    def neutral(self) -> list[float]:
        """Command on rejected input: zero velocity."""
        return self._zero
