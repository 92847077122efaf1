"""Live runtime: protocol, UDP and in-memory links, wall-clock multi-rate loop, safety, stations.

See docs/runtime.md. This is software safety only: a real machine needs a wired
emergency-stop chain outside any software.
"""

from hydrohaptic.runtime.link import (
    DatagramLink,
    Impairment,
    MemoryLink,
    MemoryNetwork,
    UdpLink,
    parse_address,
)
from hydrohaptic.runtime.loop import LoopConfigError, LoopStats, MultiRateLoop, Task, run_ticks
from hydrohaptic.runtime.machine_station import MachineStation, MachineStationConfig
from hydrohaptic.runtime.operator_station import OperatorStation, OperatorStationConfig
from hydrohaptic.runtime.safety import ForceGuard, MachineSafety, SafetyConfig

__all__ = [
    "DatagramLink", "ForceGuard", "Impairment", "LoopConfigError", "LoopStats",
    "MachineSafety", "MachineStation", "MachineStationConfig", "MemoryLink", "MemoryNetwork",
    "MultiRateLoop", "OperatorStation", "OperatorStationConfig", "SafetyConfig", "Task",
    "UdpLink", "parse_address", "run_ticks",
]
