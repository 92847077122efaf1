"""Sweeps: cell physics, resumable CSV, a real Dask scheduler on loopback."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from hydrohaptic.cli import app
from hydrohaptic.experiments.sweep import (
    CELLS_PER_TASK,
    Cell,
    grid,
    read_results,
    run_cell,
    run_cells,
    tasks,
)
from hydrohaptic.onedim import oned_schemes

runner = CliRunner()


def test_cells_reproduce_seed000_finding() -> None:
    # rate control with direct force feedback goes unstable with the machine's delay,
    # stiffness feedback does not (seed 000 section 3.2)
    assert run_cell(Cell("rate-force", 1.0, 0.0, "nominal", duration=8.0))["stable"]
    assert not run_cell(Cell("rate-force", 1.0, 0.4, "nominal", duration=8.0))["stable"]
    stiff = run_cell(Cell("rate-stiffness", 4.0, 0.4, "nominal", duration=8.0))
    assert stiff["stable"] and stiff["f_final_N"] > 0.0


def _same(a: dict, b: dict) -> bool:
    """Rows equal to the bit but for the wall time (NaN equal to NaN)."""
    return all((a[k] == b[k]) or (a[k] != a[k] and b[k] != b[k]) for k in a if k != "wall_s")


@pytest.mark.parametrize("scheme", [*oned_schemes(), "rate-force+passivity"])
def test_cells_run_together_give_the_rows_of_cells_run_alone(scheme: str) -> None:
    """run_cells (one vectorised simulation of a batch: what a sweep's task runs) against
    run_cell cell by cell, for every scheme with a 1-D law: stable and unstable cells (an
    overflow in one does not reach the others), every subject's hand, gain 0."""
    for delay in (0.0, 0.3):
        cells = grid([scheme], [0.0, 1.0, 4.0], [delay], ["novice", "expert"], duration=3.0)
        together = run_cells(cells)
        alone = [run_cell(c) for c in cells]
        assert [r["key"] for r in together] == [c.key for c in cells]
        bad = [(a["key"], {k: (a[k], b[k]) for k in a if k != "wall_s" and not _same(
            {k: a[k]}, {k: b[k]})}) for a, b in zip(together, alone, strict=True)
               if not _same(a, b)]
        assert not bad, bad
    with pytest.raises(ValueError, match="share scheme, delay and duration"):
        run_cells([Cell(scheme, 1.0, 0.0, "novice", 2.0), Cell(scheme, 1.0, 0.1, "novice", 2.0)])


def test_tasks_batch_cells_by_scheme_delay_and_duration() -> None:
    cells = grid(["rate-force", "rate-stiffness"], [0.25, 0.5, 1, 2, 4, 8, 16],
                 [0.0, 0.2], ["novice", "trained", "expert"], duration=1.0)
    batches = tasks(cells)
    assert sorted(c.key for b in batches for c in b) == sorted(c.key for c in cells)
    for b in batches:
        assert len({(c.scheme, c.delay, c.duration) for c in b}) == 1
        assert len(b) <= CELLS_PER_TASK
    # 21 cells a (scheme, delay): two batches of 11 and 10
    assert sorted(len(b) for b in batches) == [10] * 4 + [11] * 4


def test_grid_rejects_bad_names() -> None:
    with pytest.raises(ValueError, match="unknown scheme 'rate-magic'"):
        grid(["rate-magic"], [1.0], [0.0], ["nominal"])
    with pytest.raises(ValueError, match="unknown subject 'ghost'"):
        grid(["rate-force"], [1.0], [0.0], ["ghost"])
    with pytest.raises(ValueError, match="delays must be finite"):
        grid(["rate-force"], [1.0], [-0.1], ["nominal"])


def _args(out: Path, *extra: str) -> list[str]:
    return ["sweep", "--out", str(out), "--schemes", "rate-force,rate-stiffness",
            "--gains", "1,2", "--delays", "0,0.4", "--subjects", "nominal",
            "--duration", "3", "--json", *extra]


def test_sweep_against_a_dask_scheduler_on_loopback_and_resume(tmp_path: Path) -> None:
    sched_file = tmp_path / "scheduler.json"
    dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    sched = subprocess.Popen([*dask, "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                              "--scheduler-file", str(sched_file)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    worker = None
    try:
        for _ in range(200):
            if sched_file.exists() and sched_file.stat().st_size > 0:
                break
            time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        worker = subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_worker", address, "--nworkers", "1",
             "--nthreads", "1", "--no-dashboard", "--host", "127.0.0.1"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        res = runner.invoke(app, _args(tmp_path, "--scheduler", address))
        assert res.exit_code == 0, res.output
        summary = json.loads(res.stdout)
        assert summary["ran"] == 8 and summary["workers"] == 1
        rows = read_results(tmp_path / "sweep.csv")
        assert len(rows) == 8
        assert {r["scheme"] for r in rows} == {"rate-force", "rate-stiffness"}
        assert any(p.endswith("sweep_rate-force.png") for p in summary["figures"])
        # resumable: a second run skips every finished cell
        res = runner.invoke(app, _args(tmp_path, "--scheduler", address))
        assert res.exit_code == 0, res.output
        again = json.loads(res.stdout)
        assert again["ran"] == 0 and again["skipped"] == 8
        assert len(read_results(tmp_path / "sweep.csv")) == 8
    finally:
        for proc in (worker, sched):
            if proc is not None:
                proc.terminate()
                proc.wait(timeout=20)


def test_sweep_cli_rejects_bad_input(tmp_path: Path) -> None:
    res = runner.invoke(app, ["sweep", "--out", str(tmp_path), "--gains", "1,x"])
    assert res.exit_code == 2 and "--gains must be comma-separated numbers" in res.output
    res = runner.invoke(app, ["sweep", "--out", str(tmp_path), "--schemes", "nope"])
    assert res.exit_code == 2 and "unknown scheme 'nope'" in res.output


def test_a_local_sweep_beside_another_cluster_does_not_warn(tmp_path: Path) -> None:
    """Dask's default HTTP port (8787) held by another cluster on the host (a demo): the
    sweep's scheduler takes a free loopback port without "Port 8787 is already in use"
    on stderr (it printed it, then took a random port anyway)."""
    import socket
    import warnings

    from hydrohaptic.experiments.sweep import run_sweep

    holder = socket.socket()
    try:
        holder.bind(("127.0.0.1", 8787))
        holder.listen()
    except OSError:
        pass  # someone holds it already: the same situation
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            res = run_sweep([Cell("rate-force", 1.0, 0.0, "nominal", duration=0.2)],
                            tmp_path / "s.csv", n_workers=1)
    finally:
        holder.close()
    assert res["ran"] == 1
    assert not [w for w in caught if "already in use" in str(w.message)]
