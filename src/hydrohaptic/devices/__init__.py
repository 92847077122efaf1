"""Hardware backends behind one abstract base (:class:`Device`) with a registry.

Handles (operator side): ``virtual`` (scripted), ``sim-operator`` (simulated operator on
a maglev master model), ``gamepad`` (pygame), ``keyboard`` (terminal). Machines:
``sim`` (the simulated plant), ``can`` (python-can + the package's DBC, with a
simulated ECU for the virtual bus).
"""

from hydrohaptic.devices.base import (
    Device,
    DeviceError,
    HandleDevice,
    HandleReading,
    MachineDevice,
    MachineReading,
    available_devices,
    make_device,
    register_device,
)

__all__ = [
    "Device",
    "DeviceError",
    "HandleDevice",
    "HandleReading",
    "MachineDevice",
    "MachineReading",
    "available_devices",
    "make_device",
    "register_device",
]
