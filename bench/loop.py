"""Benchmark of the closed teleoperation loop (issue 4): prints JSON.

- ``master_step_us``: wall time of the master-side computation of one 1 kHz step (link
  receive, operator, scheme, hand, master, link send), p50 / p99 over every step of the
  runs;
- ``controller_call_us``: one machine-side call (force estimate + coordinated control),
  p50 / p99 (it runs at ``controller_rate``, 100 Hz by default);
- ``plant_step_us``: one plant step alone, median;
- ``real_time_factor``: simulated over wall time of the whole loop (operator, master,
  scheme, link, controller, estimator, plant, trace), median of the runs, with the
  pinocchio kinematics backend (default) and with the numpy reference.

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
    ClosedLoop(m, scheme=args.scheme, operator=args.operator, env=args.env).run(0.2)  # warm
    out: dict[str, object] = {"machine": m.name, "scheme": args.scheme,
                              "operator": args.operator, "env": args.env,
                              "duration_s": args.duration, "runs": args.runs,
                              "python": platform.python_version(),
                              "cpus": os.cpu_count()}
    master: list[int] = []
    ctrl: list[int] = []
    for fast in (True, False):
        rtf = []
        for seed in range(args.runs):
            loop = ClosedLoop(m, scheme=args.scheme, operator=args.operator, env=args.env,
                              seed=seed, fast_kinematics=fast)
            loop.run(args.duration)
            rtf.append(loop.summary()["real_time_factor"])
            if fast:
                t_loop = ClosedLoop(m, scheme=args.scheme, operator=args.operator,
                                    env=args.env, seed=seed)
                t_loop.run(min(args.duration, 5.0), timing=True)
                master += t_loop.master_ns
                ctrl += t_loop.controller_ns
        key = "real_time_factor" if fast else "real_time_factor_numpy_kinematics"
        out[key] = {"median": statistics.median(rtf), "min": min(rtf), "max": max(rtf)}
    out["master_step_us"] = {"p50": _pct(master, 50), "p99": _pct(master, 99),
                             "samples": len(master)}
    out["controller_call_us"] = {"p50": _pct(ctrl, 50), "p99": _pct(ctrl, 99),
                                 "samples": len(ctrl)}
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
