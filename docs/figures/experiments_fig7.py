"""Seed 000 Fig. 7 analogue and the numbers of docs/experiments.md (force-target trials).

Runs the demo's protocol (``hydrohaptic demo``: log-loader-215, rate-stiffness with
K_r = 0.1, novice/trained/expert, targets -10, -5, 5, 10, 15 kN, two repetitions, seed 0)
with both force-target strategies, the scheme comparison of the demo (novice + trained,
5, 10, 15 kN, one repetition) with both, and the stiffness protocol over seeds 0-3; writes
``experiments_fig7.png`` (the protocol's strategy, move-and-wait) and
``experiments_fig7_facts.json`` next to this file::

    .venv/bin/python docs/figures/experiments_fig7.py
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from hydrohaptic.experiments.statistics import error_stats
from hydrohaptic.experiments.trials import (
    COMPARISON_SCHEMES,
    TRIALS_STRATEGY,
    fig7,
    run_trials,
    summarise,
)

HERE = Path(__file__).resolve().parent
MACHINE = "log-loader-215"
SUBJECTS = ["novice", "trained", "expert"]
TARGETS = [-10e3, -5e3, 5e3, 10e3, 15e3]


def stats(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Error statistics, stops by judgement, median stop time, growing oscillations."""
    s = error_stats([r["error_N"] for r in rows])
    return {"n": s.n, "mean": s.mean, "sd": s.sd, "ci95": list(s.ci95), "rms": s.rms,
            "judged": sum(bool(r["judged"]) for r in rows),
            "time_to_stop_median_s": float(np.median([r["t_stop_s"] for r in rows])),
            "unstable": sum(r["oscillation_growth"] > 1.5 for r in rows),
            "moves_median": float(np.median([r["moves"] for r in rows]))}


def by(rows: list[dict[str, Any]]) -> dict[str, Any]:
    out = {"pooled": stats(rows),
           "compression": stats([r for r in rows if r["target_N"] > 0]),
           "tension": stats([r for r in rows if r["target_N"] < 0])}
    for s in SUBJECTS:
        out[s] = stats([r for r in rows if r["subject"] == s])
    return out


def main() -> None:
    facts: dict[str, Any] = {"machine": MACHINE, "protocol_strategy": TRIALS_STRATEGY}
    rows_by: dict[str, list[dict[str, Any]]] = {}
    for strategy in ("continuous", "move-and-wait"):
        t0 = time.perf_counter()
        rows = run_trials(MACHINE, "rate-stiffness", SUBJECTS, TARGETS, 2, trial_time=10.0,
                          options={"K_r": 0.1}, strategy=strategy)
        wall = time.perf_counter() - t0
        rows_by[strategy] = rows
        d = by(rows)
        d["wall_s"] = wall
        d["estimate_error_rms_N"] = summarise(rows)["estimate_error_rms_N"]
        comp = {}
        for label, scheme, opts in COMPARISON_SCHEMES:
            r = rows if label == "rate-stiffness" else run_trials(
                MACHINE, scheme, SUBJECTS[:2], [5e3, 10e3, 15e3], 1, trial_time=10.0,
                options=opts, strategy=strategy)
            comp[label] = stats(r)
        d["schemes"] = comp
        seeds = []
        for seed in (0, 1, 2, 3):
            seeds += run_trials(MACHINE, "rate-stiffness", SUBJECTS, TARGETS, 2,
                                trial_time=10.0, options={"K_r": 0.1}, strategy=strategy,
                                seed=seed)
        d["seeds_0_3"] = by(seeds)
        facts[strategy] = d
    fig = fig7(rows_by[TRIALS_STRATEGY],
               f"{MACHINE}, rate-stiffness, {TRIALS_STRATEGY}: achieved vs target")
    fig.savefig(HERE / "experiments_fig7.png", dpi=100)
    (HERE / "experiments_fig7_facts.json").write_text(
        json.dumps(facts, indent=1, default=float) + "\n", encoding="utf-8")
    for strategy in ("continuous", "move-and-wait"):
        for k in ("pooled", "compression", "tension"):
            s = facts[strategy][k]
            print(f"{strategy:14s} {k:12s} n={s['n']} mean={s['mean']:.0f} sd={s['sd']:.0f} "
                  f"judged={s['judged']} t_med={s['time_to_stop_median_s']:.2f} "
                  f"unstable={s['unstable']}")


if __name__ == "__main__":
    main()
