"""Real people in seed 000's force-target protocol (section 4.2, Fig. 7).

The protocol is the simulated subjects' (:mod:`hydrohaptic.experiments.trials`): the same
targets (10 kN tension .. 15 kN compression), the same environments (the compliant plate
below the tool for compression, the grasped and anchored log for tension:
:func:`~hydrohaptic.experiments.trials._environment`), the same seeded random order per
repetition (:func:`~hydrohaptic.experiments.trials.trial_order`), the same records
(:class:`~hydrohaptic.experiments.trials.Trial`, with ``subject_kind="human"``), the same
statistics (:func:`~hydrohaptic.experiments.trials.summarise`) and the same figure
(:func:`~hydrohaptic.experiments.trials.fig7`). What a person adds, after seed 000's
procedure ("Once given a target force, the operator manoeuvred the endpoint into
position ... actuated the start trigger and then moved the endpoint up or down to apply
the desired force ... the stop trigger was actuated, at which point the actual applied
force was recorded ... the operator was informed after each trial how closely the desired
force was achieved"):

* a subject id and the consent line (:data:`CONSENT_LINE`), agreed before anything runs;
  nothing is written for a person who does not agree;
* the target shown before each trial, the start trigger, the stop trigger ("done"; at the
  time limit less 0.5 s the stop is taken for them, ``stop_reason="timeout"``, not
  ``judged``), the achieved force shown after each trial;
* a rest between blocks (one block per repetition of the targets).

The runner talks to a :class:`TrialStation`: the trials page of the live view
(:class:`hydrohaptic.view.trials.TrialHost`; ``hydrohaptic trials --human`` joins them),
or anything that shows the protocol's state, returns the person's commands and runs one
live trial.
"""

from __future__ import annotations

import json
import math
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from hydrohaptic.experiments.trials import (
    PAPER_TARGETS,
    Trial,
    _environment,
    fig7,
    summarise,
    trial_order,
)

#: What the person agrees to before the first trial (shown on the page, written to
#: trials.json and to every trial's log).
CONSENT_LINE = (
    "I agree to take part in this force-control study on a simulated machine. I know that "
    "I may stop at any time without giving a reason, and that only my subject id, the "
    "forces I apply and the logs of these trials are kept, under that id.")
#: A subject id: letters, digits, ``.``, ``_``, ``-``; 1 to 32 characters.
SUBJECT_ID = re.compile(r"[A-Za-z0-9._-]{1,32}")
#: The window of the oscillation measure (as the closed loop's ``window`` option), s.
WINDOW = 3.0


class ConsentRefusedError(RuntimeError):
    """The person did not agree (or no answer came): nothing is run or written."""


class SessionInterruptedError(RuntimeError):
    """The session was ended before its last trial (Ctrl-C, SIGTERM); ``result`` holds the
    finished trials (``complete: False``)."""

    def __init__(self, result: dict[str, Any]) -> None:
        super().__init__(f"the session ended after {len(result['trials'])} trial(s)")
        self.result = result


class TrialStation(Protocol):
    """What the runner needs of the page (see :class:`hydrohaptic.view.trials.TrialHost`)."""

    def show(self, stage: str, **fields: Any) -> None:
        """Show the protocol's state."""

    def wait(self, kinds: Sequence[str], timeout: float | None = None
             ) -> dict[str, Any] | None:
        """The person's next command of ``kinds``, or None after ``timeout`` s."""

    def run_trial(self, *, env: Any, q0: Sequence[float] | None, grasp: bool,
                  target_force: float, time_limit: float, log_path: str | Path | None,
                  seed: int = 0, metadata: dict[str, Any] | None = None) -> dict[str, Any]:
        """Run one trial live (``seed``: the plant's sensors); returns ``stop`` (``t``,
        ``f_true_C``, ``f_est_C``, ``reason``), ``trace_t``, ``trace_f_C``, ``events``."""


@dataclass(frozen=True)
class HumanProtocol:
    """Seed 000's protocol for a person.

    Attributes
    ----------
    machine, scheme : str
    targets : tuple of float
        N, compression positive (seed 000: -10 kN .. 15 kN).
    reps : int
        Repetitions (blocks) of the targets (seed 000: 3).
    seed : int
        Seeds the order (with the subject id and the scheme) and the plant's sensors.
    trial_time : float
        Time limit of one trial, s (wall clock).
    rest : float
        Rest between blocks, s.
    delay : float
        One-way link delay, s.
    """

    machine: str = "log-loader-215"
    scheme: str = "rate-stiffness"
    targets: tuple[float, ...] = PAPER_TARGETS
    reps: int = 3
    seed: int = 0
    trial_time: float = 30.0
    rest: float = 60.0
    delay: float = 0.0

    def validate(self) -> None:
        """Raise ValueError naming the first bad setting."""
        import hydrohaptic as hh
        from hydrohaptic.teleop import scheme_spec

        hh.load_machine(self.machine)
        scheme_spec(self.scheme)
        if not self.targets:
            raise ValueError("targets is empty")
        for t in self.targets:
            if not (math.isfinite(t) and t != 0.0 and -10e3 <= t <= 15e3):
                raise ValueError(f"targets must be non-zero and within -10 kN (tension) .. "
                                 f"15 kN (compression), got {t!r}")
        if not 1 <= self.reps <= 20:
            raise ValueError(f"reps must be in 1..20, got {self.reps!r}")
        if not (math.isfinite(self.trial_time) and 2.0 <= self.trial_time <= 600.0):
            raise ValueError(f"trial_time must be in [2, 600] s, got {self.trial_time!r}")
        if not (math.isfinite(self.rest) and 0.0 <= self.rest <= 3600.0):
            raise ValueError(f"rest must be in [0, 3600] s, got {self.rest!r}")
        if not (math.isfinite(self.delay) and 0.0 <= self.delay <= 1.0):
            raise ValueError(f"delay must be in [0, 1] s, got {self.delay!r}")


def check_subject_id(subject: str) -> str:
    """The subject id, checked: :data:`SUBJECT_ID`, and not a simulated subject's name
    (so that people and models stay apart in the statistics). Raises ValueError."""
    from hydrohaptic.operator import SUBJECTS

    if not isinstance(subject, str) or SUBJECT_ID.fullmatch(subject) is None:
        raise ValueError(f"subject id must be 1-32 letters, digits, '.', '_' or '-', got "
                         f"{subject!r:.40}")
    if subject in SUBJECTS:
        raise ValueError(f"subject id {subject!r} is a simulated subject's name; choose "
                         f"another")
    return subject


def oscillation_growth(t: Sequence[float], f: Sequence[float], window: float = WINDOW
                       ) -> float:
    """Peak-to-peak of ``f`` over the last ``window`` s divided by that of the window
    before (> 1: growing), the measure of the simulated trials'
    ``oscillation_growth``; NaN without two windows of samples."""
    ta = np.asarray(t, dtype=float)
    fa = np.asarray(f, dtype=float)
    if ta.size < 4:
        return math.nan
    last = ta > ta[-1] - window
    prev = (ta > ta[-1] - 2.0 * window) & ~last
    if not last.any() or not prev.any():
        return math.nan
    p_prev = float(np.ptp(fa[prev]))
    return float(np.ptp(fa[last])) / p_prev if p_prev > 0.0 else math.nan


def direction_text(target_N: float) -> str:
    """What the person is asked, in words (paper convention: compression positive)."""
    if target_N >= 0.0:
        return f"press down on the plate with {target_N / 1e3:.1f} kN"
    return f"pull the log up with {-target_N / 1e3:.1f} kN"


def run_human_subject(protocol: HumanProtocol, station: TrialStation, *,
                      subject: str | None = None, log_dir: str | Path | None = None,
                      consent_timeout: float | None = None,
                      sleep: Callable[[float], None] = time.sleep) -> dict[str, Any]:
    """One person's session: consent, then every trial of the protocol, with rests.

    Parameters
    ----------
    protocol : HumanProtocol
    station : TrialStation
    subject : str, optional
        The subject id offered on the consent screen (the person's answer is the id
        used; checked by :func:`check_subject_id`).
    log_dir : str or Path, optional
        One MCAP log per trial, named as the simulated trials'
        (``{machine}_{scheme}_{subject}_{order:03d}.mcap``).
    consent_timeout : float, optional
        s to wait for the consent answer (default: for ever).
    sleep : callable(s)
        The rest's wait (tests pass a fake).

    Returns
    -------
    dict
        ``subject``, ``subject_kind`` (``"human"``), ``consent`` (``line``, ``agreed``,
        ``time_utc``), ``protocol``, ``trials`` (the :class:`Trial` dicts, with
        ``stop_reason``) and ``complete`` (True).

    Raises
    ------
    ConsentRefusedError
        No agreement: nothing ran.
    SessionInterruptedError
        Ended (KeyboardInterrupt) before the last trial: its ``result`` has the finished
        trials and ``complete: False``.
    ValueError
        A bad protocol setting or subject id.
    """
    protocol.validate()
    if subject is not None:
        check_subject_id(subject)
    p = protocol
    station.show("consent", consent=CONSENT_LINE, subject=subject or "",
                 protocol=_protocol_json(p), trials=len(p.targets) * p.reps)
    while True:
        answer = station.wait(("consent",), timeout=consent_timeout)
        if answer is None or not answer.get("agree"):
            station.show("refused", message="no consent: nothing was run or kept")
            raise ConsentRefusedError("the subject did not agree to the consent line")
        try:
            sid = check_subject_id(str(answer.get("subject", "")))
        except ValueError as exc:
            station.show("consent", consent=CONSENT_LINE, subject="", error=str(exc),
                         protocol=_protocol_json(p), trials=len(p.targets) * p.reps)
            continue
        break
    consent = {"line": CONSENT_LINE, "agreed": True,
               "time_utc": datetime.now(UTC).isoformat(timespec="seconds")}
    from hydrohaptic.teleop import scheme_spec
    from hydrohaptic.teleop.registry import DEFAULTS

    # what the scheme conveys (seed 000: joystick stiffness); a display scheme shows the
    # estimate, the others hide every force readout during the trial
    cue = scheme_spec(p.scheme).perceived(DEFAULTS).channel
    blocks = trial_order(p.targets, p.reps, seed=p.seed, subject=sid, scheme=p.scheme)
    rows: list[dict[str, Any]] = []
    result = {"subject": sid, "subject_kind": "human", "consent": consent,
              "protocol": _protocol_json(p), "trials": rows, "complete": False}
    try:
        _run_blocks(p, station, sid, cue, blocks, rows, log_dir, sleep)
    except KeyboardInterrupt:
        station.show("ended", trials=len(rows),
                     message=f"the session was ended after {len(rows)} trial(s)")
        raise SessionInterruptedError(result) from None
    summary = summarise(rows)
    station.show("finished", subject=sid, trials=len(rows),
                 previous=_result_of(rows[-1]) if rows else None,
                 mean_error_N=_finite(summary.get("mean")), sd_N=_finite(summary.get("sd")))
    result["complete"] = True
    return result


def _result_of(row: dict[str, Any]) -> dict[str, Any]:
    """What the page is told after a trial."""
    return {k: row[k] for k in ("target_N", "achieved_N", "error_N", "stop_reason")}


def _run_blocks(p: HumanProtocol, station: TrialStation, sid: str, cue: str,
                blocks: list[list[float]], rows: list[dict[str, Any]],
                log_dir: str | Path | None, sleep: Callable[[float], None]) -> None:
    """Every block's trials, with the rests between; rows appended as they finish."""
    n_trials = sum(len(b) for b in blocks)
    order = 0
    previous: dict[str, Any] | None = None  # the last trial's result, shown until the next
    for rep, block in enumerate(blocks):
        if rep > 0 and p.rest > 0.0:
            station.show("rest", seconds=p.rest, block=rep + 1, blocks=len(blocks),
                         previous=previous)
            sleep(p.rest)
        for target in block:
            env, q0 = _environment(p.machine, target)
            common = {"target_N": float(target), "ask": direction_text(target),
                      "trial": order + 1, "trials": n_trials, "block": rep + 1,
                      "blocks": len(blocks), "subject": sid, "time_limit_s": p.trial_time,
                      "cue": cue, "show_force": cue == "display"}
            station.show("ready", **common, previous=previous)
            station.wait(("start",))
            station.show("trial", **common)
            log_path = None
            if log_dir is not None:
                log_path = str(Path(log_dir) / f"{p.machine}_{p.scheme}_{sid}_{order:03d}.mcap")
            m = station.run_trial(
                env=env, q0=None if q0 is None else [float(v) for v in q0],
                grasp=target < 0.0, target_force=-float(target), time_limit=p.trial_time,
                log_path=log_path, seed=p.seed * 1000 + order,
                metadata={"operator": "human", "subject": sid, "subject_kind": "human",
                          "target_N": float(target), "rep": rep, "order": order,
                          "consent": CONSENT_LINE})
            row = _row(p, sid, rep, order, float(target), m)
            rows.append(row)
            previous = _result_of(row)
            station.show("result", **common, previous=previous)
            order += 1


def _finite(v: Any) -> float | None:
    """A number for the page's JSON (NaN: None)."""
    return float(v) if isinstance(v, float | int) and math.isfinite(v) else None


def _protocol_json(p: HumanProtocol) -> dict[str, Any]:
    d = asdict(p)
    d["targets"] = list(p.targets)
    return d


def _row(p: HumanProtocol, sid: str, rep: int, order: int, target: float,
         m: dict[str, Any]) -> dict[str, Any]:
    """The trial's record, as the simulated trials' (N paper convention: F = -f_e[z])."""
    stop = m["stop"]
    achieved = -float(stop["f_true_C"][2])
    estimated = -float(stop["f_est_C"][2])
    t_tr = m.get("trace_t", [])
    f_tr = [f[2] for f in m.get("trace_f_C", [])]
    reason = str(stop.get("reason", "done"))
    return {**Trial(
        machine=p.machine, scheme=p.scheme, subject=sid, rep=rep, order=order,
        target_N=target, achieved_N=achieved, estimated_N=estimated,
        error_N=achieved - target, t_stop_s=float(stop["t"]), stopped=True,
        oscillation_growth=oscillation_growth(t_tr, f_tr), events=int(m.get("events", 0)),
        strategy="human", judged=reason == "done", moves=0, subject_kind="human",
    ).as_dict(), "stop_reason": reason}


def results_document(machine: str, scheme: str, rows: Sequence[dict[str, Any]],
                     subjects: dict[str, Any] | None = None) -> dict[str, Any]:
    """trials.json as ``hydrohaptic trials`` writes it (``machine``, ``schemes`` ->
    scheme -> ``summary`` and ``trials``), plus ``subjects`` (who, of which kind, the
    consent of each person)."""
    doc: dict[str, Any] = {"machine": machine, "schemes": {
        scheme: {"summary": summarise(rows), "trials": list(rows)}}}
    if subjects:
        doc["subjects"] = subjects
    return doc


def simulated_rows(path: str | Path, machine: str, scheme: str) -> list[dict[str, Any]]:
    """The trials of ``scheme`` on ``machine`` in a trials.json (of ``hydrohaptic trials``),
    to put beside a person's. Raises ValueError when it has none."""
    limit = 64 << 20  # bytes: a trials.json of 450 trials is ~0.2 MB
    try:
        with open(path, "rb") as fh:
            raw = fh.read(limit + 1)  # bounded: a device or a pipe (/dev/zero) never ends
        if len(raw) > limit:
            raise ValueError(f"more than {limit} bytes")
        doc = json.loads(raw.decode("utf-8"))
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: cannot read a trials.json ({exc})") from None
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: not a trials.json (a JSON object)")
    if doc.get("machine") != machine:
        raise ValueError(f"{path}: trials of machine {doc.get('machine')!r}, not {machine!r}")
    schemes = doc.get("schemes", {})
    block = schemes.get(scheme) if isinstance(schemes, dict) else None
    if not isinstance(block, dict) or not block.get("trials"):
        raise ValueError(f"{path}: no trials of scheme {scheme!r}")
    rows = block["trials"]
    if not isinstance(rows, list):
        raise ValueError(f"{path}: schemes.{scheme}.trials is not a list of trials")
    for k, r in enumerate(rows):
        _check_trial_row(r, f"{path}: schemes.{scheme}.trials[{k}]")
    return [{**r, "subject_kind": r.get("subject_kind", "simulated")} for r in rows]


def _check_trial_row(row: Any, where: str) -> None:
    """ValueError naming ``where`` and the field unless ``row`` holds every field of a
    :class:`~hydrohaptic.experiments.trials.Trial` without a default, of its type (the
    statistics and the figure of a person's session read them: a row without ``subject``
    failed only after the person's trials, and their results were not written)."""
    from dataclasses import MISSING, fields

    from hydrohaptic.experiments.trials import Trial

    if not isinstance(row, dict):
        raise ValueError(f"{where}: not a trial (a JSON object)")
    for f in fields(Trial):
        if f.default is not MISSING:
            continue
        if f.name not in row:
            raise ValueError(f"{where}: no field {f.name!r}")
        value = row[f.name]
        if f.name in ("machine", "scheme", "subject"):
            ok = isinstance(value, str)
        elif f.name == "stopped":
            ok = isinstance(value, bool)
        else:
            ok = isinstance(value, int | float) and not isinstance(value, bool)
        if not ok:
            raise ValueError(f"{where}.{f.name}: {value!r} is not of the type of a trial's "
                             f"{f.name}")


def write_results(out: str | Path, result: dict[str, Any], protocol: HumanProtocol,
                  alongside: Sequence[dict[str, Any]] = ()) -> dict[str, Any]:
    """Write ``out/trials.json`` and ``out/fig7_{scheme}.png`` of a person's session,
    with ``alongside`` (simulated trials of the same machine and scheme) in the same
    statistics and figure. Returns the document."""
    import matplotlib.pyplot as plt

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = [*alongside, *result["trials"]]
    subjects: dict[str, Any] = {s: {"subject_kind": "simulated"}
                                for s in sorted({r["subject"] for r in alongside})}
    subjects[result["subject"]] = {"subject_kind": "human", "consent": result["consent"],
                                   "protocol": result["protocol"],
                                   "complete": bool(result.get("complete", True))}
    doc = results_document(protocol.machine, protocol.scheme, rows, subjects)
    (out / "trials.json").write_text(json.dumps(doc, indent=2, default=float) + "\n",
                                     encoding="utf-8")
    fig = fig7(rows, f"{protocol.machine}, {protocol.scheme}: achieved vs target "
                     f"(people and models)")
    fig.savefig(out / f"fig7_{protocol.scheme}.png", dpi=100)
    plt.close(fig)
    return doc
