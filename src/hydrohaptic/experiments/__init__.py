"""Experiments: force-target trials, scheme comparison, torque compensation, sweeps."""
