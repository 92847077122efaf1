"""Benchmark: cost of one plant step against MuJoCo's bare mj_step on the same model.

Prints JSON. Medians over repeats; the ratio is measured in the same run, so machine noise
affects both sides alike. Usage: ``python bench/plant.py [--machine NAME] [--steps N]``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import mujoco
import numpy as np

import hydrohaptic as hh
from hydrohaptic.hydraulics import HAVE_NUMBA, _hydraulic_step_py
from hydrohaptic.sim import Plant
from hydrohaptic.sim.inputs import make_input


def _time(fn, n: int, repeats: int) -> list[float]:  # type: ignore[no-untyped-def]
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(n)
        out.append((time.perf_counter() - t0) / n * 1e6)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--machine", default="excavator-20t")
    ap.add_argument("--env", default="block")
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    machine = hh.load_machine(args.machine)
    plant = Plant(machine, env=args.env)
    meas = plant.reset(seed=0)
    drive = make_input("sine", plant, 10.0)
    cmds = [drive(k * plant.dt, meas).copy() for k in range(args.steps)]
    for c in cmds[:50]:  # compile and warm up
        plant.step(c)

    def plant_steps(n: int) -> None:
        plant.reset(seed=0)
        for k in range(n):
            plant.step(cmds[k % len(cmds)])

    bare_data = mujoco.MjData(plant.model)

    def bare_steps(n: int) -> None:
        mujoco.mj_resetData(plant.model, bare_data)
        bare_data.qpos[:] = plant.data.qpos
        for _ in range(n):
            mujoco.mj_step(plant.model, bare_data)

    hyd = plant.hyd
    u = np.zeros(hyd.n)

    def kernel_py(n: int) -> None:
        for _ in range(n):
            _hydraulic_step_py(hyd.P, hyd.G, hyd.S, hyd.buf, hyd.counters, plant._index,
                               hyd.tables, cmds[0], u, plant._ten_length, plant._ten_velocity,
                               plant._qpos, plant._qvel, plant._ctrl, plant._ten_friction,
                               plant._ten_damping, plant._dof_friction, plant._dof_damping)

    plant_us, bare_us = [], []
    for _ in range(args.repeats):  # interleave so both see the same machine state
        plant_us += _time(plant_steps, args.steps, 1)
        bare_us += _time(bare_steps, args.steps, 1)
    py_us = _time(kernel_py, max(200, args.steps // 10), 3)
    p = statistics.median(plant_us)
    b = statistics.median(bare_us)
    print(json.dumps({
        "machine": args.machine,
        "environment": args.env,
        "steps_per_repeat": args.steps,
        "repeats": args.repeats,
        "numba": HAVE_NUMBA,
        "plant_step_us_median": p,
        "bare_mj_step_us_median": b,
        "ratio_plant_to_mj_step": p / b,
        "real_time_factor": 1e6 * plant.dt / p,
        "hydraulics_kernel_pure_python_us_median": statistics.median(py_us),
    }, indent=2))


if __name__ == "__main__":
    main()
