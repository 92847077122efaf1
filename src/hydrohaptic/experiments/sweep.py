"""Parameter sweeps over schemes x gains x delays x subjects, on Dask.

Each cell is one closed-loop run of seed 000's 1-D master/slave system
(:func:`hydrohaptic.onedim.simulate`, exact delay) with the cell's scheme, feedback-gain
multiplier, machine transport delay and the hand of a named simulated subject pushing the
handle towards a fixed target. A cell reports whether the loop stayed stable (the peak
endpoint force over the last 2 s did not grow against the 2 s before it, and stayed
finite), the final endpoint force, its overshoot and the time to settle within 5 %.

Sweeps run on a ``dask.distributed`` cluster: a local one using every core by default,
or an existing scheduler (``scheduler="tcp://host:port"``). Results stream into a CSV as
cells finish; a sweep started again with the same output skips the cells already there
(resumable).

>>> from hydrohaptic.experiments.sweep import Cell, run_cell
>>> row = run_cell(Cell("rate-stiffness", 1.0, 0.0, "nominal", duration=4.0))
>>> row["stable"]
True
"""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hydrohaptic.onedim import PARAM_NAMES, OneDimParams, oned_law, simulate
from hydrohaptic.teleop.registry import resolve_scheme

#: Columns of the results table, in order.
COLUMNS = ("key", "scheme", "gain", "delay", "subject", "duration", "stable", "growth",
           "f_final_N", "overshoot", "settle_s", "wall_s")

FloatArray = NDArray[np.float64]

#: Shortest cell, s: :func:`run_cell` judges growth on the last two quarters of a cell,
#: sampled every 10 ms; each quarter then holds at least 2 samples.
MIN_CELL_DURATION = 0.1

#: Handle target the hand pushes towards, m (5 mm on the wrist's +-10 mm travel).
X_DES = 0.005


@dataclass(frozen=True)
class Cell:
    """One sweep cell.

    Attributes
    ----------
    scheme : str
        A registered scheme with a 1-D law (:func:`hydrohaptic.onedim.oned_schemes`), or
        one with ``+passivity`` (:func:`hydrohaptic.teleop.registry.resolve_scheme`: the
        time-domain passivity controller at the master port).
    gain : float
        Multiplier on the scheme's nominal feedback gain, its 1-D law's ``gain`` (K_for,
        or K_r for stiffness feedback).
    delay : float
        Machine transport delay, s.
    subject : str
        Named subject of :data:`hydrohaptic.operator.SUBJECTS` (its hand's K_h, B_h, m_h).
    duration : float
        Simulated time, s.
    """

    scheme: str
    gain: float
    delay: float
    subject: str
    duration: float = 10.0

    @property
    def key(self) -> str:
        """Unique text key of the cell (used to resume)."""
        return (f"{self.scheme}|g={self.gain:.6g}|d={self.delay:.6g}|{self.subject}"
                f"|T={self.duration:.6g}")


def cell_params(cell: Cell) -> OneDimParams:
    """1-D parameters of a cell: the defaults with the subject's hand, the delay and the
    scaled gain."""
    from hydrohaptic.operator import subject

    hand = subject(cell.subject).hand
    base = OneDimParams()
    gain = oned_law(resolve_scheme(cell.scheme)[0]).gain
    changes: dict[str, Any] = {"K_h": hand.K_h, "B_h": hand.B_h, "m_h": hand.m_h,
                               "delay": cell.delay, gain: getattr(base, gain) * cell.gain}
    return base.with_(**changes)


def run_cell(cell: Cell) -> dict[str, Any]:
    """Simulate one cell and summarise it (a row of :data:`COLUMNS`)."""
    base, opts = resolve_scheme(cell.scheme)
    oned_law(base)  # a registered scheme with a 1-D law, else ValueError
    t0 = time.perf_counter()
    with np.errstate(all="ignore"):  # an unstable cell overflows: that is its result
        res = simulate(cell_params(cell), base, duration=cell.duration, x_des=X_DES,
                       decimate=10, passivity=bool(opts.get("passivity", False)))
    return summarise(cell, np.asarray(res.t, dtype=float), np.asarray(res.f_e, dtype=float),
                     time.perf_counter() - t0)


#: Where a local cluster's scheduler serves its HTTP routes (health and metrics): a free
#: port on loopback. Dask's default, 8787, made a second local cluster on the host (a sweep
#: beside a demo) warn "Port 8787 is already in use" on stderr and take a random port
#: anyway.
DASHBOARD = "127.0.0.1:0"


def cluster_http() -> dict[str, Any]:
    """``LocalCluster`` options for :data:`DASHBOARD` with the dashboard itself off, as it
    was with Dask's ``dashboard_address=None`` (no Bokeh server where bokeh is installed);
    a fresh dict each call (Dask may update its ``scheduler_kwargs``)."""
    return {"dashboard_address": DASHBOARD, "scheduler_kwargs": {"dashboard": False}}

#: Most cells :func:`run_sweep` runs as one task (one :func:`run_cells` call).
CELLS_PER_TASK = 16


def group_key(cell: Cell) -> tuple[str, float, float]:
    """What cells simulated together (:func:`run_cells`) share: scheme, delay (one delay
    line a simulation) and duration."""
    return (cell.scheme, cell.delay, cell.duration)


def run_cells(cells: Sequence[Cell]) -> list[dict[str, Any]]:
    """Cells that share :func:`group_key` simulated at once, one vectorised
    :func:`~hydrohaptic.onedim.simulate` over their gains and hands, and summarised as
    :func:`run_cell` does: the same rows to the bit (every operation of the 1-D loop is
    element-wise), in one Python loop of time steps instead of one a cell. ``wall_s`` is
    the call's wall time shared out equally.

    Raises
    ------
    ValueError
        Cells that differ in scheme, delay or duration.
    """
    if not cells:
        return []
    first = cells[0]
    other = [c.key for c in cells if group_key(c) != group_key(first)]
    if other:
        raise ValueError(f"cells simulated together share scheme, delay and duration "
                         f"({first.key}); these differ: {', '.join(other)}")
    base, opts = resolve_scheme(first.scheme)
    oned_law(base)
    t0 = time.perf_counter()
    params = [cell_params(c) for c in cells]
    # the fields the cells differ in (their gain and hand) swept, the rest the first's
    sweep = {}
    for name in PARAM_NAMES:
        values = [getattr(p, name) for p in params]
        if any(v != values[0] for v in values):
            sweep[name] = np.asarray(values, dtype=float)
    with np.errstate(all="ignore"):  # an unstable cell overflows: that is its result
        res = simulate(params[0], base, duration=first.duration, x_des=X_DES, decimate=10,
                       passivity=bool(opts.get("passivity", False)),
                       sweep=sweep or {"K_h": np.full(len(cells), params[0].K_h)})
    wall = (time.perf_counter() - t0) / len(cells)
    t = np.asarray(res.t, dtype=float)
    f_e = np.asarray(res.f_e, dtype=float)
    return [summarise(c, t, np.ascontiguousarray(f_e[:, i]), wall)
            for i, c in enumerate(cells)]


def summarise(cell: Cell, t: FloatArray, f: FloatArray, wall_s: float) -> dict[str, Any]:
    """A cell's row of :data:`COLUMNS` from its endpoint force ``f`` [N] at times ``t``
    [s]: stable, growth, final force, overshoot, time to settle (module docstring)."""
    finite = bool(np.all(np.isfinite(f)))
    window = min(2.0, cell.duration / 4.0)
    if finite:
        last = t > t[-1] - window
        prev = (t > t[-1] - 2 * window) & ~last
        swing_last = float(np.ptp(f[last]))
        swing_prev = float(np.ptp(f[prev]))
        growth = swing_last / max(swing_prev, 1e-9 * max(1.0, float(np.abs(f).max())))
    else:
        growth = math.inf
    f_final = float(np.mean(f[t > t[-1] - window])) if finite else math.nan
    stable = finite and (growth <= 1.0 or float(np.ptp(f[t > t[-1] - window])) <
                         0.01 * max(abs(f_final), 1.0))
    if not stable:
        f_final = math.nan  # an unstable loop has no final force
    overshoot = math.nan
    settle = math.nan
    if finite and abs(f_final) > 1e-9:
        overshoot = float(np.max(np.sign(f_final) * f) / abs(f_final) - 1.0)
        outside = np.abs(f - f_final) > 0.05 * abs(f_final)
        settle = float(t[np.flatnonzero(outside)[-1]]) if outside.any() else 0.0
    return {
        "key": cell.key, "scheme": cell.scheme, "gain": cell.gain, "delay": cell.delay,
        "subject": cell.subject, "duration": cell.duration, "stable": bool(stable),
        "growth": growth, "f_final_N": f_final, "overshoot": overshoot, "settle_s": settle,
        "wall_s": wall_s,
    }


def tasks(cells: Sequence[Cell], per_task: int = CELLS_PER_TASK) -> list[list[Cell]]:
    """The cells in :func:`run_cells` batches: by :func:`group_key` in the order the keys
    first appear, each group split into batches of at most ``per_task`` of equal size
    (within one)."""
    groups: dict[tuple[str, float, float], list[Cell]] = {}
    for c in cells:
        groups.setdefault(group_key(c), []).append(c)
    out = []
    for g in groups.values():
        n = -(-len(g) // per_task)
        size = -(-len(g) // n)
        out += [g[i:i + size] for i in range(0, len(g), size)]
    return out


def grid(schemes: Sequence[str], gains: Sequence[float], delays: Sequence[float],
         subjects: Sequence[str], duration: float = 10.0) -> list[Cell]:
    """All combinations, validated (unknown scheme or subject raises ValueError)."""
    from hydrohaptic.operator import SUBJECTS

    for s in schemes:
        oned_law(resolve_scheme(s)[0])  # a registered scheme with a 1-D law, else ValueError
    for s in subjects:
        if s not in SUBJECTS:
            raise ValueError(f"unknown subject {s!r}; known: {', '.join(SUBJECTS)}")
    for g in gains:
        if not (g >= 0.0 and math.isfinite(g)):
            raise ValueError(f"gains must be finite and >= 0, got {g!r}")
    if not duration >= MIN_CELL_DURATION:
        # run_cell compares the last two quarters of the cell in samples every 10 ms
        # (dt 1 ms, decimate 10): below 0.05 s one of them is empty (a numpy traceback)
        raise ValueError(f"duration must be at least {MIN_CELL_DURATION:g} s (a quarter of "
                         f"the cell holds the samples a cell's growth is judged on), got "
                         f"{duration!r}")
    for d in delays:
        if not (d >= 0.0 and math.isfinite(d)):
            raise ValueError(f"delays must be finite and >= 0 s, got {d!r}")
        if d > duration:
            # the feedback would never arrive within the cell; and the 1-D simulation's
            # delay line holds delay/dt samples (1e12 s: petabytes)
            raise ValueError(f"delays must be at most the duration of a cell ({duration:g} s), "
                             f"got {d!r}")
    if not (schemes and gains and delays and subjects):
        raise ValueError("every axis of the grid needs a value: schemes, gains, delays and "
                         "subjects")
    return [Cell(sc, float(g), float(d), su, duration)
            for sc in schemes for g in gains for d in delays for su in subjects]


def read_results(path: Path) -> list[dict[str, Any]]:
    """Rows of an existing results CSV (empty if there is none).

    Raises
    ------
    ValueError
        One line naming the file, and the row or column, for a file that is not a results
        CSV of :data:`COLUMNS` (not UTF-8, a column missing, a value not a number).
    """
    if not path.exists():
        return []
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            rows = list(reader)
            header = list(reader.fieldnames or [])
    except (UnicodeDecodeError, csv.Error) as exc:
        raise ValueError(f"{path}: not a sweep results CSV ({exc})") from None
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise ValueError(f"{path}: not a sweep results CSV (no column {', '.join(missing)}); "
                         "move it away or give another --out")
    for n, r in enumerate(rows, start=2):  # line 1: the header
        for k in ("gain", "delay", "duration", "growth", "f_final_N", "overshoot", "settle_s",
                  "wall_s"):
            try:
                r[k] = float(r[k])
            except (TypeError, ValueError):
                raise ValueError(f"{path}: line {n}, column {k}: {r[k]!r} is not a number"
                                 ) from None
        r["stable"] = r["stable"] == "True"
    return rows


def run_sweep(
    cells: Iterable[Cell],
    out_csv: Path,
    *,
    scheduler: str | None = None,
    n_workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, Any]:
    """Run every cell not yet in ``out_csv`` on a Dask cluster; append rows as they finish.

    Parameters
    ----------
    cells : iterable of Cell
    out_csv : Path
        Results table (created, or resumed).
    scheduler : str, optional
        Address of a running Dask scheduler; default a local cluster.
    n_workers : int, optional
        Workers of the local cluster (default: one per core).
    progress : callable(done, total), optional

    Returns
    -------
    dict
        ``cells`` (total), ``skipped`` (already done), ``ran``, ``wall_s``, ``workers``;
        ``startup_s``: of ``wall_s``, the time until a worker was connected (a local
        cluster's start), s.
    """
    from dask.distributed import Client, LocalCluster, as_completed

    cells = list(cells)
    done = {r["key"] for r in read_results(out_csv)}
    todo = [c for c in cells if c.key not in done]
    t0 = time.perf_counter()
    cluster = None
    if scheduler is None:
        import os

        workers = n_workers or os.cpu_count() or 1
        # the workers are started without waiting for all of them: cells run on the first
        # while the others start (a worker's start is a spawned process importing Dask,
        # 1-2 s; started together on 2 cores they took up to twice as long)
        cluster = LocalCluster(n_workers=0, threads_per_worker=1, processes=True,
                               host="127.0.0.1", **cluster_http())
        cluster.scale(workers)
        client = Client(cluster)
    else:
        client = Client(scheduler, timeout=30)
    try:
        client.wait_for_workers(1, timeout=60)
        startup = time.perf_counter() - t0
        n_w = workers if cluster is not None else len(client.scheduler_info()["workers"])
        new_file = not out_csv.exists()
        with open(out_csv, "a", newline="", encoding="utf-8") as fh:
            writer = csv.DictWriter(fh, fieldnames=COLUMNS)
            if new_file:
                writer.writeheader()
            # a task is a batch of cells that share scheme, delay and duration, simulated
            # at once (run_cells: the same rows as a task a cell, 6 tasks for the demo's
            # 48 cells); rows are written as their task ends
            futures = client.map(run_cells, tasks(todo), pure=False)
            k = 0
            for fut in as_completed(futures):
                rows = fut.result()
                writer.writerows(rows)
                fh.flush()
                k += len(rows)
                if progress is not None:
                    progress(len(done) + k, len(cells))
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return {"cells": len(cells), "skipped": len(cells) - len(todo), "ran": len(todo),
            "wall_s": time.perf_counter() - t0, "workers": n_w, "startup_s": startup}


#: Colour of a heat-map cell without a value: no final force (no subject's loop stayed
#: stable), or a cell not run.
NAN_COLOUR = "#bdbdbd"


def heatmap_figures(rows: Sequence[dict[str, Any]]) -> list[tuple[str, Any]]:
    """One matplotlib figure per scheme: fraction of subjects stable and mean final force
    (of the stable subjects) over gain x delay. A cell without a value is grey, crossed
    and named in the legend: no final force where no subject's loop stayed stable, "not
    run" where the sweep has no such cell. Returns (scheme, figure) pairs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    out = []
    for scheme in sorted({r["scheme"] for r in rows}):
        sub = [r for r in rows if r["scheme"] == scheme]
        gains = sorted({r["gain"] for r in sub})
        delays = sorted({r["delay"] for r in sub})
        S = np.full((len(delays), len(gains)), np.nan)
        F = np.full_like(S, np.nan)
        for i, d in enumerate(delays):
            for j, g in enumerate(gains):
                cell = [r for r in sub if r["gain"] == g and r["delay"] == d]
                if cell:
                    S[i, j] = np.mean([r["stable"] for r in cell])
                    finals = [r["f_final_N"] for r in cell if math.isfinite(r["f_final_N"])]
                    F[i, j] = np.mean(finals) if finals else np.nan
        fig, axes = plt.subplots(1, 2, figsize=(10, 4.4))
        maps = []
        for ax, Z, cmap_name, limits in ((axes[0], S, "RdYlGn", (0.0, 1.0)),
                                         (axes[1], F, "viridis", (None, None))):
            cmap = plt.get_cmap(cmap_name).with_extremes(bad=NAN_COLOUR)
            maps.append(ax.imshow(np.ma.masked_invalid(Z), origin="lower", aspect="auto",
                                  vmin=limits[0], vmax=limits[1], cmap=cmap))
            for i, j in zip(*np.nonzero(~np.isfinite(Z)), strict=True):
                ax.text(j, i, "x", ha="center", va="center", color="k", fontsize=11)
        for ax, title in zip(axes, ("fraction of subjects stable",
                                    "mean final endpoint force"), strict=True):
            ax.set_xticks(range(len(gains)), [f"{g:g}" for g in gains])
            ax.set_yticks(range(len(delays)), [f"{d:g}" for d in delays])
            ax.set_xlabel("feedback gain [x nominal]")
            ax.set_ylabel("delay [s]")
            ax.set_title(f"{scheme}: {title}", fontsize=10)
        fig.colorbar(maps[0], ax=axes[0], label="stable fraction [-]")
        fig.colorbar(maps[1], ax=axes[1], label="final endpoint force [N]")
        missing = int(np.sum(~np.isfinite(S)))
        labels = ["x grey: no final force, no subject's loop stayed stable"]
        if missing:
            labels.append(f"x grey (left): {missing} cell(s) not run")
        fig.legend(handles=[Patch(facecolor=NAN_COLOUR, edgecolor="k", label=lab)
                            for lab in labels],
                   loc="lower center", ncol=len(labels), fontsize=8, frameon=False)
        fig.tight_layout(rect=(0.0, 0.07, 1.0, 1.0))
        out.append((scheme, fig))
    return out


def heatmaps(rows: Sequence[dict[str, Any]], out_dir: Path) -> list[Path]:
    """Save :func:`heatmap_figures` as ``out_dir/sweep_<scheme>.png``; returns the paths."""
    import matplotlib.pyplot as plt

    paths = []
    for scheme, fig in heatmap_figures(rows):
        p = out_dir / f"sweep_{scheme}.png"
        fig.savefig(p, dpi=100)
        plt.close(fig)
        paths.append(p)
    return paths


def cell_from_row(row: dict[str, Any]) -> Cell:
    """The cell a results row came from."""
    return Cell(row["scheme"], float(row["gain"]), float(row["delay"]), row["subject"],
                float(row["duration"]))


def cell_dict(cell: Cell) -> dict[str, Any]:
    """Plain dict of a cell."""
    return asdict(cell)
