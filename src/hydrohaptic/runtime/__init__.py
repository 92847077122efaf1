"""Live runtime: protocol, UDP link, wall-clock multi-rate loop, safety, stations.

See docs/runtime.md. This is software safety only: a real machine needs a wired
emergency-stop chain outside any software.
"""

from hydrohaptic.runtime.force_source import ForceSource, IdentifiedForce
from hydrohaptic.runtime.link import Impairment, UdpLink, parse_address
from hydrohaptic.runtime.loop import LoopConfigError, LoopStats, MultiRateLoop, Task, run_ticks
from hydrohaptic.runtime.machine_station import (
    MachineStation,
    MachineStationConfig,
    PressureForce,
    ZeroForce,
)
from hydrohaptic.runtime.operator_station import OperatorStation, OperatorStationConfig
from hydrohaptic.runtime.safety import ForceGuard, MachineSafety, SafetyConfig

__all__ = [
    "ForceGuard", "ForceSource", "IdentifiedForce", "Impairment", "LoopConfigError",
    "LoopStats", "MachineSafety",
    "MachineStation", "MachineStationConfig", "MultiRateLoop", "OperatorStation",
    "OperatorStationConfig", "PressureForce", "SafetyConfig", "Task", "UdpLink",
    "ZeroForce", "parse_address", "run_ticks",
]
