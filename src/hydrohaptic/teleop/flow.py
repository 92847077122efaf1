"""Inverse flow model: desired cylinder velocity -> normalised valve command.

The model lives in :mod:`hydrohaptic.valve_flow` (below the plant, the schemes and the
controllers, so that the open-loop inputs of :mod:`hydrohaptic.sim.inputs` use it too);
this module re-exports it for the teleoperation side. See :mod:`hydrohaptic.valve_flow`
for the equations, their sources and the compiled kernels.

Example
-------
>>> v = ValveParams.sized(q_rated=3.0e-3, dp_nominal=10e6)
>>> round(valve_command(0.1, 0.02, 0.01, v), 4)
0.6667
"""

from __future__ import annotations

from hydrohaptic.valve_flow import (
    C_D,
    RHO_OIL,
    X_MAX,
    ValveParams,
    cylinder_velocity,
    default_valves,
    flow_ratio,
    flow_ratio_kernel,
    joint_velocity_limits,
    meter_in_drop,
    orifice_flow,
    spool_stroke,
    spool_stroke_kernel,
    valve_command,
    valve_command_at_load,
    valve_command_at_load_kernel,
    valve_command_kernel,
)

__all__ = [
    "C_D",
    "RHO_OIL",
    "X_MAX",
    "ValveParams",
    "cylinder_velocity",
    "default_valves",
    "flow_ratio",
    "flow_ratio_kernel",
    "joint_velocity_limits",
    "meter_in_drop",
    "orifice_flow",
    "spool_stroke",
    "spool_stroke_kernel",
    "valve_command",
    "valve_command_at_load",
    "valve_command_at_load_kernel",
    "valve_command_kernel",
]
