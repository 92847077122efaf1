"""Benchmark: the same sweep on a local Dask cluster with 1 and with 2 workers.

Prints JSON: wall time of each and the speed-up, measured in one run. Each run writes to
its own fresh CSV, so nothing is resumed. Usage: ``python bench/sweep.py [--cells N]``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from hydrohaptic.experiments.sweep import grid, run_sweep


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=10.0)
    args = ap.parse_args()
    gains = [0.25, 0.5, 1.0, 2.0, 4.0]
    delays = [0.0, 0.1, 0.2, 0.3, 0.4]
    cells = grid(["rate-force", "rate-derivative", "rate-stiffness", "position-force"], gains,
                 delays, ["novice", "trained"], args.duration)  # 200 cells
    out: dict[str, object] = {"cells": len(cells), "cell_duration_s": args.duration}
    with tempfile.TemporaryDirectory() as tmp:
        for workers in (1, 2):
            res = run_sweep(cells, Path(tmp) / f"w{workers}.csv", n_workers=workers)
            out[f"wall_s_{workers}_worker"] = res["wall_s"]
    out["speedup_2_vs_1"] = out["wall_s_1_worker"] / out["wall_s_2_worker"]  # type: ignore[operator]
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
