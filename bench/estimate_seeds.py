"""Endpoint-force accuracy over several seed pairs (issue 5): prints JSON.

The protocol of docs/estimation.md ("Figures measured"), repeated for ``--pairs`` pairs of
seeds: identify every model on a ``--input excite`` run (seed ``2k + 1``, ``--excite`` s,
plant with friction, encoder noise and 0.5 % FS transducer errors), estimate the endpoint
force of a ``--env block --input press`` run (seed ``2k + 2``, ``--press`` s) with the
default solve (friction-weighted point, tare), and compare with MuJoCo's contact force:
steady-contact RMS of ``|F_est - F_true|`` (from 0.5 s after the onset) and its percentage of
the steady-contact peak. False contacts: the contact detector (5 kN on / 3 kN off / 0.2 s)
on a free ``--input excite`` run (seed ``1000 + k``, ``--free`` s) estimated with the same
parameters, onsets per minute.

Per model: every pair's figures, their median and worst, and how many pairs meet
<= 400 N and <= 2 % of the peak.

Usage: ``.venv/bin/python bench/estimate_seeds.py [--pairs 5] [--excite 60] [--press 8]``
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

import hydrohaptic as hh
from hydrohaptic.estimation.contact import contact_onsets, detect_contact
from hydrohaptic.estimation.pipeline import (
    error_summary,
    estimate_samples,
    identify_samples,
    load_samples,
)
from hydrohaptic.sim.run import run_open_loop

MODELS = ("gravity", "dynamic", "dynamic+friction")
#: Done-when bounds of issue 5: RMS error (N) and fraction of the peak contact force.
RMS_BOUND_N, PEAK_FRACTION = 400.0, 0.02


def one_pair(m: hh.Machine, k: int, excite_s: float, press_s: float, free_s: float,
             d: Path) -> dict[str, Any]:
    """Identify on excite seed 2k+1, evaluate on press seed 2k+2 and on a free run."""
    ex_log, pr_log, fr_log = d / f"excite{k}.mcap", d / f"press{k}.mcap", d / f"free{k}.mcap"
    run_open_loop(m, env="none", input_name="excite", duration=excite_s, seed=2 * k + 1,
                  log_path=ex_log)
    run_open_loop(m, env="block", input_name="press", duration=press_s, seed=2 * k + 2,
                  log_path=pr_log)
    run_open_loop(m, env="none", input_name="excite", duration=free_s, seed=1000 + k,
                  log_path=fr_log)
    ex, pr, fr = load_samples(ex_log), load_samples(pr_log), load_samples(fr_log)
    out: dict[str, Any] = {"excite_seed": 2 * k + 1, "press_seed": 2 * k + 2}
    for model in MODELS:
        ident = identify_samples(ex, model, v_moving=0.005 if "friction" in model else 0.0,
                                 qd_static=0.03, qdd_static=0.1)
        s = error_summary(estimate_samples(pr, ident), pr.F_true_B)
        est_free = estimate_samples(fr, ident)
        mag = np.linalg.norm(est_free.F_end_B, axis=1)
        ok = np.isfinite(mag)
        flags = detect_contact(est_free.t[ok], mag[ok], on=5000.0, off=3000.0,
                               min_duration=0.2)
        minutes = (fr.t[-1] - fr.t[0]) / 60.0
        rms, peak = s["rms_error_steady_contact_N"], s["steady_contact_peak_force_N"]
        out[model] = {"rms_steady_N": rms, "peak_steady_N": peak,
                      "pct_of_peak": 100.0 * rms / peak if rms and peak else None,
                      "false_contacts_per_min": contact_onsets(flags) / minutes,
                      "cond": ident.cond}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=5)
    ap.add_argument("--excite", type=float, default=60.0, help="identification run, s")
    ap.add_argument("--press", type=float, default=8.0, help="evaluation run, s")
    ap.add_argument("--free", type=float, default=30.0, help="free-motion run, s")
    args = ap.parse_args()
    m = hh.load_machine("excavator-20t")
    pairs = []
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.pairs):
            pairs.append(one_pair(m, k, args.excite, args.press, args.free, Path(tmp)))
            print(f"pair {k + 1}/{args.pairs} done, {time.perf_counter() - t0:.0f} s",
                  file=sys.stderr, flush=True)
    summary: dict[str, Any] = {}
    for model in MODELS:
        rms = np.array([p[model]["rms_steady_N"] for p in pairs], dtype=float)
        pct = np.array([p[model]["pct_of_peak"] for p in pairs], dtype=float)
        fc = np.array([p[model]["false_contacts_per_min"] for p in pairs], dtype=float)
        summary[model] = {
            "rms_steady_median_N": float(np.median(rms)), "rms_steady_max_N": float(rms.max()),
            "pct_of_peak_max": float(pct.max()),
            "pairs_meeting_400N_and_2pct": int(np.sum((rms <= RMS_BOUND_N)
                                                      & (pct <= 100 * PEAK_FRACTION))),
            "false_contacts_per_min_max": float(fc.max())}
    print(json.dumps({"machine": m.name, "pairs": args.pairs, "excite_s": args.excite,
                      "press_s": args.press, "free_s": args.free,
                      "wall_s": time.perf_counter() - t0, "summary": summary,
                      "per_pair": pairs}, indent=1))


if __name__ == "__main__":
    main()
