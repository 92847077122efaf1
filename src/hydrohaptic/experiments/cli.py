"""``hydrohaptic sweep`` (and the other experiment commands)."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

from hydrohaptic.cliutil import (
    PlainProgress,
    check_duration,
    check_out_folder,
    check_workers,
    remove_empty_folder,
    split_floats,
    split_list,
)
from hydrohaptic.cliutil import fail as _fail

err = Console(stderr=True, soft_wrap=True)

#: What the scheme options say of the NAME+passivity names.
_PASSIVITY_HELP = "each also as NAME+passivity (the time-domain passivity controller)"


def _floats(text: str, name: str) -> list[float]:
    """The numbers of a comma-separated option; one error line for an empty list, an
    empty item (``1,,2``) or an item that is not a number."""
    try:
        return split_floats(text, name)
    except ValueError as exc:
        _fail(str(exc))


def _names(text: str, name: str) -> list[str]:
    """The names of a comma-separated option (``--schemes``, ``--subjects``); one error
    line for an empty list or an empty item."""
    try:
        return split_list(text, name)
    except ValueError as exc:
        _fail(str(exc))


def _check_scheduler(address: str) -> None:
    """One error line for a Dask scheduler address without a port or of an unknown form
    (before Dask's own traceback)."""
    from distributed.comm import parse_address
    from distributed.comm.addressing import parse_host_port

    try:
        protocol, location = parse_address(address)
        if protocol in ("tcp", "tls"):
            parse_host_port(location)
    except ValueError as exc:
        _fail(f"--scheduler {address!r}: {exc} (give HOST:PORT or tcp://HOST:PORT)")


def sweep(
    out: Annotated[Path, typer.Option(help="Folder for sweep.csv and the heat maps.")] = Path(
        "sweep-out"),
    schemes: Annotated[str, typer.Option(
        help=f"Comma-separated schemes with a 1-D law, {_PASSIVITY_HELP}.")] = (
        "rate-force,rate-derivative,rate-stiffness,position-force"),
    gains: Annotated[str, typer.Option(help="Feedback-gain multipliers.")] = "0.25,0.5,1,2,4",
    delays: Annotated[str, typer.Option(help="Machine transport delays, s.")] = "0,0.1,0.2,0.4",
    subjects: Annotated[str, typer.Option(help="Simulated subjects.")] = "novice,trained,expert",
    duration: Annotated[float, typer.Option(
        help="Simulated time per cell, s (at most 86400: a day).")] = 10.0,
    scheduler: Annotated[str | None, typer.Option(
        help="Address of a running Dask scheduler (default: a local cluster).")] = None,
    workers: Annotated[int | None, typer.Option(
        help="Workers of the local cluster (default: one per core).")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print a JSON summary.")] = False,
) -> None:
    """Sweep schemes x gains x delays x subjects on Dask; resumable (done cells skipped)."""
    from hydrohaptic.experiments.sweep import grid, heatmaps, read_results, run_sweep

    try:
        check_duration(duration)
        cells = grid(_names(schemes, "--schemes"), _floats(gains, "--gains"),
                     _floats(delays, "--delays"), _names(subjects, "--subjects"), duration)
        if workers is not None:
            if scheduler is not None:
                raise ValueError(f"--workers {workers} is for the local cluster; the workers "
                                 f"of --scheduler {scheduler} are that scheduler's")
            check_workers(workers)
        existed = check_out_folder(out)
    except ValueError as exc:
        _fail(str(exc))
    if scheduler is not None:
        _check_scheduler(scheduler)
    csv_path = out / "sweep.csv"
    try:
        read_results(csv_path)  # a resumed sweep's file: readable before a cluster starts
    except ValueError as exc:
        _fail(f"--out {out}: {exc}")
    out.mkdir(parents=True, exist_ok=True)
    progress = Progress(TextColumn("[bold]sweep"), BarColumn(), MofNCompleteColumn(),
                        TimeRemainingColumn(), console=err,
                        disable=as_json or not err.is_terminal)
    plain = PlainProgress("sweep", len(cells), "cells",
                          enabled=not as_json and not err.is_terminal)

    def tick(done: int, total: int) -> None:
        progress.update(task, completed=done)
        plain.update(done)

    with progress:
        task = progress.add_task("cells", total=len(cells))
        try:
            summary = run_sweep(cells, csv_path, scheduler=scheduler, n_workers=workers,
                                progress=tick)
        except OSError as exc:
            if not existed:
                remove_empty_folder(out)  # nothing was written: leave nothing behind
            _fail(f"--scheduler {scheduler!r}: cannot reach the Dask scheduler: {exc}")
    keys = {c.key for c in cells}
    rows = [r for r in read_results(csv_path) if r["key"] in keys]
    figures = heatmaps(rows, out)
    summary.update({
        "csv": str(csv_path),
        "figures": [str(p) for p in figures],
        "stable_fraction": {s: sum(r["stable"] for r in rows if r["scheme"] == s)
                            / max(1, sum(1 for r in rows if r["scheme"] == s))
                            for s in sorted({r["scheme"] for r in rows})},
    })
    if as_json:
        sys.stdout.write(json.dumps(summary, indent=2) + "\n")
        return
    Console().print(f"{summary['ran']} cells run, {summary['skipped']} skipped (already in "
                    f"{csv_path}), {summary['workers']} workers, {summary['wall_s']:.1f} s; "
                    f"stable fraction {summary['stable_fraction']}")


def trials(
    machine: Annotated[str, typer.Option(help="Machine (bundled name or TOML).")] = (
        "log-loader-215"),
    schemes: Annotated[str, typer.Option(
        help=f"Comma-separated schemes, {_PASSIVITY_HELP}.")] = "rate-stiffness",
    subjects: Annotated[str, typer.Option(help="Simulated subjects.")] = "novice,trained,expert",
    targets: Annotated[str, typer.Option(
        help="Target forces, N, compression positive (seed 000: -10 kN .. 15 kN).")] = (
        "-10000,-5000,5000,10000,15000"),
    reps: Annotated[int, typer.Option(help="Repetitions per target and subject.")] = 3,
    delay: Annotated[float, typer.Option(help="One-way link delay, s.")] = 0.0,
    trial_time: Annotated[float | None, typer.Option(
        help="Length of one trial, s (default 10; a person's time limit: 30).")] = None,
    seed: Annotated[int, typer.Option(help="Seed.")] = 0,
    workers: Annotated[int, typer.Option(help="Dask workers (subjects in parallel).")] = 2,
    out: Annotated[Path, typer.Option(help="Folder for trials.json, fig7 PNGs, logs/.")] = (
        Path("trials-out")),
    as_json: Annotated[bool, typer.Option("--json", help="Print a JSON summary.")] = False,
    human: Annotated[bool, typer.Option(
        "--human", help="A person at the handle: the trials page of the live view "
        "(consent, target shown, start and stop triggers, rests).")] = False,
    subject: Annotated[str | None, typer.Option(
        help="--human: the subject id offered on the consent screen.")] = None,
    rest: Annotated[float, typer.Option(help="--human: rest between blocks, s.")] = 60.0,
    port: Annotated[int, typer.Option(help="--human: TCP port on 127.0.0.1 (0: free).")] = 8765,
    device: Annotated[str | None, typer.Option(
        help="--human: the person's device (gamepad, evdev:/dev/input/eventN, udp:PORT); "
        "default the page's keyboard or gamepad.")] = None,
    alongside: Annotated[Path | None, typer.Option(
        help="--human: a trials.json of simulated subjects (same machine and scheme) to "
        "put beside the person in the statistics and figure.")] = None,
    open_browser: Annotated[bool, typer.Option(
        "--open/--no-open", help="--human: open the page in the default browser.")] = False,
) -> None:
    """Seed 000's force-target trials: subjects apply target forces feeling the feedback."""
    import matplotlib.pyplot as plt

    if human:
        _human_trials(machine, schemes.strip(), targets, reps, delay,
                      30.0 if trial_time is None else trial_time, seed, out, subject, rest,
                      port, device, alongside, open_browser, as_json)
        return
    # the options of --human, given without it: ignored before (a subject id not recorded)
    human_only = {"--subject": subject is not None, "--rest": rest != 60.0,
                  "--port": port != 8765, "--device": device is not None,
                  "--alongside": alongside is not None, "--open": open_browser}
    given = [name for name, on in human_only.items() if on]
    if given:
        _fail(f"{', '.join(given)}: only with --human (a person at the handle); the "
              "simulated subjects are --subjects")
    if trial_time is None:
        trial_time = 10.0

    from hydrohaptic.cliutil import MAX_DURATION
    from hydrohaptic.experiments.trials import check_trials, fig7, run_trials, summarise
    from hydrohaptic.teleop.registry import resolve_scheme

    resolved: dict[str, tuple[str, dict[str, object]]] = {}
    for label in _names(schemes, "--schemes"):
        try:
            resolved[label] = resolve_scheme(label)
        except ValueError as exc:
            _fail(f"--schemes: {exc}")
    target_list = _floats(targets, "--targets")
    subj = _names(subjects, "--subjects")
    if reps < 1:
        _fail(f"--reps must be >= 1, got {reps}")
    if not trial_time > 1.0:
        _fail(f"--trial-time must be > 1 s, got {trial_time}")
    try:
        check_duration(trial_time, "--trial-time")
        check_workers(workers)
        # everything run_trials checks, before a folder is made
        for base, _ in resolved.values():
            check_trials(machine, base, subj, target_list, reps, delay=delay,
                         trial_time=trial_time)
        check_out_folder(out)
    except ValueError as exc:  # a MachineError too
        _fail(str(exc))
    simulated = len(resolved) * len(subj) * len(target_list) * reps * trial_time
    if simulated > MAX_DURATION:
        _fail(f"--reps {reps}: {len(resolved)} scheme(s) x {len(subj)} subject(s) x "
              f"{len(target_list)} target(s) x {reps} reps x {trial_time:g} s is {simulated:.3g} s "
              f"of simulated trials, more than {MAX_DURATION:.0f} s (a day)")
    out.mkdir(parents=True, exist_ok=True)
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    doc: dict[str, object] = {"machine": machine, "schemes": {}}
    subj = [s.strip() for s in subjects.split(",") if s.strip()]
    for scheme, (base, options) in resolved.items():
        progress = Progress(TextColumn(f"[bold]{scheme}"), BarColumn(), MofNCompleteColumn(),
                            TimeRemainingColumn(), console=err,
                            disable=as_json or not err.is_terminal)
        with progress:
            n_trials = len(subj) * len(target_list) * reps
            task = progress.add_task("trials", total=n_trials)
            plain = PlainProgress(f"trials {scheme}", n_trials, "trials",
                                  enabled=not as_json and not err.is_terminal)

            def tick(done: int, total: int, bar: Progress = progress, tid: object = task,
                     line: PlainProgress = plain) -> None:
                bar.update(tid, completed=done)  # type: ignore[arg-type]
                line.update(done)

            # a NAME+passivity run logs beside NAME's under its own folder
            scheme_logs = logs if scheme == base else logs / scheme
            scheme_logs.mkdir(exist_ok=True)
            try:
                rows = run_trials(machine, base, subj, target_list, reps, delay=delay,
                                  seed=seed, trial_time=trial_time, log_dir=scheme_logs,
                                  workers=workers, progress=tick, options=dict(options))
            except ValueError as exc:
                _fail(str(exc))
        fig = fig7(rows, f"{machine}, {scheme}: achieved vs target")
        fig.savefig(out / f"fig7_{scheme}.png", dpi=100)
        plt.close(fig)
        doc["schemes"][scheme] = {"summary": summarise(rows), "trials": rows}  # type: ignore[index]
    (out / "trials.json").write_text(json.dumps(doc, indent=2, default=float) + "\n",
                                     encoding="utf-8")
    if as_json:
        sys.stdout.write(json.dumps(doc, indent=2, default=float) + "\n")
        return
    for scheme, d in doc["schemes"].items():  # type: ignore[attr-defined]
        s = d["summary"]
        if not s["n"]:  # one trial, or none with a force: "0 trials, mean error nan" before
            Console().print(f"{scheme}: {s['trials']} trial(s), too few with an achieved force "
                            "for error statistics (at least 2)")
            continue
        Console().print(f"{scheme}: {s['trials']} trials ({s['n']} with a force), mean error "
                        f"{s['mean']:.0f} N, SD {s['sd']:.0f} N, 95 % CI {s['ci95'][0]:.0f} .. "
                        f"{s['ci95'][1]:.0f} N")


def _human_trials(machine: str, scheme: str, targets: str, reps: int, delay: float,
                  trial_time: float, seed: int, out: Path, subject: str | None, rest: float,
                  port: int, device: str | None, alongside: Path | None, open_browser: bool,
                  as_json: bool) -> None:
    """``trials --human``: the protocol's runner on the live view's trials page."""
    import time
    import webbrowser

    from hydrohaptic.devices.base import DeviceError, HandleDevice, make_device_spec

    if device is not None:
        # a device that cannot open is refused before the trials' statistics, the plant
        # and the page are loaded (about 5 s of imports and set-up); each trial opens it
        # again
        try:
            probe = make_device_spec(device)  # known and well formed
        except (DeviceError, ValueError) as exc:
            _fail(f"--device: {exc}")
        try:
            probe.open()
        except DeviceError as exc:
            _fail(str(exc))
        probe.close()
    from hydrohaptic.experiments.human_trials import (
        ConsentRefusedError,
        HumanProtocol,
        SessionInterruptedError,
        check_subject_id,
        run_human_subject,
        simulated_rows,
        write_results,
    )
    from hydrohaptic.machines import MachineError
    from hydrohaptic.view.server import ViewServer
    from hydrohaptic.view.session import SessionConfig
    from hydrohaptic.view.trials import TrialHost

    if "," in scheme:
        _fail(f"--human runs one scheme, got --schemes {scheme!r}")
    protocol = HumanProtocol(machine=machine, scheme=scheme,
                             targets=tuple(_floats(targets, "--targets")), reps=reps,
                             seed=seed, trial_time=trial_time, rest=rest, delay=delay)
    beside = []
    try:
        protocol.validate()
        if subject is not None:
            check_subject_id(subject)
        if alongside is not None:
            beside = simulated_rows(alongside, machine, scheme)
        if not 0 <= port <= 65535:
            raise ValueError(f"--port must be 0..65535 (0: a free port), got {port}")
        check_out_folder(out)
    except (ValueError, MachineError) as exc:
        _fail(str(exc))
    make_handle = None
    if device is not None:

        def make_handle() -> HandleDevice:
            return make_device_spec(device)
    try:  # the session opens the device: one that cannot open is one line, nothing written
        host = TrialHost(SessionConfig(machine=machine, env="wall", scheme=scheme,
                                       delay=delay, seed=seed), make_handle=make_handle)
    except DeviceError as exc:
        _fail(str(exc))
    try:
        server = ViewServer(host, port=port)
        server.start()
    except (ValueError, OSError) as exc:
        host.close()
        _fail(str(exc))
    logs = out / "logs"  # once the page is served: a refused start leaves no folder
    logs.mkdir(parents=True, exist_ok=True)
    import signal
    import threading

    if threading.current_thread() is threading.main_thread():
        # before the address is printed: whoever reads it may send SIGTERM at once
        def terminate(signum: int, frame: object) -> None:
            raise KeyboardInterrupt

        signal.signal(signal.SIGTERM, terminate)
    ended = False
    try:
        sys.stdout.write(f"serving {server.url}\n")
        sys.stdout.flush()
        if open_browser:
            webbrowser.open(server.url)
        result = run_human_subject(protocol, host, subject=subject, log_dir=logs)
    except ConsentRefusedError:
        err.print("no consent: nothing was run or written", highlight=False)
        raise typer.Exit(code=1) from None
    except SessionInterruptedError as exc:
        result, ended = exc.result, True
    except KeyboardInterrupt:
        err.print("ended before the consent: nothing was run or written", highlight=False)
        raise typer.Exit(code=130) from None
    finally:
        time.sleep(1.0)  # the page shows the last state before the server goes
        server.stop()
        host.close()
    doc = write_results(out, result, protocol, beside)
    if ended:
        err.print(f"ended after {len(result['trials'])} trial(s): those written to "
                  f"{out / 'trials.json'} (complete: false)", highlight=False)
        raise typer.Exit(code=130)
    if as_json:
        sys.stdout.write(json.dumps(doc, indent=2, default=float) + "\n")
        return
    s = doc["schemes"][scheme]["summary"]
    Console().print(f"{result['subject']} (person): {len(result['trials'])} trials written to "
                    f"{out / 'trials.json'}; all subjects: mean error {s['mean']:.0f} N, SD "
                    f"{s['sd']:.0f} N, 95 % CI {s['ci95'][0]:.0f} .. {s['ci95'][1]:.0f} N")
