"""``hydrohaptic sweep`` (and the other experiment commands)."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

err = Console(stderr=True, soft_wrap=True)


def _fail(message: str) -> None:
    err.print(f"[red]error:[/red] {message}", highlight=False)
    raise typer.Exit(code=2)


def _floats(text: str, name: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        _fail(f"{name} must be comma-separated numbers, got {text!r}")
    if not values:
        _fail(f"{name} is empty")
    return values


def sweep(
    out: Annotated[Path, typer.Option(help="Folder for sweep.csv and the heat maps.")] = Path(
        "sweep-out"),
    schemes: Annotated[str, typer.Option(help="Comma-separated 1-D schemes.")] = (
        "rate-force,rate-derivative,rate-stiffness,position-force"),
    gains: Annotated[str, typer.Option(help="Feedback-gain multipliers.")] = "0.25,0.5,1,2,4",
    delays: Annotated[str, typer.Option(help="Machine transport delays, s.")] = "0,0.1,0.2,0.4",
    subjects: Annotated[str, typer.Option(help="Simulated subjects.")] = "novice,trained,expert",
    duration: Annotated[float, typer.Option(help="Simulated time per cell, s.")] = 10.0,
    scheduler: Annotated[str | None, typer.Option(
        help="Address of a running Dask scheduler (default: a local cluster).")] = None,
    workers: Annotated[int | None, typer.Option(
        help="Workers of the local cluster (default: one per core).")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print a JSON summary.")] = False,
) -> None:
    """Sweep schemes x gains x delays x subjects on Dask; resumable (done cells skipped)."""
    from hydrohaptic.experiments.sweep import grid, heatmaps, read_results, run_sweep

    try:
        cells = grid([s.strip() for s in schemes.split(",") if s.strip()],
                     _floats(gains, "--gains"), _floats(delays, "--delays"),
                     [s.strip() for s in subjects.split(",") if s.strip()], duration)
    except ValueError as exc:
        _fail(str(exc))
    if workers is not None and workers < 1:
        _fail(f"--workers must be >= 1, got {workers}")
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "sweep.csv"
    progress = Progress(TextColumn("[bold]sweep"), BarColumn(), MofNCompleteColumn(),
                        TimeRemainingColumn(), console=err,
                        disable=as_json or not err.is_terminal)
    with progress:
        task = progress.add_task("cells", total=len(cells))
        try:
            summary = run_sweep(cells, csv_path, scheduler=scheduler, n_workers=workers,
                                progress=lambda d, n: progress.update(task, completed=d))
        except OSError as exc:
            _fail(f"cannot reach the Dask scheduler {scheduler!r}: {exc}")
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
