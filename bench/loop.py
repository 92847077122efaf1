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
``tick_us`` is the per-tick cost split by component (default loop, contact with the
wall after a 2 s run): each component's own method called 3000 times on the loop's
objects (operator, scheme, hand + master, link send + receive, plant), the machine
side amortised over its 100 Hz calls, ``body`` the rest of a whole tick (wall time of a
timed 2 s run over its ticks).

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


def _per_call(fn: object, n: int = 3000) -> float:
    """Median over 3 batches of the wall time of one call of ``fn()``, us."""
    per = []
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()  # type: ignore[operator]
        per.append((time.perf_counter() - t0) / n * 1e6)
    return statistics.median(per)


def tick_breakdown(m: hh.Machine, kw: dict[str, str]) -> dict[str, float]:
    """Per-tick cost by component, us (see the module docstring)."""
    from hydrohaptic.operator import Observation

    loop = ClosedLoop(m, **kw, seed=0).run(2.0)
    op, scheme, master, state, hand = loop.op, loop.scheme, loop.master, loop.state, loop.hand
    f_e = [0.0, 0.0, -5.0e3]
    obs = Observation(state.x, state.xd, [0.0, 0.0, 0.0], master.stiffness,
                      [0.0, 0.0, 0.0], None)
    op_step = getattr(op, "update", op.step)
    sch_step = getattr(scheme, "update", scheme.step)
    out = sch_step(state.x, state.xd, f_e)
    it = op_step(obs)
    f_h = [0.0] * 3

    def hand_master() -> None:
        if hasattr(hand, "force_into"):
            hand.force_into(it.x_des, it.xd_des, state.x, state.xd, f_h)
            master.step(state, f_h, out.f_fb, hand.m_h)
        else:
            master.step(state, hand.force(it.x_des, it.xd_des, state.x, state.xd),
                        out.f_fb, hand.m_h)

    link = loop.uplink
    tick = [loop.tick]

    def link_step() -> None:
        tick[0] += 1
        link.send(tick[0], [0.0, 0.0, 0.0])
        link.receive(tick[0])

    u = np.zeros(loop.plant.n_valves)
    res = {"operator": _per_call(lambda: op_step(obs)),
           "scheme": _per_call(lambda: sch_step(state.x, state.xd, f_e)),
           "hand_master": _per_call(hand_master),
           "link": _per_call(link_step)}
    t_loop = ClosedLoop(m, **kw, seed=0)
    t_loop.run(2.0)
    res["plant"] = _per_call(lambda: t_loop.plant.step(u), 1000)
    t_loop = ClosedLoop(m, **kw, seed=0)
    t_loop.run(2.0)
    w0 = t_loop.wall_time
    t_loop.run(2.0)
    res["whole_tick"] = (t_loop.wall_time - w0) / 2000 * 1e6
    c_loop = ClosedLoop(m, **kw, seed=0)
    c_loop.run(4.0, timing=True)
    res["machine_side"] = float(np.mean(c_loop.controller_ns)) / 1e3 / c_loop.n_ctrl
    res["body"] = res["whole_tick"] - sum(v for k, v in res.items() if k != "whole_tick")
    res["real_time_factor"] = 1e3 / res["whole_tick"]
    return {k: round(v, 2) for k, v in res.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--scheme", default="rate-stiffness")
    ap.add_argument("--operator", default="force-target")
    ap.add_argument("--env", default="wall")
    ap.add_argument("--breakdown-only", action="store_true",
                    help="print only tick_us (the per-component split)")
    args = ap.parse_args()
    m = hh.load_machine("excavator-20t")
    kw = {"scheme": args.scheme, "operator": args.operator, "env": args.env}
    for opts in VARIANTS.values():  # warm-up: numba compilation, caches
        ClosedLoop(m, **kw, **opts).run(0.2)
    if args.breakdown_only:
        print(json.dumps({"tick_us": tick_breakdown(m, kw),
                          "load_average": list(os.getloadavg())}, indent=2))
        return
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
    out["tick_us"] = tick_breakdown(m, kw)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
