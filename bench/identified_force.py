"""Per-call time of the live estimator, ``IdentifiedForce.update`` (JSON on stdout).

For each model (excavator; seed000 on the log loader) it builds an ``IdentifiedForce`` from
parameters identified on noise-free model torques (friction terms set to typical values),
feeds it a smooth motion with chamber pressures, and reports the median wall time of
``update`` and of ``model_torque`` over ``--calls`` calls after the tare window. With
``--baseline REV`` the module ``hydrohaptic/estimation/identified_force.py`` of git
revision REV is loaded alongside and timed in the same process, the two interleaved in
blocks, so that the figures compare like with like.

    .venv/bin/python bench/identified_force.py [--calls 20000] [--baseline REV]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
import types
from pathlib import Path
from typing import Any

import numpy as np

import hydrohaptic as hh
from hydrohaptic.estimation.endpoint import actuator_names
from hydrohaptic.estimation.identification import identify_torques
from hydrohaptic.estimation.identified_force import IdentifiedForce

MODULE = "src/hydrohaptic/estimation/identified_force.py"
CASES = (("excavator-20t", "gravity"), ("excavator-20t", "dynamic"),
         ("excavator-20t", "dynamic+friction"), ("log-loader-215", "seed000"))


def _baseline_class(rev: str) -> Any:
    root = Path(__file__).resolve().parents[1]
    src = subprocess.run(["git", "show", f"{rev}:{MODULE}"], cwd=root, check=True,
                         capture_output=True, text=True).stdout
    mod = types.ModuleType("hydrohaptic.estimation._identified_force_baseline")
    sys.modules[mod.__name__] = mod
    exec(compile(src, f"{rev}:{MODULE}", "exec"), mod.__dict__)
    return mod.IdentifiedForce


def _ident(m: hh.Machine, model: str) -> Any:
    rng = np.random.default_rng(0)
    N = 400
    q = rng.uniform(m.lower, m.upper, (N, m.n))
    qd = rng.uniform(-0.5, 0.5, (N, m.n))
    qdd = rng.uniform(-1.0, 1.0, (N, m.n))
    qd[:, 0] = qdd[:, 0] = 0.0
    if model in ("gravity", "seed000"):
        qd[:] = qdd[:] = 0.0
    ident = identify_torques(m, model, q, qd, qdd, m.inverse_dynamics(q, qd, qdd),
                             offsets=model.startswith("dynamic"))
    for i, name in enumerate(ident.names):
        if name.endswith(".F_c"):
            ident.params[i] = 2000.0
        elif name.endswith(".b"):
            ident.params[i] = 5.0e4
        elif name.endswith(".F_0"):
            ident.params[i] = 300.0
    return ident


def _inputs(m: hh.Machine, count: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    t = np.arange(count) * 0.01
    mid = 0.5 * (m.lower + m.upper)
    amp = 0.25 * (m.upper - m.lower)
    rng = np.random.default_rng(1)
    na = len(actuator_names(m))
    out = []
    for k in range(count):
        q = mid + amp * np.sin(0.7 * t[k] + np.arange(m.n))
        out.append((q, 8e6 + 1e6 * rng.standard_normal(na), 4e6 + 1e6 * rng.standard_normal(na)))
    return out


def _time(src: Any, inputs: list[Any], arms_ref: Any) -> tuple[list[float], list[float]]:
    upd: list[float] = []
    tor: list[float] = []
    clock = time.perf_counter_ns
    for q, ph, pr in inputs:
        t0 = clock()
        src.update(q, ph, pr)
        t1 = clock()
        upd.append((t1 - t0) * 1e-3)
    ql = inputs[0][0].tolist()
    z = [0.0] * len(ql)
    for _ in range(len(inputs)):
        t0 = clock()
        src.model_torque(ql, z, z, arms_ref, False)
        t1 = clock()
        tor.append((t1 - t0) * 1e-3)
    return upd, tor


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=20000)
    ap.add_argument("--block", type=int, default=500)
    ap.add_argument("--baseline", default=None, help="git revision to compare with")
    a = ap.parse_args()
    classes = {"now": IdentifiedForce}
    if a.baseline:
        classes["baseline"] = _baseline_class(a.baseline)
    report: dict[str, Any] = {}
    for name, model in CASES:
        m = hh.load_machine(name)
        ident = _ident(m, model)
        valves = actuator_names(m)
        inputs = _inputs(m, a.block)
        srcs = {k: cls(m, valves, ident, 0.2, dt=0.01) for k, cls in classes.items()}
        arms = srcs["now"].act.moment_arms(inputs[0][0]).tolist()
        for s in srcs.values():  # tare window and warm-up
            for q, ph, pr in inputs[:100]:
                s.update(q, ph, pr)
        upd: dict[str, list[float]] = {k: [] for k in srcs}
        tor: dict[str, list[float]] = {k: [] for k in srcs}
        for _ in range(max(1, a.calls // a.block)):
            for k, s in srcs.items():
                u, t = _time(s, inputs, arms)
                upd[k] += u
                tor[k] += t
        row = {f"{k}_update_us": round(statistics.median(v), 2) for k, v in upd.items()}
        row.update({f"{k}_model_torque_us": round(statistics.median(v), 2)
                    for k, v in tor.items()})
        if "baseline" in srcs:
            row["update_ratio"] = round(row["now_update_us"] / row["baseline_update_us"], 3)
            row["model_torque_ratio"] = round(row["now_model_torque_us"]
                                              / row["baseline_model_torque_us"], 3)
        report[f"{name}/{model}"] = row
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
