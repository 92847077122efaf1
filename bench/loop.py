"""Benchmark of the closed teleoperation loop (issue 4): prints JSON.

Two variants of the same loop are run interleaved, seed by seed, in one process (the
machine is shared and noisy: compare only figures of one run):

- ``compiled``: the default (compiled machine side, truth probe, ``gc.freeze``);
- ``baseline``: ``compiled=False, freeze_gc=False``, the previous path (pinocchio
  Jacobian, numpy damped inverse, per-cylinder flow model, ``Plant.truth`` for the trace).

For each: ``real_time_factor`` (simulated over wall time of the whole loop: operator,
master, scheme, link, controller, estimator, plant, trace; median, min, max of the runs),
``master_step_us`` (wall time of the master-side computation of one 1 kHz step: link
receive, operator, scheme, hand, master, link send; p50 / p99 over every step of the
timed runs), ``controller_call_us`` (one machine-side call: force estimate + coordinated
control, 100 Hz by default; p50 / p99). ``speedup`` is the ratio of the medians,
compiled over baseline; ``plant_step_us`` is one plant step alone (median).

Usage: ``.venv/bin/python bench/loop.py [--runs 5] [--duration 10]``
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import numpy as np

import hydrohaptic as hh
from hydrohaptic.closedloop import ClosedLoop

VARIANTS = {"compiled": {}, "baseline": {"compiled": False, "freeze_gc": False}}


def _pct(values: list[int], q: float) -> float:
    return float(np.percentile(np.asarray(values, dtype=float), q)) / 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--scheme", default="rate-stiffness")
    ap.add_argument("--operator", default="force-target")
    ap.add_argument("--env", default="wall")
    args = ap.parse_args()
    m = hh.load_machine("excavator-20t")
    kw = {"scheme": args.scheme, "operator": args.operator, "env": args.env}
    for opts in VARIANTS.values():  # warm-up: numba compilation, caches
        ClosedLoop(m, **kw, **opts).run(0.2)
    out: dict[str, object] = {"machine": m.name, **kw, "duration_s": args.duration,
                              "runs": args.runs, "python": platform.python_version(),
                              "cpus": os.cpu_count(),
                              "load_average": list(os.getloadavg())}
    rtf: dict[str, list[float]] = {k: [] for k in VARIANTS}
    master: dict[str, list[int]] = {k: [] for k in VARIANTS}
    ctrl: dict[str, list[int]] = {k: [] for k in VARIANTS}
    for seed in range(args.runs):
        for name, opts in VARIANTS.items():
            loop = ClosedLoop(m, **kw, seed=seed, **opts).run(args.duration)
            rtf[name].append(loop.summary()["real_time_factor"])
            t_loop = ClosedLoop(m, **kw, seed=seed, **opts)
            t_loop.run(min(args.duration, 5.0), timing=True)
            master[name] += t_loop.master_ns
            ctrl[name] += t_loop.controller_ns
    for name in VARIANTS:
        r = rtf[name]
        out[name] = {
            "real_time_factor": {"median": statistics.median(r), "min": min(r), "max": max(r)},
            "master_step_us": {"p50": _pct(master[name], 50), "p99": _pct(master[name], 99),
                               "samples": len(master[name])},
            "controller_call_us": {"p50": _pct(ctrl[name], 50), "p99": _pct(ctrl[name], 99),
                                   "samples": len(ctrl[name])},
        }
    out["speedup"] = {
        "real_time_factor": statistics.median(rtf["compiled"])
        / statistics.median(rtf["baseline"]),
        "controller_call_p50": _pct(ctrl["baseline"], 50) / _pct(ctrl["compiled"], 50),
        "master_step_p99": _pct(master["baseline"], 99) / _pct(master["compiled"], 99),
    }
    loop = ClosedLoop(m, scheme=args.scheme, operator="hands-off", env=args.env)
    u = np.zeros(loop.plant.n_valves)
    per = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(2000):
            loop.plant.step(u)
        per.append((time.perf_counter() - t0) / 2000 * 1e6)
    out["plant_step_us"] = {"median": statistics.median(per)}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
