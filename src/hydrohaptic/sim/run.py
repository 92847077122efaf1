"""Run the plant with an open-loop input, log it, and summarise (``hydrohaptic simulate``).

>>> import hydrohaptic as hh
>>> from hydrohaptic.sim.run import run_open_loop
>>> summary = run_open_loop(hh.load_machine("excavator-20t"), env="none", input_name="sine",
...                         duration=0.2)
>>> summary["sim_time_s"]
0.2
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from hydrohaptic.datalog import LogWriter
from hydrohaptic.machine import Machine
from hydrohaptic.sim.environments import EnvironmentSpec
from hydrohaptic.sim.inputs import make_input
from hydrohaptic.sim.plant import Plant


class RateEstimator:
    """Causal joint-rate estimate from encoder angles: backward difference through a
    first-order low-pass of cutoff ``f_c`` (Hz); its group delay is about 1/(2 pi f_c)
    (16 ms at 10 Hz)."""

    def __init__(self, n: int, dt: float, f_c: float = 10.0) -> None:
        self.dt = dt
        self.alpha = 1.0 - math.exp(-2.0 * math.pi * f_c * dt)
        self.q_prev = np.zeros(n)
        self.qd = np.zeros(n)
        self._started = False

    def update(self, q: np.ndarray) -> np.ndarray:
        """Feed the new angles (rad); returns the rate estimate (rad/s)."""
        if not self._started:
            self.q_prev[:] = q
            self._started = True
        raw = (q - self.q_prev) / self.dt
        self.qd += self.alpha * (raw - self.qd)
        self.q_prev[:] = q
        return self.qd


def run_metadata(plant: Plant, **run: Any) -> dict[str, Any]:
    """Log metadata: machine name, its whole description, environment and run settings."""
    env = plant.env
    assert isinstance(env, EnvironmentSpec)
    return {
        "machine": plant.machine.name,
        "machine_spec": plant.machine.spec.model_dump(mode="json"),
        "environment": {k: getattr(env, k) for k in env.__dataclass_fields__},
        "dt": plant.dt,
        "valve_names": list(plant.valve_names),
        "joint_names": list(plant.machine.joint_names),
        **run,
    }


def log_plant_sample(log: LogWriter, meas: Any, qd_hat: np.ndarray, truth: Any) -> None:
    """Write one sample of the plant's topics: measured and true joint state, pressures,
    valve command and the true endpoint force (design.md section 6)."""
    t = meas.t
    log.write("/machine/joint_state", t, q=meas.q, qd=qd_hat)
    log.write("/machine/pressures", t, p_head=meas.p_head, p_rod=meas.p_rod)
    log.write("/machine/valve_cmd", t, u=meas.valve_cmd)
    log.write("/truth/joint_state", t, q=truth.q, qd=truth.qd)
    log.write("/truth/endpoint_force", t, f=truth.F_end_B)


def run_plant(
    plant: Plant,
    drive: Callable[[float, Any], np.ndarray],
    duration: float,
    *,
    seed: int = 0,
    q0: np.ndarray | None = None,
    log_path: str | Path | None = None,
    log_rate: float = 200.0,
    metadata: dict[str, Any] | None = None,
    progress: Callable[[float], None] | None = None,
) -> dict[str, Any]:
    """Run ``drive(t, measurement) -> valve command`` on ``plant`` from ``reset(seed, q0)``
    for ``duration`` s; optionally log (MCAP) at ``log_rate`` Hz.

    Returns
    -------
    dict
        ``sim_time_s``, ``wall_time_s``, ``real_time_factor``, ``events`` (counts by kind),
        ``rejected_commands``, ``final_q``, ``max_pressure_Pa``, ``min_pressure_Pa``,
        ``max_endpoint_force_N`` and the log path.
    """
    if not (duration > 0.0 and math.isfinite(duration)):
        raise ValueError(f"duration must be a positive number of seconds, got {duration!r}")
    if not log_rate > 0.0:
        raise ValueError(f"log_rate must be > 0 Hz, got {log_rate!r}")
    meas = plant.reset(seed=seed, q=q0)
    steps = int(round(duration / plant.dt))
    every = max(1, int(round(1.0 / (log_rate * plant.dt))))
    log = None
    if log_path is not None:
        log = LogWriter(log_path, run_metadata(plant, duration=duration, seed=seed,
                                               log_rate=log_rate, **(metadata or {})))
    rate = RateEstimator(plant.machine.n, plant.dt)
    p_max, p_min, f_max = 0.0, math.inf, 0.0
    n_events = 0
    t0 = time.perf_counter()
    try:
        for k in range(steps):
            meas = plant.step(drive(meas.t, meas))
            qd_hat = rate.update(meas.q)
            if k % every == 0 or k == steps - 1:
                truth = plant.truth()
                p_max = max(p_max, float(truth.p_head.max()), float(truth.p_rod.max()))
                p_min = min(p_min, float(truth.p_head.min()), float(truth.p_rod.min()))
                f_max = max(f_max, float(np.linalg.norm(truth.F_end_B)))
                if log is not None:
                    log_plant_sample(log, meas, qd_hat, truth)
                if progress is not None:
                    progress(meas.t)
            if log is not None and len(plant.events) > n_events:
                for e in plant.events[n_events:]:
                    log.write("/runtime/events", e.t, kind=e.kind, detail=e.detail)
                n_events = len(plant.events)
    finally:
        if log is not None:
            log.close()
    wall = time.perf_counter() - t0
    sim_time = steps * plant.dt
    return {
        "machine": plant.machine.name,
        "environment": plant.env.name,  # type: ignore[union-attr]
        "seed": seed,
        "sim_time_s": round(sim_time, 9),
        "wall_time_s": wall,
        "real_time_factor": sim_time / wall if wall > 0 else math.inf,
        "events": plant.event_counts,
        "rejected_commands": plant.rejected_commands,
        "final_q": plant.truth().q.tolist(),
        "max_pressure_Pa": p_max,
        "min_pressure_Pa": p_min,
        "max_endpoint_force_N": f_max,
        "log": str(log_path) if log_path is not None else None,
    }


def run_open_loop(
    machine: Machine,
    *,
    env: str | EnvironmentSpec = "none",
    input_name: str = "steps",
    duration: float = 10.0,
    seed: int = 0,
    log_path: str | Path | None = None,
    log_rate: float = 200.0,
    progress: Callable[[float], None] | None = None,
) -> dict[str, Any]:
    """Simulate ``duration`` s with the named input (:data:`hydrohaptic.sim.inputs.INPUTS`);
    optionally write an MCAP log. Returns the summary of :func:`run_plant` with ``input``.
    """
    if not (duration > 0.0 and math.isfinite(duration)):
        raise ValueError(f"duration must be a positive number of seconds, got {duration!r}")
    plant = Plant(machine, env=env)
    plant.reset(seed=seed)
    drive = make_input(input_name, plant, duration, seed)
    summary = run_plant(plant, drive, duration, seed=seed, log_path=log_path,
                        log_rate=log_rate, metadata={"input": input_name}, progress=progress)
    summary["input"] = input_name
    return summary
