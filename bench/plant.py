"""Benchmark: cost of one plant step against MuJoCo's bare mj_step on the same model.

Prints JSON. Medians over interleaved repeats; the ratio is measured in the same run, so
machine noise affects both sides alike (:func:`hydrohaptic.benchmarks.plant_bench`).
Usage: ``python bench/plant.py [--machine NAME] [--env ENV] [--steps N] [--repeats R]``.
"""

from __future__ import annotations

import argparse
import json

from hydrohaptic.benchmarks import plant_bench


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--machine", default="excavator-20t")
    ap.add_argument("--env", default="block")
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    print(json.dumps(plant_bench(args.machine, args.env, args.steps, args.repeats), indent=2))


if __name__ == "__main__":
    main()
