"""Identification speed: hydrohaptic's batched regressors + normal equations against a stacked
pinocchio ``computeJointTorqueRegressor`` least-squares baseline, same run, medians.

Prints JSON: seconds for 1e6 samples (gravity, rho_G) and 1e5 samples (dynamic base
parameters), the baseline's seconds and the ratio; and the same fits with the robust
standard errors the pipeline uses (dynamic: automatic blocks, CR2; gravity: 5000 hold
clusters, CR2).  Usage: ``python bench/identify.py``.
"""

from __future__ import annotations

import json
import statistics
import time

import numpy as np

import hydrohaptic as hh
from hydrohaptic.estimation.identification import identify_torques
from hydrohaptic.model_check import pinocchio_model


def _median(fn, repeats: int) -> float:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return statistics.median(out)


def main() -> None:
    import pinocchio as pin

    m = hh.load_machine("excavator-20t")
    rng = np.random.default_rng(0)
    pm, pd = pinocchio_model(m)
    beta_idx = m.base_parameters.independent

    def states(N: int):
        q = rng.uniform(m.lower, m.upper, (N, m.n))
        qd = rng.uniform(-1, 1, (N, m.n))
        qdd = rng.uniform(-2, 2, (N, m.n))
        q[:, 0] = qd[:, 0] = qdd[:, 0] = 0.0
        return q, qd, qdd

    def pin_fit(q, qd, qdd, tau, static: bool, n_base: int | None):
        rows = []
        for k in range(len(q)):
            v = np.zeros(m.n) if static else qd[k]
            a = np.zeros(m.n) if static else qdd[k]
            rows.append(np.array(pin.computeJointTorqueRegressor(pm, pd, q[k], v, a)))
        Y = np.concatenate(rows)
        Y = Y[:, beta_idx]
        return np.linalg.lstsq(Y, tau.reshape(-1), rcond=None)[0]

    out: dict[str, object] = {"machine": m.name}
    # gravity, 1e6 samples (baseline on 1e5, scaled: the pinocchio loop is linear in N)
    q, _, _ = states(1_000_000)
    z = np.zeros_like(q)
    tau = m.gravity_torque(q[:2000])
    tau = np.concatenate([tau] * 500)
    t_g = _median(lambda: identify_torques(m, "gravity", q, z, z, tau), 3)
    nb = 100_000
    t_pg = _median(lambda: pin_fit(q[:nb], z[:nb], z[:nb], tau[:nb], True, None), 1) * 10
    out["gravity_1e6_s"] = t_g
    out["gravity_pinocchio_1e6_s (from 1e5 x 10)"] = t_pg
    out["gravity_speedup"] = t_pg / t_g
    # dynamic, 1e5 samples
    q, qd, qdd = states(100_000)
    tau = m.inverse_dynamics(q[:5000], qd[:5000], qdd[:5000])
    q, qd, qdd = q[:5000], qd[:5000], qdd[:5000]
    q, qd, qdd, tau = (np.concatenate([x] * 20) for x in (q, qd, qdd, tau))
    t_d = _median(lambda: identify_torques(m, "dynamic", q, qd, qdd, tau), 3)
    t_pd = _median(lambda: pin_fit(q, qd, qdd, tau, False, None), 1)
    out["dynamic_1e5_s"] = t_d
    out["dynamic_pinocchio_1e5_s"] = t_pd
    out["dynamic_speedup"] = t_pd / t_d
    # as the pipeline fits a log: sample times given, so the robust std uses blocks of the
    # automatic (Andrews) length and the bias-reduced CR2 sandwich
    tt = np.arange(len(q)) * 0.005
    t_dr = _median(lambda: identify_torques(m, "dynamic", q, qd, qdd, tau, t=tt), 3)
    out["dynamic_1e5_robust_std_s"] = t_dr
    q, _, _ = states(1_000_000)
    tau = np.concatenate([m.gravity_torque(q[:2000])] * 500)
    z = np.zeros_like(q)
    holds = np.arange(len(q)) // 200  # 1 s holds at 200 Hz
    t_gr = _median(lambda: identify_torques(m, "gravity", q, z, z, tau, cluster=holds), 3)
    out["gravity_1e6_hold_clusters_s"] = t_gr
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
