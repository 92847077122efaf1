"""Master devices: the common model and the two masters of the seed papers.

- :class:`MasterDevice`, :class:`MasterState`, :class:`AxisLimits`, :class:`Impedance`:
  the common device model (explicit state, fixed-step integration, limits).
- :class:`MaglevMaster`: programmable-impedance master after seed 000's maglev wrist.
- :class:`GimbalJoystick` and :mod:`hydrohaptic.master.gimbal`: seed 001's joystick.

Hand models live in :mod:`hydrohaptic.operator` (:class:`~hydrohaptic.operator.PassiveHand`).
"""

from hydrohaptic.master import gimbal
from hydrohaptic.master.base import AxisLimits, Impedance, MasterDevice, MasterState
from hydrohaptic.master.gimbal import GimbalJoystick
from hydrohaptic.master.maglev import MaglevMaster

__all__ = [
    "AxisLimits",
    "GimbalJoystick",
    "Impedance",
    "MaglevMaster",
    "MasterDevice",
    "MasterState",
    "gimbal",
]
