"""hydrohaptic: force-feedback teleoperation of heavy hydraulic machines.

>>> import hydrohaptic as hh
>>> m = hh.load_machine("excavator-20t")
>>> m.joint_names
('swing', 'boom', 'stick', 'bucket')
"""

from hydrohaptic.machine import Machine, load_machine, machine_from_spec
from hydrohaptic.machines import MachineError, available_machines

__version__ = "0.1.0"

__all__ = ["Machine", "MachineError", "available_machines", "load_machine", "machine_from_spec"]
