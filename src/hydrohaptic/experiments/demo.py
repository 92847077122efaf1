"""``hydrohaptic demo``: a short but real run of everything, written up as a report.

Sections (each computed in the run, each figure with a sentence saying what it shows):

1. the machines, checked live against pinocchio and MuJoCo;
2. the simulated machine: a valve step on the boom (lag, pressures);
3. seed 000's stability analysis: the bound on K_vel K_for with and without delay, and the
   1-D loop simulated on both sides of it;
4. a small sweep (schemes x gains x delays x subjects) on a local Dask cluster;
5. force-target trials (seed 000 Fig. 7 analogue) and the scheme comparison;
6. seed 001's torque compensation (its Fig. 7-8).

Outputs in ``out``: ``report.html`` (self-contained), ``summary.json`` and the MCAP logs
of the runs under ``logs/``.

How it runs (:func:`run_demo`): one local Dask cluster of ``workers`` processes for the
whole demo (its processes import the package and load the compiled kernels once). The
sweep's cells run on it first (seconds); then the torque compensation runs and the
force-target trials (one task per scheme and subject, the longest first) are queued on it while
this process computes the machines, the plant step and the stability analysis; the
figures are drawn here as the results arrive, and the sections go into the report in
their order.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

import hydrohaptic as hh
from hydrohaptic.experiments.demo_tasks import (
    TaskFeeder,
    TrialsJob,
    _timed,
    _trials_protocol,
    trials_compute,
)
from hydrohaptic.report import Report

Progress = Callable[[str, float], None]


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def section_machines(report: Report, summary: dict[str, Any], samples: int) -> None:
    """Machines, envelopes and the live model check."""
    from hydrohaptic.describe import machine_info
    from hydrohaptic.model_check import check_machine

    sec = report.section("Machines and their models")
    sec.paragraph(
        "Each bundled machine description is loaded, its kinematics and rigid-body dynamics "
        "are compared on random states with pinocchio (exported URDF) and MuJoCo (exported "
        "MJCF), and its working envelope is sampled.")
    rows = []
    out = []
    for name in hh.available_machines():
        m = hh.load_machine(name)
        info = machine_info(m)
        mc = check_machine(m, samples=samples, seed=0).as_dict()
        env = info["envelope_m"]
        rows.append([name, len(m.joint_names), f"{m.spec.operating_mass / 1000:.1f}",
                     env["max_reach"], env["max_depth"], mc["fk_vs_mujoco_m"],
                     mc["rnea_vs_pinocchio_rel"], mc["mass_matrix_vs_pinocchio_rel"],
                     mc["moment_arm_vs_fd"]])
        out.append({"name": name, "joints": list(m.joint_names), "envelope_m": env,
                    "model_check": mc})
    sec.table(["machine", "joints", "mass [t]", "reach [m]", "depth [m]",
               "tip vs MuJoCo [m]", "RNEA vs pinocchio [rel]", "M(q) vs CRBA [rel]",
               "moment arm vs FD [m/rad]"], rows,
              caption=f"largest disagreement over {samples} random states per machine")
    summary["machines"] = out


def section_plant(report: Report, summary: dict[str, Any], logs: Path) -> None:
    """A boom valve step on the excavator: velocity lag and chamber pressures."""
    from hydrohaptic.hydraulics import predicted_lag
    from hydrohaptic.sim import Plant
    from hydrohaptic.sim.working_pose import working_pose

    plt = _plt()
    m = hh.load_machine("excavator-20t")
    plant = Plant(m, env="none")
    q0 = working_pose(m)
    plant.reset(seed=0, q=q0)
    lift = m.lift_index  # the boom
    i = plant.valve_of_joint(lift)
    u = np.zeros(plant.n_valves)
    t: list[float] = []
    v: list[float] = []
    pa: list[float] = []
    pb: list[float] = []
    cmd: list[float] = []
    t_wall = time.perf_counter()
    for k in range(1500):
        if k == 200:
            u[i] = 0.15
        meas = plant.step(u)
        t.append(meas.t)
        v.append(float(plant.joint_velocity[lift]))
        pa.append(float(plant.hyd.S[i, 0]))
        pb.append(float(plant.hyd.S[i, 1]))
        cmd.append(float(u[i]))
    wall = time.perf_counter() - t_wall
    t_a, v_a = np.array(t), np.array(v)
    v_ss = float(v_a[(t_a > 0.7) & (t_a < 0.9)].mean())
    t63 = float(t_a[np.argmax(np.abs(v_a) >= 0.632 * abs(v_ss))] - 0.2)
    lag = predicted_lag(m, plant.hyd, i, q0)
    fig, ax = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    ax[0].plot(t_a, cmd, label="valve command u")
    ax[0].plot(t_a, v_a / max(abs(v_ss), 1e-9), label="boom rate / steady rate")
    ax[0].axvline(0.2 + t63, color="k", ls=":", label=f"63 % at +{t63:.3f} s")
    ax[0].set_ylabel("valve command u,\nboom rate / steady rate [-]")
    ax[0].legend(loc="lower right")
    ax[1].plot(t_a, np.array(pa) / 1e6, label="head (A) pressure")
    ax[1].plot(t_a, np.array(pb) / 1e6, label="rod (B) pressure")
    ax[1].set_xlabel("time [s]")
    ax[1].set_ylabel("chamber pressure [MPa]")
    ax[1].legend()
    sec = report.section("The simulated machine")
    sec.paragraph(
        "MuJoCo carries the multibody physics and contact; each cylinder is a proportional "
        "valve with a 0.22 s command delay and a 0.13 s spool, orifice flows, compressible "
        "chambers, relief valves and seal friction. Seed 000 reports that a hydraulic "
        "machine's joints answer a command with a lag of about 0.4 s.")
    sec.figure(fig, f"A boom valve step of 0.15 at t = 0.2 s: the boom reaches 63 % of its "
                    f"new rate {t63:.3f} s later (predicted {lag:.3f} s), while the chamber "
                    "pressures move to drive it.")
    summary["plant"] = {"boom_step_lag_s": t63, "predicted_lag_s": lag,
                        "boom_rate_rad_s": v_ss,
                        "sim_time_s": float(t_a[-1]), "wall_time_s": wall,
                        "real_time_factor": float(t_a[-1]) / wall if wall > 0 else math.nan}


def _stiffness_sentence(max_K_r: float | None) -> str:
    """What the 1-D deadband study found for stiffness feedback, from its bound (None:
    converged on the whole grid)."""
    from hydrohaptic.analysis.report import STIFFNESS_GRID

    top = float(np.max(STIFFNESS_GRID))
    scope = ("In this 1-D model (the closed-loop trials below count, for every scheme, the "
             "trials whose force swing grew on the 3-D machine), ")
    if max_K_r is None or max_K_r >= top:
        return (scope + "stiffness feedback converged into the deadband for every K_r on "
                f"the grid up to {top:g} N/m per N.")
    return (scope + f"stiffness feedback converged into the deadband up to K_r = "
            f"{max_K_r:g} N/m per N (the grid goes to {top:g}).")


def section_stability(report: Report, summary: dict[str, Any]) -> None:
    """The Routh bound of rate + direct force, delay, and the 1-D simulation around it."""
    from hydrohaptic.analysis.report import stability_report
    from hydrohaptic.onedim import OneDimParams, simulate

    plt = _plt()
    p0 = OneDimParams()
    no_delay = stability_report(p0, "rate-force")
    with_delay = stability_report(p0.with_(delay=0.4), "rate-force")
    stiff = stability_report(p0.with_(delay=0.4), "rate-stiffness")
    bound = float(with_delay["max_gain"])
    clip_N = 1e5  # the plot's force range; the unstable trace grows far past it
    fig, ax = plt.subplots(1, 2, figsize=(10.5, 3.8), sharey=False)
    felt = {}
    grow: dict[float, dict[str, Any]] = {}
    for frac, style in ((0.8, "-"), (1.2, "--")):
        K_for = frac * bound / p0.K_vel
        with np.errstate(all="ignore"):
            r = simulate(p0.with_(delay=0.4, K_for=K_for), "rate-force", duration=30.0,
                         x_des=0.005, decimate=10)
        f_end = float(np.mean(r.f_e[-50:]))
        felt[frac] = (f_end, K_for * f_end)
        f = np.asarray(r.f_e, dtype=float)
        finite = np.isfinite(f)
        over = np.flatnonzero(~finite | (np.abs(np.where(finite, f, 0.0)) > clip_N))
        grow[frac] = {"peak_abs_N": float(np.max(np.abs(f[finite]))) if finite.any()
                      else math.nan, "overflowed": bool(not finite.all()),
                      "t_clip_s": float(r.t[over[0]]) if over.size else None,
                      "duration_s": float(r.t[-1])}
        ax[0].plot(r.t, np.clip(f, -clip_N, clip_N) / 1e3, style,
                   label=f"K_vel K_for = {frac:.1f} x bound")
    for sign in (1.0, -1.0):
        ax[0].axhline(sign * clip_N / 1e3, color="grey", ls=":", lw=0.9,
                      label=f"plot clipped at ±{clip_N / 1e3:.0f} kN" if sign > 0 else None)
    ax[0].set_xlabel("time [s]")
    ax[0].set_ylabel("endpoint force [kN]")
    ax[0].set_title("rate control + direct force, 0.4 s delay", fontsize=10)
    ax[0].legend(fontsize=8, loc="lower left")
    with np.errstate(all="ignore"):
        r = simulate(p0.with_(delay=0.4), "rate-stiffness", duration=30.0, x_des=0.005,
                     decimate=10)
    lines = ax[1].plot(r.t, r.f_e / 1e3, color="C0", label="endpoint force (left axis)")
    ax[1].set_ylabel("endpoint force [kN]", color="C0")
    ax_x = ax[1].twinx()
    lines += ax_x.plot(r.t, r.x_m * 1e3, color="C1", label="handle position (right axis)")
    lines.append(ax_x.axhline(p0.x_db * 1e3, color="k", ls=":",
                              label="deadband edge (right axis)"))
    ax_x.set_ylabel("handle position [mm]", color="C1")
    ax[1].set_title("rate control + stiffness feedback, 0.4 s delay", fontsize=10)
    ax[1].set_xlabel("time [s]")
    ax[1].legend(handles=lines, fontsize=8, loc="upper right")
    x_end = float(np.mean(np.abs(r.x_m[-50:])))
    f_swing = float(np.ptp(r.f_e[-50:]))
    settled = bool(x_end <= 1.05 * p0.x_db and f_swing < 0.01 * max(abs(float(r.f_e[-1])), 1.0))
    f_end, f_felt = felt[0.8]
    g = grow[1.2]
    if g["t_clip_s"] is None:
        above = f"just above it reaches {g['peak_abs_N'] / 1e3:.1f} kN"
    else:
        unclipped = ("overflows the floating-point range" if g["overflowed"] else
                     f"reaches {g['peak_abs_N']:.1e} N by t = {g['duration_s']:.0f} s")
        above = (f"just above it grows until it leaves the plot's ±{clip_N / 1e3:.0f} kN "
                 f"range at t = {g['t_clip_s']:.1f} s (the flat tops are that clip, drawn "
                 f"dotted; unclipped, the force {unclipped})")
    right = ("stiffness feedback with a deadband settles, the handle at the deadband's edge "
             f"({x_end * 1e3:.2f} mm of {p0.x_db * 1e3:.1f} mm)" if settled else
             "stiffness feedback with a deadband has not settled after 30 s")
    f_spring = p0.K_c * 0.005
    sec = report.section("Stability of force feedback under rate control (seed 000 §3)")
    sec.paragraph(
        "The 1-D master/slave model of seed 000 with a passive hand, a heavy load "
        f"(m_l = {p0.m_l:.0f} kg, B_e = {p0.B_e:.0f} N s/m, K_e = {p0.K_e:.0f} N/m) and a "
        f"first-order machine lag of {p0.tau} s.")
    sec.table(["case", "bound on K_vel K_for [1/s]", "method"], [
        ["rate + direct force, no delay", no_delay["max_gain"] or math.inf,
         no_delay["method"]],
        ["rate + direct force, 0.4 s delay", bound, with_delay["method"]],
    ])
    sec.figure(fig, f"Direct force feedback with 0.4 s of delay settles at "
                    f"{felt[0.8][0] / 1e3:.1f} kN just below the bound and {above} (left), "
                    f"where {right} (right: force on the left axis, handle on the right).")
    sec.paragraph(
        f"At 0.8 x the delayed bound the {f_end / 1e3:.1f} kN endpoint force comes back to "
        f"the hand as {f_felt:.2f} N, beside the {f_spring:.1f} N of the handle's own spring "
        "at the 5 mm push: the largest stable direct-force gain makes the load a fraction "
        "of what the hand already feels, seed 000's finding that direct force feedback "
        "'tended to go unstable at any feedback gain that was large enough to be felt'. "
        + _stiffness_sentence(stiff["max_gain"]))
    summary["stability"] = {
        "rate_force_max_gain_no_delay": no_delay["max_gain"],
        "rate_force_max_gain_delay_0.4s": bound,
        "rate_stiffness_max_K_r_delay_0.4s": stiff["max_gain"],
        "endpoint_force_at_0.8_bound_N": f_end,
        "felt_force_at_0.8_bound_N": f_felt,
        "handle_spring_force_at_push_N": f_spring,
        "plot_clip_N": clip_N,
        "unstable_1.2_bound": grow[1.2],
        "stiffness_settled_1d": settled,
    }


def sweep_compute(out: Path, workers: int, scheduler: str | None = None
                  ) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Run the demo's sweep (a fresh ``out/sweep.csv``): on a local cluster of ``workers``,
    or on the running one at ``scheduler``. Returns
    :func:`~hydrohaptic.experiments.sweep.run_sweep`'s summary and the rows."""
    from hydrohaptic.experiments.sweep import grid, read_results, run_sweep

    cells = grid(["rate-force", "rate-stiffness"], [0.5, 1.0, 2.0, 4.0], [0.0, 0.2, 0.4],
                 ["novice", "expert"], duration=6.0)
    csv_path = out / "sweep.csv"
    if csv_path.exists():
        csv_path.unlink()
    res = run_sweep(cells, csv_path, n_workers=workers, scheduler=scheduler)
    return res, read_results(csv_path)


def section_sweep(report: Report, summary: dict[str, Any], out: Path, workers: int, *,
                  computed: tuple[dict[str, Any], list[dict[str, Any]]] | None = None) -> None:
    """A small sweep on a local Dask cluster and its heat maps (``computed``: the result of
    :func:`sweep_compute`, else it is run here)."""
    from hydrohaptic.experiments.sweep import heatmap_figures

    res, rows = computed if computed is not None else sweep_compute(out, workers)
    csv_path = out / "sweep.csv"
    sec = report.section("A sweep on Dask")
    sec.paragraph(f"{res['ran']} cells (schemes x gain multipliers x delays x subjects, 6 s "
                  f"each of the 1-D loop) ran on a local Dask cluster of {res['workers']} "
                  f"workers in {res['wall_s']:.1f} s; the table is {csv_path.name}.")
    no_final: dict[str, int] = {}
    for scheme, fig in heatmap_figures(rows):
        sub = [r for r in rows if r["scheme"] == scheme]
        spots = {(r["gain"], r["delay"]) for r in sub}
        nan = sum(1 for g, d in spots
                  if not any(r["stable"] and math.isfinite(r["f_final_N"]) for r in sub
                             if r["gain"] == g and r["delay"] == d))
        no_final[scheme] = nan
        grey = (f" {nan} of {len(spots)} gain-delay cells are grey and crossed: no subject's "
                "loop stayed stable there, so there is no final force to show." if nan else
                " Every cell has a final force.")
        sec.figure(fig, f"{scheme}: fraction of subjects whose loop stayed stable (left) and "
                        "the mean final endpoint force of those that did (right) over "
                        f"feedback gain and delay.{grey}")
    sim_s = float(sum(r["duration"] for r in rows))
    summary["sweep"] = {
        "cells": res["cells"], "workers": res["workers"], "wall_s": res["wall_s"],
        "no_final_force_cells": no_final,
        "sim_time_s": sim_s,
        "real_time_factor": sim_s / res["wall_s"] if res["wall_s"] > 0 else math.nan,
        "stable_fraction": {s: float(np.mean([r["stable"] for r in rows if r["scheme"] == s]))
                            for s in sorted({r["scheme"] for r in rows})},
    }


def _kN(values: list[float]) -> str:
    return ", ".join(f"{v / 1e3:g}" for v in values)


def _group_sentence(sizes: dict[str, str], comp_n: int, comp_subjects: list[str],
                    comp_targets: list[float], comp_reps: int, n_above: int,
                    subjects: list[str], targets: list[float], reps: int) -> str:
    """Why the rows of the scheme table hold the trials they hold."""
    protocol = (f"{comp_n} trials: subjects {', '.join(comp_subjects)} x targets "
                f"{_kN(comp_targets)} kN x {comp_reps} repetition(s)")
    reused = [s for s, how in sizes.items() if how == "above"]
    if not reused:
        return (f"Every row is the same {protocol} (rate-stiffness: its trials of that "
                "protocol among those of the section above).")
    return (f"Every row but {', '.join(reused)} is {protocol}, a shorter protocol than the "
            f"section above to keep the demo within minutes; {', '.join(reused)} reuses the "
            f"{n_above} trials of the section above (subjects {', '.join(subjects)} x targets "
            f"{_kN(targets)} kN x {reps} repetition(s)), which do not hold that protocol. A "
            "smaller group gives a less certain mean: compare the rows with that in mind.")


def _oscillation_sentence(table: list[list[Any]], converged_1d: bool | None) -> str:
    """The scheme table's last column in words (computed from the table itself);
    ``converged_1d``: stiffness feedback converged on the whole gain grid of the 1-D study
    (None: not run)."""
    grew = [(row[0], int(row[5]), int(row[1])) for row in table if int(row[5]) > 0]
    rule = ("A trial counts as a growing oscillation when the peak-to-peak endpoint force "
            "over its last window is more than 1.5 times that of the window before. ")
    if not grew:
        return rule + "No trial of any scheme grew so, stiffness feedback included."
    text = rule + "Trials that grew so: " + ", ".join(f"{name} {k} of {n}"
                                                       for name, k, n in grew) + "."
    if converged_1d and any(name.startswith("rate-stiffness") for name, _, _ in grew):
        text += (" Stiffness feedback, which converged for every gain on the grid in the 1-D "
                 "model of the stability section, did not settle in every closed-loop trial "
                 "on the 3-D machine.")
    return text


def section_trials(report: Report, summary: dict[str, Any], logs: Path, *, quick: bool,
                   workers: int, computed: dict[str, dict[str, Any]] | None = None) -> None:
    """Force-target trials with stiffness feedback, and the scheme comparison
    (``computed``: :meth:`TrialsJob.collect`'s result, else they are run here)."""
    from hydrohaptic.experiments.statistics import error_stats
    from hydrohaptic.experiments.trials import (
        COMPARISON_SCHEMES,
        PAPER_CI95,
        fig7,
        paper_comparison,
        summarise,
    )

    if computed is None:
        computed = trials_compute(logs, quick=quick, workers=workers)
    p = _trials_protocol(quick)
    subjects, targets, reps, machine = p["subjects"], p["targets"], p["reps"], p["machine"]
    rows = computed["rate-stiffness/trials"]["rows"]
    trial_wall = computed["rate-stiffness/trials"]["wall_s"]
    stiff = summarise(rows)
    sec = report.section("Force-target trials (seed 000 §4.2, Fig. 7)")
    sec.paragraph(
        f"Simulated subjects ({', '.join(subjects)}) apply target forces with the "
        f"{machine} in rate control, feeling only the joystick's stiffness (rate-stiffness, "
        "K_r = 0.1 N/m per N); each is told the achieved force after every trial and "
        f"corrects their belief. {len(rows)} trials, {reps} per target and subject; "
        "compression presses the bucket on a compliant plate, tension pulls a grasped log "
        "tethered to the ground (the same spring law).")
    sec.figure(fig7(rows, f"{machine}, rate-stiffness: achieved vs target"),
               "Achieved force (truth at the subject's stop) and the force estimated from "
               "pressures for every trial, sorted by target like seed 000's Fig. 7.")
    ci = stiff["ci95"]
    sec.table(["", "trials", "mean error [N]", "SD [N]", "95 % CI of the mean [N]",
               "estimate vs truth RMS [N]"], [
        ["simulation (pooled)", stiff["n"], stiff["mean"], stiff["sd"],
         f"{ci[0]:.0f} .. {ci[1]:.0f}", stiff["estimate_error_rms_N"]],
        ["seed 000, CAT 215 (Aug 1992)", "~160", "–", "–",
         f"{PAPER_CI95[0]:.0f} .. {PAPER_CI95[1]:.0f}", "1-2 kN (from pressures)"],
    ])
    # issue 17: say plainly whether seed 000's interval is reproduced, and why not
    sec.paragraph(paper_comparison(stiff, K_r=0.1))
    per = [[s, d["n"], d["mean"], d["sd"], f"{d['ci95'][0]:.0f} .. {d['ci95'][1]:.0f}"]
           for s, d in stiff["per_subject"].items()]
    sec.table(["subject", "trials", "mean error [N]", "SD [N]", "95 % CI [N]"], per)
    # comparison of schemes on a shorter protocol
    comp_targets, comp_subjects, comp_reps = (p["comp_targets"], p["comp_subjects"],
                                              p["comp_reps"])
    comp_n = len(comp_subjects) * len(comp_targets) * comp_reps
    # rate-stiffness: its trials of the same protocol among those above (no new runs)
    same = [x for x in rows if x["subject"] in comp_subjects and x["target_N"] in comp_targets
            and x["rep"] < comp_reps]
    table = []
    sizes: dict[str, str] = {}
    comp_trials = 0
    comp_wall = 0.0
    for label, scheme, opts in COMPARISON_SCHEMES:
        if label == "rate-stiffness":
            r = same if len(same) == comp_n else rows
            sizes[label] = "protocol" if len(same) == comp_n else "above"
        else:
            r = computed[label]["rows"]
            comp_wall = max(comp_wall, computed[label]["wall_s"])
            sizes[label] = "protocol"
            comp_trials += len(r)
        d = summarise(r)
        errs = [x["error_N"] for x in r]
        try:
            st = error_stats(errs).as_dict()
        except ValueError:
            st = {"mean": float("nan"), "sd": float("nan"), "ci95": [float("nan")] * 2}
        summary["schemes"][label] = {"machine": machine, "scheme": scheme, "options": opts,
                                     "trials": len(r), "mean_error_N": st["mean"],
                                     "sd_N": st["sd"], "ci95": st["ci95"],
                                     "unstable_trials": d["unstable"],
                                     "time_to_stop_median_s": d["time_to_stop_median_s"]}
        table.append([label, len(r), st["mean"], st["sd"], d["time_to_stop_median_s"],
                      d["unstable"]])
    sec2 = report.section("Schemes compared on the same protocol")
    sec2.paragraph("Each feedback scheme under rate control with the simulated subjects "
                   "(the trials of each row below): rate-none shows the force on a display "
                   "only; rate-force returns "
                   "the force itself, rate-force+passivity the same through a time-domain "
                   "passivity controller at the master port, rate-derivative its filtered "
                   "derivative.")
    sec2.paragraph(_group_sentence(sizes, comp_n, comp_subjects, comp_targets, comp_reps,
                                   len(rows), subjects, targets, reps))
    sec2.table(["scheme", "trials", "mean error [N]", "SD [N]", "median time to stop [s]",
                "trials with growing oscillation"], table)
    from hydrohaptic.analysis.report import STIFFNESS_GRID

    k_r = summary.get("stability", {}).get("rate_stiffness_max_K_r_delay_0.4s", math.nan)
    converged_1d = (None if "stability" not in summary else
                    k_r is None or k_r >= float(np.max(STIFFNESS_GRID)))
    sec2.paragraph(_oscillation_sentence(table, converged_1d))
    summary["trials"] = {"machine": machine, "scheme": "rate-stiffness", "rows": rows,
                         "summary": stiff, "paper_ci95": list(PAPER_CI95),
                         "sim_time_s": 10.0 * len(rows), "wall_time_s": trial_wall,
                         "real_time_factor": 10.0 * len(rows) / trial_wall,
                         "comparison_sim_time_s": 10.0 * comp_trials,
                         "comparison_wall_time_s": comp_wall,
                         "comparison_real_time_factor": (10.0 * comp_trials / comp_wall
                                                         if comp_trials else math.nan),
                         "worker_wall_time_s": {k: v["worker_wall_s"]
                                                for k, v in computed.items()},
                         "timing_note": "wall times from the submission of all trials "
                                        "together (they overlap on the workers); "
                                        "worker_wall_time_s: the tasks' own, summed"}


def compensation_args(logs: Path, quick: bool) -> tuple[tuple[Any, ...], dict[str, Any]]:
    """Arguments of the demo's :func:`~hydrohaptic.experiments.compensation.run_compensation`."""
    return (logs,), {"model": "gravity", "excite_s": 12.0 if quick else 30.0,
                     "press_s": 4.0 if quick else 6.0}


def section_compensation(report: Report, summary: dict[str, Any], logs: Path, *,
                         quick: bool, computed: dict[str, Any] | None = None) -> None:
    """Seed 001 Fig. 7-8: measured vs estimated joint torques, free and in contact
    (``computed``: run_compensation's result, else it is run here)."""
    from hydrohaptic.experiments.compensation import figures, run_compensation

    if computed is None:
        args, kwargs = compensation_args(logs, quick)
        computed = run_compensation(*args, **kwargs)
    res = computed
    sec = report.section("Hydraulic signal compensation (seed 001 Fig. 7-8)")
    rho = res["params"].get("params", {})
    sec.paragraph(
        "The gravity model of seed 001 (eq. 14, six parameters rho_G) is identified by least "
        "squares from the pressures of an exciting run in free air, then predicts the joint "
        "torques of that run and of a pressing run on the rigid block.")
    for fig, caption in figures(res):
        sec.figure(fig, caption)
    sec.table(["run", *(f"{j} RMS [N m]" for j in res["arm_joints"])], [
        ["free motion", *res["free"]["rms_N_m"]],
        ["pressing", *res["contact"]["rms_N_m"]],
    ], caption="measured minus estimated joint torque")
    sec.paragraph(f"Endpoint force from the torque residual against MuJoCo's contact force in "
                  f"steady contact: {res['endpoint_rms_N']:.0f} N RMS at a peak of "
                  f"{res['endpoint_peak_N'] / 1e3:.1f} kN (seed 000 reported 1-2 kN of error "
                  "on its machine).")
    summary["compensation"] = {"model": "gravity", "rho_G": rho,
                               "free_rms_N_m": res["free"]["rms_N_m"].tolist(),
                               "contact_rms_N_m": res["contact"]["rms_N_m"].tolist(),
                               "endpoint_rms_N": res["endpoint_rms_N"],
                               "endpoint_peak_N": res["endpoint_peak_N"]}


def _loadavg() -> list[float] | None:
    """The machine's load averages over 1, 5 and 15 min (/proc/loadavg), None if unknown."""
    import os

    try:
        return [float(x) for x in os.getloadavg()]
    except OSError:
        return None


def _performance(summary: dict[str, Any], sections: dict[str, dict[str, float]],
                 load0: list[float] | None, cpu0: float) -> dict[str, Any]:
    """Real-time factors (simulated s per wall-clock s) of the runs and the machine's load,
    for ``summary.json``: a slow run on a busy machine reads as that, not as a slow
    program."""
    import os

    def rtf(section: str, key: str = "real_time_factor") -> float | None:
        v = summary.get(section, {}).get(key)
        return None if v is None or not math.isfinite(v) else float(v)

    return {
        "load_average_1_5_15_min_start": load0,
        "load_average_1_5_15_min_end": _loadavg(),
        "cpu_count": os.cpu_count(),
        "cpu_s_this_process": time.process_time() - cpu0,
        "sections": sections,
        "real_time_factors": {
            "plant_boom_step": rtf("plant"),
            "sweep_1d_cells": rtf("sweep"),
            "force_target_trials": rtf("trials"),
            "scheme_comparison_trials": rtf("trials", "comparison_real_time_factor"),
        },
        "note": "real-time factor = simulated s / wall-clock s (the sweep and the trials "
                "over all their workers together); the load is /proc/loadavg",
    }


#: The demo's sections, in order (the names :func:`run_demo`'s ``only`` takes).
SECTIONS = ("machines", "simulated machine", "stability analysis", "sweep",
            "force-target trials", "torque compensation")


def run_demo(out: Path, *, quick: bool = False, workers: int = 2,
             progress: Progress | None = None,
             only: tuple[str, ...] | None = None) -> dict[str, Any]:
    """Run every section, write ``report.html`` and ``summary.json`` into ``out``.

    ``only``: run just these sections of :data:`SECTIONS` (a small, fast report for the
    tests; the page says which were left out). Returns the summary dict.
    """
    unknown = sorted(set(only or ()) - set(SECTIONS))
    if unknown:
        raise ValueError(f"unknown demo section(s) {unknown}; sections: {', '.join(SECTIONS)}")
    out.mkdir(parents=True, exist_ok=True)
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    report = Report("hydrohaptic demo: force feedback for heavy hydraulic machines")
    summary: dict[str, Any] = {"hydrohaptic": hh.__version__, "schemes": {}}
    t0, t0_unix = time.perf_counter(), time.time()
    cpu0 = time.process_time()
    load0 = _loadavg()
    timeline: list[dict[str, Any]] = []  # the cluster's tasks: which worker, when
    wanted = [name for name in SECTIONS if only is None or name in only]
    pooled = {"sweep", "force-target trials", "torque compensation"} & set(wanted)
    sections: dict[str, dict[str, Any]] = {}
    parts: dict[str, Report] = {name: Report(report.title) for name in wanted}
    done: list[str] = []

    def finished(name: str, w0: float, c0: float | None, **extra: Any) -> None:
        sections[name] = {"wall_s": time.perf_counter() - w0,
                          "ended_at_s": time.perf_counter() - t0, **extra}
        if c0 is not None:
            sections[name]["cpu_s_this_process"] = time.process_time() - c0
        done.append(name)
        if progress is not None:
            progress(f"{name} done", len(done) / (len(wanted) + 1))

    cluster = client = None
    warm = feeder = None
    try:
        if pooled:
            from dask.distributed import Client, LocalCluster

            from hydrohaptic.experiments.sweep import cluster_http

            if progress is not None:
                progress(f"starting {workers} worker process{'es' * (workers != 1)}", 0.0)
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   host="127.0.0.1", **cluster_http())
            client = Client(cluster)
        if client is not None and "force-target trials" in pooled:
            # a cold numba cache: the plant's kernels compiled here (a thread), the
            # controller's and the operator's on the workers, from now on, all at once
            # (a look at the cache indexes, nothing more, when they are there)
            from hydrohaptic.experiments.warm_start import WarmStart

            feeder = TaskFeeder(client, workers)
            warm = WarmStart(client, submit=feeder.submit)
        # on the cluster: first the sweep's cells (the workers import and load the kernels
        # on them)
        swept = None
        if "sweep" in pooled:
            w_sweep, c_sweep = time.perf_counter(), time.process_time()
            swept = sweep_compute(out, workers, cluster.scheduler_address)  # type: ignore[union-attr]
        # then the compensation runs and the trials' tasks (longest first), fed one per
        # free worker, before the sweep's figures are drawn here (the workers go on)
        w_pool = time.perf_counter()
        comp_future = None
        if feeder is None and client is not None:
            feeder = TaskFeeder(client, workers)
        if warm is not None:  # its tasks first (they are fed before these)
            warm.wait_submitted()
        if "torque compensation" in pooled:
            from hydrohaptic.experiments.compensation import run_compensation

            args, kwargs = compensation_args(logs, quick)
            comp_future = feeder.submit(  # type: ignore[union-attr]
                _timed, run_compensation, *args, pure=False, **kwargs)
        trials_job = (TrialsJob(feeder, logs, quick=quick)
                      if "force-target trials" in pooled else None)
        # here, meanwhile: the sweep's figures and the sections that run in this process
        if swept is not None:
            section_sweep(parts["sweep"], summary, out, workers, computed=swept)
            finished("sweep", w_sweep, c_sweep,
                     ran_in="cluster (cells), this process (figures)")
        local: list[tuple[str, Callable[[Report], None]]] = [
            ("machines", lambda r: section_machines(r, summary, 20 if quick else 50)),
            ("simulated machine", lambda r: section_plant(r, summary, logs)),
            ("stability analysis", lambda r: section_stability(r, summary)),
        ]
        for name, fn in local:
            if name in parts:
                w0, c0 = time.perf_counter(), time.process_time()
                fn(parts[name])
                finished(name, w0, c0, ran_in="this process")
        # the cluster's results, drawn here as they arrive: the compensation (queued
        # first, it ends first), then the trials; the report keeps the sections' order
        if comp_future is not None:
            comp = comp_future.result()
            timeline.append({"task": "torque compensation", "worker_pid": comp["pid"],
                             "start_s": comp["started_unix_s"] - t0_unix,
                             "end_s": comp["started_unix_s"] - t0_unix + comp["wall_s"],
                             "cpu_s": comp["cpu_s"]})
            c0 = time.process_time()
            section_compensation(parts["torque compensation"], summary, logs, quick=quick,
                                 computed=comp["result"])
            finished("torque compensation", w_pool, c0,
                     ran_in="cluster (runs), this process (figures)",
                     worker_wall_s=comp["wall_s"], worker_cpu_s=comp["cpu_s"])
        if trials_job is not None:
            computed = trials_job.collect()
            timeline.extend(
                {"task": f"{label} {t['subject']}", "trials": t["trials"],
                 "worker_pid": t["pid"], "start_s": t["started_unix_s"] - t0_unix,
                 "end_s": t["started_unix_s"] - t0_unix + t["wall_s"],
                 "cpu_s": t["cpu_s"]}
                for label, v in computed.items() for t in v["tasks"])
            c0 = time.process_time()
            section_trials(parts["force-target trials"], summary, logs, quick=quick,
                           workers=workers, computed=computed)
            finished("force-target trials", w_pool, c0,
                     ran_in="cluster (trials), this process (figures)",
                     worker_wall_s=sum(v["worker_wall_s"] for v in computed.values()))
        if warm is not None:
            w = warm.result()
            warmed = {g: ({"worker_pid": r["pid"], "start_s": r["started_unix_s"] - t0_unix,
                           "wall_s": r["wall_s"], "cpu_s": r["cpu_s"]} if "pid" in r else r)
                      for g, r in w["groups"].items()}
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    for name in wanted:
        report.sections.extend(parts[name].sections)
    if progress is not None:
        progress("report", 1.0)
    summary["wall_time_s"] = time.perf_counter() - t0
    summary["performance"] = _performance(summary, sections, load0, cpu0)
    if warm is not None:
        summary["performance"]["warm_start"] = {
            "cold_groups": w["cold_groups"], "groups": warmed,
            "note": "numba kernels compiled at the start of a run on a cold cache "
                    "(experiments.warm_start): group -> process, start (s from the demo's "
                    "start), wall and CPU time of its thread"}
    if timeline:
        summary["performance"]["cluster_tasks"] = sorted(timeline,
                                                         key=lambda t: t["start_s"])
    report.parameters = {"quick": quick, "workers": workers,
                         **({} if only is None else {
                             "sections run": [n for n in SECTIONS if n in only],
                             "sections left out": [n for n in SECTIONS if n not in only]}),
                         "wall_time_s": round(summary["wall_time_s"], 1)}
    report.write(out / "report.html")
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float) + "\n",
                                      encoding="utf-8")
    return summary
