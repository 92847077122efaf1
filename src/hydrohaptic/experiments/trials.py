"""Force-target trials (seed 000 section 4.2, Fig. 7) and the scheme comparison.

Protocol, after Parker et al.: the operator is given a target force between 10 kN in
tension and 15 kN in compression; motion is restricted to the vertical axis; the operator
applies the force using only what the feedback conveys (joystick stiffness for
``rate-stiffness``, the handle force for ``rate-force``, a display for ``rate-none``...),
by move-and-wait (:data:`TRIALS_STRATEGY`), presses stop when they judge the force right
(or at the time-out, 0.5 s before the trial's end), and is told the achieved force after
each trial, which corrects their belief of the
cue-to-force relation (learning). Each target is repeated ``reps`` times by each subject.

Compression targets press the bucket down on the compliant plate of the ``wall``
environment (seed 000's 1-D environment); tension targets pull up on a log lying on the
ground, held by the grapple from the trial's start (``log`` environment, a log heavier
than the largest tension target). The achieved force is read from the truth channel at
the moment the operator stops, and the endpoint-force estimate (from pressures) at the
same moment is recorded beside it.

Sign convention of this module: the paper's, compression positive (Fig. 7: "Comp +'ve").
The closed loop's ``f_e`` (force of the machine on the environment, cabin frame) has
``F = -f_e[z]``.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hydrohaptic.experiments.statistics import error_stats

#: Seed 000's target range, N (paper convention, compression positive).
PAPER_TARGETS = (-10e3, -5e3, 5e3, 10e3, 15e3)
#: Seed 000's reported 95 % confidence interval of the force error, N.
PAPER_CI95 = (-410.0, 125.0)
#: Force-target strategy of the protocol's simulated subjects: move-and-wait (discrete
#: moves, each followed by a wait with the handle at rest and a judgement; see
#: :class:`hydrohaptic.operator.ForceTargetOperator`), chosen over the continuous law from
#: the measurements in docs/experiments.md (more trials stopped by judgement, as seed 000's
#: operators did; fewer growing oscillations).
TRIALS_STRATEGY = "move-and-wait"


def comparison_schemes(*, load: bool = True) -> tuple[tuple[str, str, dict[str, Any]], ...]:
    """Schemes of the comparison: (label, scheme name, scheme options), every registered
    scheme's :attr:`~hydrohaptic.teleop.SchemeSpec.comparison` entries in registration
    order (the passivity variant of ``rate-force`` wraps direct force feedback in the
    time-domain passivity controller). ``load``: load the schemes' entry points first."""
    from hydrohaptic.teleop import schemes

    return tuple((label, s.name, dict(opts)) for s in schemes(load=load)
                 for label, opts in s.comparison)


#: :func:`comparison_schemes` of the schemes registered at import (the built-in ones).
COMPARISON_SCHEMES: tuple[tuple[str, str, dict[str, Any]], ...] = comparison_schemes(load=False)


@dataclass(frozen=True)
class Trial:
    """One trial's outcome (N, paper convention; s)."""

    machine: str
    scheme: str
    subject: str
    rep: int
    order: int
    target_N: float
    achieved_N: float
    estimated_N: float
    error_N: float
    t_stop_s: float
    stopped: bool
    oscillation_growth: float
    events: int
    strategy: str = "continuous"
    judged: bool = False
    moves: int = 0
    subject_kind: str = "simulated"
    """``simulated`` (a model of :mod:`hydrohaptic.operator`) or ``human`` (a person at the
    handle, :mod:`hydrohaptic.experiments.human_trials`)."""

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return asdict(self)


def _tool_at_height(machine: Any, q0: Any, height: float, tol: float = 1e-5) -> Any:
    """``q0`` moved by least-squares steps of the planar joints so that the tool point is
    at ``height`` (m) with its horizontal reach unchanged; joint limits respected."""
    import numpy as np

    q = np.array(q0, dtype=float)
    target = np.array([float(machine.forward_kinematics(q)[0]), height])
    idx = list(machine.planar_index or range(1, machine.n))
    for _ in range(20):
        p = machine.forward_kinematics(q)
        err = target - np.array([p[0], p[2]])
        if float(np.max(np.abs(err))) < tol:
            break
        J = np.asarray(machine.jacobian(q))[[0, 2]][:, idx]
        q[idx] += np.linalg.lstsq(J, err, rcond=None)[0]
        q = np.clip(q, machine.lower, machine.upper)
    p = machine.forward_kinematics(q)
    miss = float(np.max(np.abs(target - np.array([p[0], p[2]]))))
    if miss > tol:
        raise ValueError(f"{machine.name}: tool cannot reach height {height} m at reach "
                         f"{target[0]:.3f} m (off by {miss:.4f} m)")
    return q


def _environment(machine_name: str, target_N: float) -> tuple[Any, Any]:
    """(EnvironmentSpec, q0) for a target: compliant plate below the tool (compression) or
    a grasped log tethered to the ground by the plate's spring law (tension)."""
    import hydrohaptic as hh
    from hydrohaptic.sim.environments import ANCHOR_GAP, GRASP_CLEARANCE, EnvironmentSpec
    from hydrohaptic.sim.working_pose import working_pose

    machine = hh.load_machine(machine_name)
    if target_N >= 0.0:
        return EnvironmentSpec(name="wall"), None
    radius = 0.3
    grasp_height = 2 * radius + GRASP_CLEARANCE + ANCHOR_GAP
    q0 = working_pose(machine, height=grasp_height)
    # working_pose's grid leaves the tool a few cm off its height; the log lies on the
    # ground, so the tool must be exactly at its grasp point (else closing the grapple
    # lifts the arm against its oil columns and starts the trial at tens of kN)
    q0 = _tool_at_height(machine, q0, grasp_height)
    x = float(machine.forward_kinematics(q0)[0])
    log_mass = 1.5 * (abs(min(PAPER_TARGETS)) / 9.80665)
    return EnvironmentSpec(name="log", x=x, log_mass=log_mass, log_radius=radius,
                           log_anchored=True), q0


def trial_order(targets: Sequence[float], reps: int, *, seed: int, subject: str,
                scheme: str) -> list[list[float]]:
    """The protocol's order: per repetition (a block), the targets in a random order seeded
    by ``seed``, ``subject`` and ``scheme`` (N, as given).

    >>> trial_order([1.0, 2.0, 3.0], 2, seed=0, subject="s", scheme="x") == trial_order(
    ...     [1.0, 2.0, 3.0], 2, seed=0, subject="s", scheme="x")
    True
    """
    rng = random.Random(f"{seed}:{subject}:{scheme}")
    blocks = []
    for _ in range(reps):
        seq = list(targets)
        rng.shuffle(seq)
        blocks.append(seq)
    return blocks


def run_subject(
    machine_name: str,
    scheme: str,
    subject: str,
    targets: Sequence[float],
    reps: int,
    *,
    delay: float = 0.0,
    seed: int = 0,
    trial_time: float = 10.0,
    log_dir: str | None = None,
    options: dict[str, Any] | None = None,
    strategy: str | None = TRIALS_STRATEGY,
    setup: Callable[[Any], None] | None = None,
    measure: Callable[[Any], dict[str, Any]] | None = None,
    on_trial: Callable[[], None] | None = None,
) -> list[dict[str, Any]]:
    """All trials of one subject, in a seeded random order per repetition; the operator's
    learned cue-to-force belief (and, for move-and-wait, the believed force rate of a move)
    carries from trial to trial. ``strategy`` sets the force-target strategy
    (:data:`hydrohaptic.operator.STRATEGIES`; None: the subject's own, ``"auto"``
    for every named subject); position schemes always use the continuous law (move-and-wait
    needs a rate scheme, where a centred handle stops the machine).

    ``setup(loop)`` is called with each trial's :class:`~hydrohaptic.closedloop.ClosedLoop`
    after the operator is configured (strategy, time-out, carried beliefs) and before it
    runs: ablations change the operator, hand or feedback there. ``measure(loop)`` after
    the run returns extra fields for the trial's dict (diagnostics). Both must be
    picklable to run on Dask workers. ``on_trial()`` is called after each trial (progress).

    Returns a list of :class:`Trial` dicts (so that it can run on a Dask worker).
    """
    import hydrohaptic as hh
    from hydrohaptic.closedloop import ClosedLoop
    from hydrohaptic.operator import ForceTargetOperator

    machine = hh.load_machine(machine_name)
    blocks = trial_order(targets, reps, seed=seed, subject=subject, scheme=scheme)
    belief: float | None = None
    move_belief: float | None = None
    dead_belief: list[float] | None = None
    out: list[dict[str, Any]] = []
    order = 0
    for rep in range(reps):
        for target in blocks[rep]:
            env, q0 = _environment(machine_name, target)
            opts = dict(options or {})
            if q0 is not None:
                opts["q0"] = [float(v) for v in q0]
            loop = ClosedLoop(machine, scheme=scheme, operator="force-target", env=env,
                              delay=delay, seed=seed * 1000 + order, subject=subject,
                              target_force=-float(target), **opts)
            if target < 0.0 and not loop.plant.grasp():
                raise RuntimeError("the grapple could not reach the log for a tension trial")
            op = loop.op
            if not isinstance(op, ForceTargetOperator):
                raise TypeError(f"a force-target trial needs a ForceTargetOperator, got "
                                f"{type(op).__name__}")
            if strategy is not None and not (op.integrate and strategy == "move-and-wait"):
                # a position scheme's subject keeps the continuous (integral) law: centring
                # the handle there would undo the move
                op.strategy = strategy
            op.timeout = trial_time - 0.5
            if belief is not None:
                op.gain_belief = belief
            if move_belief is not None:
                op.move_rate_belief = move_belief
            if dead_belief is not None:
                op.dead_time_belief = list(dead_belief)
            if setup is not None:
                setup(loop)
            log_path = None
            if log_dir is not None:
                log_path = str(Path(log_dir) / f"{machine_name}_{scheme}_{subject}_{order:03d}"
                                                 ".mcap")
            loop.run(trial_time, log_path=log_path)
            summ = loop.summary()
            task = summ["task"]
            achieved_fe = task.get("achieved_force_N", math.nan)
            est_fe = task.get("estimated_force_N", math.nan)
            n_moves = len(op.moves)
            judged = op.stop_reason == "judged"
            if math.isfinite(achieved_fe):
                op.end_trial(achieved_fe)
                belief = op.gain_belief
                move_belief = op.move_rate_belief
                dead_belief = list(op.dead_time_belief)
            achieved = -float(achieved_fe)
            extra = measure(loop) if measure is not None else {}
            out.append({**Trial(
                machine=machine_name, scheme=scheme, subject=subject, rep=rep, order=order,
                target_N=float(target), achieved_N=achieved, estimated_N=-float(est_fe),
                error_N=achieved - float(target),
                t_stop_s=float(task.get("t_stop_s") or math.nan),
                stopped=bool(task.get("done")),
                oscillation_growth=float(summ.get("force_oscillation", {}).get("growth",
                                                                               math.nan)),
                events=int(sum(summ.get("events", {}).values())),
                strategy=op.strategy, judged=judged, moves=n_moves,
            ).as_dict(), "stop_reason": op.stop_reason, **extra})
            order += 1
            if on_trial is not None:
                on_trial()
    return out


def check_trials(machine_name: str, scheme: str, subjects: Sequence[str],
                 targets: Sequence[float], reps: int, *, delay: float = 0.0,
                 trial_time: float = 10.0, strategy: str | None = TRIALS_STRATEGY) -> None:
    """Refuse what :func:`run_trials` cannot run, before anything is run or written.

    Raises
    ------
    ValueError
        Unknown machine, scheme, subject or strategy; no subject or no target; targets
        outside seed 000's range; reps < 1; a delay not finite, negative or longer than a
        trial (its feedback would never arrive within the trial).
    """
    import hydrohaptic as hh
    from hydrohaptic.operator import STRATEGIES, SUBJECTS
    from hydrohaptic.teleop import scheme_spec

    hh.load_machine(machine_name)
    scheme_spec(scheme)  # a registered scheme, else ValueError naming the known ones
    if not subjects:
        raise ValueError("no subject given")
    for s in subjects:
        if s not in SUBJECTS:
            raise ValueError(f"unknown subject {s!r}; known: {', '.join(SUBJECTS)}")
    if not targets:
        raise ValueError("no target given")
    for t in targets:
        if not (math.isfinite(t) and t != 0.0 and -10e3 <= t <= 15e3):
            raise ValueError(f"targets must be non-zero and within -10 kN (tension) .. 15 kN "
                             f"(compression), got {t!r}")
    if reps < 1:
        raise ValueError(f"reps must be >= 1, got {reps}")
    if not (math.isfinite(delay) and 0.0 <= delay <= trial_time):
        raise ValueError(f"delay must be finite, >= 0 s and at most the trial time "
                         f"({trial_time:g} s), got {delay!r}")
    if strategy is not None and strategy not in STRATEGIES:
        raise ValueError(f"strategy must be one of {', '.join(map(repr, STRATEGIES))} or "
                         f"None, got {strategy!r}")


def run_trials(
    machine_name: str,
    scheme: str,
    subjects: Sequence[str],
    targets: Sequence[float] = PAPER_TARGETS,
    reps: int = 3,
    *,
    delay: float = 0.0,
    seed: int = 0,
    trial_time: float = 10.0,
    log_dir: str | Path | None = None,
    workers: int = 1,
    options: dict[str, Any] | None = None,
    progress: Callable[[int, int], None] | None = None,
    strategy: str | None = TRIALS_STRATEGY,
    setup: Callable[[Any], None] | None = None,
    measure: Callable[[Any], dict[str, Any]] | None = None,
) -> list[dict[str, Any]]:
    """Every subject's trials; subjects run in parallel on a local Dask cluster when
    ``workers`` > 1 (each subject's trials stay sequential: the subject learns).
    ``strategy``, ``setup`` and ``measure`` as in :func:`run_subject`. ``progress(done,
    total)`` counts trials: after each trial when the subjects run here, after each
    subject (all its trials) on the cluster.

    Raises
    ------
    ValueError
        What :func:`check_trials` refuses.
    """
    check_trials(machine_name, scheme, subjects, targets, reps, delay=delay,
                 trial_time=trial_time, strategy=strategy)
    ld = None if log_dir is None else str(log_dir)
    args = [(machine_name, scheme, s, list(targets), reps) for s in subjects]
    kw = {"delay": delay, "seed": seed, "trial_time": trial_time, "log_dir": ld,
          "options": options, "strategy": strategy, "setup": setup, "measure": measure}
    rows: list[dict[str, Any]] = []
    per_subject = len(targets) * reps
    total = per_subject * len(subjects)
    if workers <= 1 or len(subjects) == 1:
        done = [0]

        def one_trial() -> None:
            done[0] += 1
            if progress is not None:
                progress(done[0], total)

        for a in args:
            rows.extend(run_subject(*a, **kw, on_trial=one_trial))  # type: ignore[arg-type]
        return rows
    from dask.distributed import Client, LocalCluster, as_completed

    from hydrohaptic.experiments.sweep import cluster_http

    with LocalCluster(n_workers=min(workers, len(subjects)), threads_per_worker=1,
                      processes=True, host="127.0.0.1", **cluster_http()) as cluster, \
            Client(cluster) as client:
        futs = [client.submit(run_subject, *a, pure=False, **kw) for a in args]
        for k, f in enumerate(as_completed(futs), start=1):
            rows.extend(f.result())
            if progress is not None:
                progress(k * per_subject, total)
    rows.sort(key=lambda r: (r["subject"], r["order"]))
    return rows


def summarise(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Pooled, per-subject and per-direction (compression, tension) error statistics
    (truth and estimate), stops (``stopped``: all stops; ``judged``: those by the
    subject's judgement that the force is right, not the time-out or a move-and-wait
    subject back at its start, ``at_start``), instability."""
    def block(sub: Sequence[dict[str, Any]]) -> dict[str, Any]:
        errs = [r["error_N"] for r in sub]
        est_err = [r["estimated_N"] - r["achieved_N"] for r in sub]
        d: dict[str, Any] = {"trials": len(sub),
                             "stopped": sum(bool(r["stopped"]) for r in sub),
                             "judged": sum(bool(r.get("judged")) for r in sub),
                             "unstable": sum(r["oscillation_growth"] > 1.5 for r in sub
                                             if math.isfinite(r["oscillation_growth"]))}
        try:
            d.update(error_stats(errs).as_dict())
        except ValueError:
            d.update({"n": 0, "mean": math.nan, "sd": math.nan, "ci95": [math.nan] * 2})
        finite_est = [e for e in est_err if math.isfinite(e)]
        d["estimate_error_rms_N"] = (float(np.sqrt(np.mean(np.square(finite_est))))
                                     if finite_est else math.nan)
        stops = [r["t_stop_s"] for r in sub if math.isfinite(r["t_stop_s"])]
        d["time_to_stop_median_s"] = float(np.median(stops)) if stops else math.nan
        return d

    out = block(rows)
    out["per_subject"] = {s: block([r for r in rows if r["subject"] == s])
                          for s in sorted({r["subject"] for r in rows})}
    out["per_direction"] = {k: block(sub) for k, sub in (
        ("compression", [r for r in rows if r["target_N"] > 0.0]),
        ("tension", [r for r in rows if r["target_N"] < 0.0])) if sub}
    # people and models side by side (rows written before the field: simulated)
    kinds = sorted({r.get("subject_kind", "simulated") for r in rows})
    out["per_kind"] = {k: block([r for r in rows
                                 if r.get("subject_kind", "simulated") == k]) for k in kinds}
    return out


def paper_comparison(summary: dict[str, Any], *, K_r: float = 0.1, K_nom: float = 300.0,
                     x_max: float = 4.0e-3, x_db: float = 5.0e-4) -> str:
    """A plain statement of whether seed 000's interval is reproduced, and why not.

    ``summary`` is :func:`summarise`'s result for the stiffness protocol. "Reproduced"
    means: the simulation's 95 % interval of the mean error overlaps seed 000's
    (:data:`PAPER_CI95`) and its mean is within 1 kN of zero. The reasons given where it is
    not are the ones measured in docs/experiments.md ("Where the Fig. 7 error comes from",
    ``bench/fig7_diagnosis.py``), with this run's compression and tension means and its
    subjects' hands (the force cap of the stiffened handle, from ``K_r``, ``K_nom``, the
    subject's largest intended excursion ``x_max`` and the deadband ``x_db``, m).
    """
    from hydrohaptic.operator import SUBJECTS
    lo, hi = summary["ci95"]
    mean, n = summary["mean"], summary["n"]
    overlap = lo <= PAPER_CI95[1] and hi >= PAPER_CI95[0]
    ok = overlap and abs(mean) <= 1e3
    head = (f"Seed 000's 95 % interval of the mean error ({PAPER_CI95[0]:.0f} … "
            f"{PAPER_CI95[1]:.0f} N, ~160 trials) is {'' if ok else 'not '}reproduced: "
            f"this run's is {lo:.0f} … {hi:.0f} N over {n} trials (mean {mean:.0f} N, SD "
            f"{summary['sd']:.0f} N, {summary['judged']} of {summary['trials']} stopped by "
            "the subject's judgement).")
    if ok:
        return head
    d = summary.get("per_direction", {})
    parts = []
    caps = ", ".join(
        f"{name} {(SUBJECTS[name].hand.K_h * (x_max / x_db - 1.0) - K_nom) / K_r / 1e3:.1f} kN"
        for name in summary.get("per_subject", {}) if name in SUBJECTS)
    if "compression" in d:
        parts.append(f"compression trials end low (mean {d['compression']['mean']:.0f} N): "
                     f"a passive hand whose intent is limited to {x_max * 1e3:g} mm cannot "
                     f"hold the stiffening handle out of the {x_db * 1e3:g} mm deadband above "
                     f"F = (K_h (x_max / x_db - 1) - K_nom) / K_r ({caps} at K_r = {K_r:g}), "
                     "and subjects stop within one stiffness JND")
    if "tension" in d:
        parts.append(f"tension trials overshoot (mean {d['tension']['mean']:.0f} N): the "
                     "first move, sized with a 5 kN/s prior, meets up to 45 kN/s on the "
                     "tethered log, and above the same force the handle cannot leave the "
                     "deadband to come back")
    f10 = 1.05 * 0.23 * (10e3 + K_nom / K_r)
    parts.append(f"one stiffness judgement at Jones & Hunter's 23 % Weber fraction scatters "
                 f"by ±{f10 / 1e3:.1f} kN (1 SD) at 10 kN with K_nom = {K_nom:.0f} N/m; an "
                 "ideal perceiver of the true force with the same strategy does no better "
                 "(docs/experiments.md)")
    return head + " Why not: " + "; ".join(parts) + "."


def fig7(rows: Sequence[dict[str, Any]], title: str) -> Any:
    """Seed 000 Fig. 7 analogue: achieved and target force of every trial, sorted by
    target (compression positive)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    srt = sorted(rows, key=lambda r: (r["target_N"], r["subject"], r["order"]))
    k = np.arange(len(srt))
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(k, [r["target_N"] / 1e3 for r in srt], "k-", lw=1, label="target")
    for subj, marker in zip(sorted({r["subject"] for r in srt}), "o^sDv", strict=False):
        idx = [i for i, r in enumerate(srt) if r["subject"] == subj]
        human = srt[idx[0]].get("subject_kind") == "human"
        ax.plot(idx, [srt[i]["achieved_N"] / 1e3 for i in idx], marker, ms=5, ls="none",
                mfc="none" if human else None,
                label=f"{subj}{' (person)' if human else ''}: achieved")
    ax.plot(k, [r["estimated_N"] / 1e3 for r in srt], "+", color="0.5", ms=6, ls="none",
            label="estimate from pressures")
    ax.set_xlabel("trial, sorted by target [count]")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # trials are whole numbers
    ax.set_ylabel("force [kN] (compression +)")
    ax.set_title(title)
    ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    return fig
