"""Standard errors against the spread over re-runs (issue 5).

``runs`` re-runs of ``--input excite`` on the plant, each with its own seed (as
``hydrohaptic sim --seed``: transducer offsets and gains, encoder noise and the excitation's
Fourier coefficients; ``--fixed-trajectory`` keeps trajectory seed 1 for all, so only the
sensor noise changes); each run is identified with the models; the reported standard
errors (mean over runs) are compared with the standard deviation of the estimates over
the runs, per parameter.

Prints JSON: per model, per parameter, mean estimate, spread, mean reported ``std`` and
their ratio ``std / spread`` (1 = calibrated), plus the ratio's range over the parameters.
Usage: ``python bench/se_spread.py [--runs 20] [--duration 30] [--fixed-trajectory]
[--noise-draws 10] [--seed-base 100] [--save RUNS.npz]`` (``--noise-draws``: also the ratio
of ``noise_std``, the sensors' share; ``--seed-base``: the first run's noise seed; ``--save``:
every run's estimates and reported errors, for a second look without re-simulating).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

import hydrohaptic as hh
from hydrohaptic.estimation.endpoint import Actuators
from hydrohaptic.estimation.filters import zero_phase_derivatives
from hydrohaptic.estimation.pipeline import Samples, identify_samples, noise_std
from hydrohaptic.sim import Plant
from hydrohaptic.sim.inputs import make_input

MODELS = ("gravity", "dynamic", "dynamic+friction")


def simulate(machine: hh.Machine, seed: int, duration: float, traj_seed: int,
             log_rate: float = 200.0) -> Samples:
    """One excitation run with noise seed ``seed``, as the pipeline would load its log."""
    plant = Plant(machine, env="none")
    meas = plant.reset(seed=seed)
    drive = make_input("excite", plant, duration, traj_seed)
    every = max(1, int(round(1.0 / (log_rate * plant.dt))))
    t, q, ph, pr = [], [], [], []
    for k in range(int(round(duration / plant.dt))):
        meas = plant.step(drive(meas.t, meas))
        if k % every == 0:
            t.append(meas.t)
            q.append(meas.q.copy())
            ph.append(meas.p_head.copy())
            pr.append(meas.p_rod.copy())
    T, Q = np.array(t), np.array(q)
    dt = float(np.median(np.diff(T)))
    qd, qdd = zero_phase_derivatives(Q, dt, f_c=5.0)
    return Samples(machine, Actuators.from_machine(machine), T, Q, np.array(ph), np.array(pr),
                   qd, qdd, None, {"seed": seed})


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--fixed-trajectory", action="store_true")
    ap.add_argument("--noise-draws", type=int, default=0,
                    help="also compare std_noise (noise_std, this many draws) with the spread")
    ap.add_argument("--seed-base", type=int, default=100,
                    help="noise seed of the first run (run r has seed-base + r)")
    ap.add_argument("--save", default=None, help="write every run's estimates to this .npz")
    args = ap.parse_args()
    m = hh.load_machine("excavator-20t")
    est: dict[str, list[np.ndarray]] = {k: [] for k in MODELS}
    std: dict[str, list[np.ndarray]] = {k: [] for k in MODELS}
    std_noise: dict[str, list[np.ndarray]] = {k: [] for k in MODELS}
    names: dict[str, tuple[str, ...]] = {}
    info: dict[str, list[tuple[object, ...]]] = {k: [] for k in MODELS}
    for r in range(args.runs):
        seed = args.seed_base + r
        s = simulate(m, seed=seed, duration=args.duration,
                     traj_seed=1 if args.fixed_trajectory else seed)
        for model in MODELS:
            try:
                ident = identify_samples(s, model,
                                         v_moving=0.005 if "friction" in model else 0.0,
                                         qd_static=0.03, qdd_static=0.1)
            except ValueError:  # e.g. too few static samples for the gravity model
                continue
            est[model].append(ident.params)
            std[model].append(ident.std)
            if args.noise_draws:
                std_noise[model].append(noise_std(
                    s, model, draws=args.noise_draws, seed=seed,
                    v_moving=0.005 if "friction" in model else 0.0, qd_static=0.03,
                    qdd_static=0.1))
            names[model] = ident.names
            info[model].append((ident.extra.get("se_clusters"), ident.extra.get("se_block_s"),
                                ident.extra.get("static_samples")))
    out: dict[str, object] = {"machine": m.name, "runs": args.runs,
                              "duration_s": args.duration,
                              "fixed_trajectory": args.fixed_trajectory,
                              "seed_base": args.seed_base}
    if args.save:
        arrays: dict[str, np.ndarray] = {}
        for model in MODELS:
            if est[model]:
                key = model.replace("+", "_")
                arrays[f"{key}_params"] = np.array(est[model])
                arrays[f"{key}_std"] = np.array(std[model])
                arrays[f"{key}_names"] = np.array(names[model])
                if std_noise[model]:
                    arrays[f"{key}_std_noise"] = np.array(std_noise[model])
        np.savez(args.save, **arrays)  # type: ignore[arg-type]
    for model in MODELS:
        if not est[model]:
            continue
        E, S = np.array(est[model]), np.array(std[model])
        spread = E.std(axis=0, ddof=1)
        mean_std = S.mean(axis=0)
        ok = spread > 0
        ratio = np.where(ok, mean_std / np.where(ok, spread, 1.0), np.nan)
        out[model] = {
            "params": {n: {"mean": float(E[:, i].mean()), "spread": float(spread[i]),
                           "std": float(mean_std[i]), "ratio": float(ratio[i])}
                       for i, n in enumerate(names[model]) if ok[i]},
            "ratio_min": float(np.nanmin(ratio)), "ratio_max": float(np.nanmax(ratio)),
            "ratio_median": float(np.nanmedian(ratio)),
            "within_0.67_1.5": int(np.sum((ratio >= 1 / 1.5) & (ratio <= 1.5))),
            "n_params": int(np.sum(ok)),
            "runs_identified": len(est[model]),
        }
        if std_noise[model]:
            rn = np.where(ok, np.mean(std_noise[model], axis=0) / np.where(ok, spread, 1.0),
                          np.nan)
            out[model]["std_noise"] = {  # type: ignore[index]
                "ratio_min": float(np.nanmin(rn)), "ratio_max": float(np.nanmax(rn)),
                "ratio_median": float(np.nanmedian(rn)),
                "within_0.67_1.5": int(np.sum((rn >= 1 / 1.5) & (rn <= 1.5))),
                "outside": {n: float(rn[i]) for i, n in enumerate(names[model])
                            if ok[i] and not 1 / 1.5 <= rn[i] <= 1.5}}
        clusters = [c for c, _, _ in info[model] if c is not None]
        blocks = [b for _, b, _ in info[model] if b is not None]
        static = [n for _, _, n in info[model] if n is not None]
        if clusters:
            out[model]["se_clusters_mean"] = float(np.mean(clusters))  # type: ignore[index]
        if blocks:
            out[model]["se_block_s_mean"] = float(np.mean(blocks))  # type: ignore[index]
        if static:
            out[model]["static_samples_mean"] = float(np.mean(static))  # type: ignore[index]
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
