"""Wall-clock loop figures: period error p50/p99 and overruns at 1 kHz (JSON on stdout).

Runs ``--repeats`` times 5000 periods of a 1 kHz loop with a light task (and, with
``--station``, the machine station's tasks on the simulated plant, no operator), and
prints the median over repeats. Soft real time: a Python process on a shared VM.

    .venv/bin/python bench/runtime.py [--repeats 3] [--station]
"""

from __future__ import annotations

import argparse
import json
import statistics

from hydrohaptic.runtime.loop import MultiRateLoop, Task


def run_once(periods: int, station: bool) -> dict[str, float]:
    if station:
        from hydrohaptic.runtime.machine_station import MachineStation, MachineStationConfig

        st = MachineStation(MachineStationConfig(listen=("127.0.0.1", 0)))
        st.open()
        loop = MultiRateLoop(0.001, st.tasks())
        stats = loop.run(max_ticks=periods)
        st.close()
    else:
        acc = [0.0]

        def light(t: float) -> None:
            acc[0] += t

        loop = MultiRateLoop(0.001, [Task("light", 0.001, light)])
        stats = loop.run(max_ticks=periods)
    s = stats.summary()
    return {"p50_us": s["p50_s"] * 1e6, "p99_us": s["p99_s"] * 1e6, "max_us": s["max_s"] * 1e6,
            "overruns": s["overruns"], "skipped": s["skipped"], "ticks": s["ticks"]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--periods", type=int, default=5000)
    ap.add_argument("--station", action="store_true")
    a = ap.parse_args()
    runs = [run_once(a.periods, a.station) for _ in range(a.repeats)]
    out = {"rate_hz": 1000, "periods": a.periods, "repeats": a.repeats,
           "load": "machine-station (sim plant)" if a.station else "light task",
           **{k: statistics.median(r[k] for r in runs) for k in runs[0]}, "runs": runs}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
