"""The simulated hydraulic machine (MuJoCo plant, hydraulics, sensors, environments)."""

from hydrohaptic.sim.environments import ENVIRONMENTS, EnvironmentSpec
from hydrohaptic.sim.plant import Event, Measurement, Plant, Truth

__all__ = ["ENVIRONMENTS", "EnvironmentSpec", "Event", "Measurement", "Plant", "Truth"]
