"""Map between master axes and the operator/cabin frame C.

Coordinated control (seed 000 section 2) lets the operator command the tip in the frame
of their viewpoint: each master axis drives one Cartesian direction of the cabin frame
(x forward along the boom plane, y left, z up), with a sign. Endpoint forces in C come
back along the same map (its transpose).

Example
-------
>>> m = AxisMap.identity(3)
>>> m.to_cabin([0.1, 0.0, -0.2])
[0.1, 0.0, -0.2]
>>> g = AxisMap(((0, 1.0), (2, -1.0)))      # gimbal: alpha -> forward, beta -> down
>>> g.to_cabin([0.1, 0.2])
[0.1, 0.0, -0.2]
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class AxisMap:
    """Per master axis: (cabin component 0/1/2, sign ±1).

    Attributes
    ----------
    axes : tuple of (int, float)
        ``axes[i] = (j, s)``: master axis i drives cabin component j with sign s.
    """

    axes: tuple[tuple[int, float], ...]

    def __post_init__(self) -> None:
        used = [j for j, _ in self.axes]
        if not self.axes or len(set(used)) != len(used) or any(j not in (0, 1, 2) for j in used):
            raise ValueError(f"each master axis needs a distinct cabin axis 0-2, got {self.axes}")
        if any(s not in (1.0, -1.0) for _, s in self.axes):
            raise ValueError(f"signs must be +1 or -1, got {self.axes}")

    @classmethod
    def identity(cls, n: int = 3) -> AxisMap:
        """Master axis i -> cabin axis i (n <= 3)."""
        return cls(tuple((i, 1.0) for i in range(n)))

    @property
    def n(self) -> int:
        """Number of master axes."""
        return len(self.axes)

    @property
    def rows(self) -> tuple[int, ...]:
        """Cabin components driven, sorted (the ``rows`` of the inverse Jacobian)."""
        return tuple(sorted(j for j, _ in self.axes))

    def to_cabin(self, v_m: Sequence[float]) -> list[float]:
        """Master-axis vector -> cabin xyz (undriven components 0)."""
        out = [0.0, 0.0, 0.0]
        for i, (j, s) in enumerate(self.axes):
            out[j] = s * v_m[i]
        return out

    def to_master(self, f_C: Sequence[float]) -> list[float]:
        """Cabin xyz vector -> master axes (projection, the transpose)."""
        return [s * f_C[j] for j, s in self.axes]

    def to_master_into(self, f_C: Sequence[float], out: list[float]) -> None:
        """As :meth:`to_master`, writing into ``out`` (no allocation)."""
        for i, (j, s) in enumerate(self.axes):
            out[i] = s * f_C[j]
