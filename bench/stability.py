"""Benchmark: vectorised stability sweeps against a python-control loop, in one run.

Prints JSON: median wall times of a 1e4-point verdict sweep (Routh, numpy), a 1e4-point
bound sweep (imaginary-axis crossings, numpy), and the same 1e4 verdicts from looping
python-control (``feedback(...).poles()``), with the ratio and the agreement.

    .venv/bin/python bench/stability.py [--points N] [--repeats R] [--pc-points M]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from hydrohaptic.analysis.bounds import max_gain, pc_stable, stable
from hydrohaptic.onedim import OneDimParams


def _median_time(fn: Callable[[], Any], repeats: int) -> tuple[float, Any]:
    times = []
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--points", type=int, default=10_000)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--pc-points", type=int, default=10_000,
                    help="points looped through python-control (the full grid by default)")
    args = ap.parse_args()

    p = OneDimParams(delay=0.4)  # rate + direct force, first-order machine, Pade 6
    scheme = "rate-force"
    n = int(round(np.sqrt(args.points)))
    G = np.logspace(-4, -1, n)[:, None] * np.ones((1, n))
    m_l = np.ones((n, 1)) * np.logspace(2, 4, n)[None, :]
    sweep = {"m_l": m_l}

    t_verdict, verdict = _median_time(lambda: stable(p, scheme, G, sweep), args.repeats)
    t_bound, bound = _median_time(lambda: max_gain(p, scheme, sweep), args.repeats)

    flatG = G.ravel()
    flatm = m_l.ravel()
    k = min(args.pc_points, flatG.size)
    idx = np.linspace(0, flatG.size - 1, k).astype(int)
    t0 = time.perf_counter()
    pc = np.array([pc_stable(p.with_(m_l=float(flatm[i])), scheme, float(flatG[i]))
                   for i in idx])
    t_pc = (time.perf_counter() - t0) * flatG.size / k
    agree = int(np.sum(pc == verdict.ravel()[idx]))
    doc = {
        "machine": platform.processor() or platform.machine(),
        "scheme": scheme,
        "delay_s": p.delay,
        "pade_order": p.pade_order,
        "points": int(flatG.size),
        "vectorised_verdict_s_median": t_verdict,
        "vectorised_bound_s_median": t_bound,
        "python_control_loop_s": t_pc,
        "python_control_points_timed": k,
        "ratio_loop_over_vectorised_verdict": t_pc / t_verdict,
        "ratio_loop_over_vectorised_bound": t_pc / t_bound,
        "verdicts_agree": f"{agree}/{k}",
        "stable_fraction": float(np.mean(verdict)),
        "bound_range": [float(np.min(bound)), float(np.max(bound))],
    }
    print(json.dumps(doc, indent=2))


if __name__ == "__main__":
    main()
