"""The demo's work on its Dask cluster: tasks fed to the workers one per free worker, the
longest first (:class:`TaskFeeder`), and the force-target trials as one task per scheme and
subject (:class:`TrialsJob`); :mod:`hydrohaptic.experiments.demo` draws their results.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any


def _timed(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> dict[str, Any]:
    """``fn(*args, **kwargs)`` with the wall and CPU time it took in the process that ran it
    (a Dask worker's), its process id and when it started (Unix time, s):
    ``{"result", "wall_s", "cpu_s", "pid", "started_unix_s"}``."""
    import os

    started, w0, c0 = time.time(), time.perf_counter(), time.process_time()
    result = fn(*args, **kwargs)
    return {"result": result, "wall_s": time.perf_counter() - w0,
            "cpu_s": time.process_time() - c0, "pid": os.getpid(), "started_unix_s": started}


class TaskFeeder:
    """Tasks fed to a Dask client at most ``slots`` at a time, in the order submitted: the
    next is sent when one finishes, so every worker keeps working until the queue is empty.

    Dask's scheduler places a task on a worker when it is submitted, guessing its
    duration; the demo's tasks last 1-8 s each, so fed one per free worker in the order
    given (the longest first) the workers finish together (greedy longest-first
    balance). :meth:`submit` takes ``client.submit``'s arguments and returns
    a :class:`concurrent.futures.Future` of the task's result.
    """

    def __init__(self, client: Any, slots: int) -> None:
        import collections
        import threading

        self._client = client
        self._slots = max(1, int(slots))
        self._queue: collections.deque[tuple[Any, ...]] = collections.deque()
        self._lock = threading.Lock()
        self._running = 0

    def submit(self, fn: Callable[..., Any], *args: Any, pure: bool = False,
               **kwargs: Any) -> Any:
        """Queue ``fn(*args, **kwargs)``; a :class:`concurrent.futures.Future` of its
        result."""
        from concurrent.futures import Future

        result: Future[Any] = Future()
        with self._lock:
            self._queue.append((fn, args, kwargs, pure, result))
        self._pump()
        return result

    def _pump(self) -> None:
        while True:
            with self._lock:
                if self._running >= self._slots or not self._queue:
                    return
                fn, args, kwargs, pure, result = self._queue.popleft()
                self._running += 1
            try:
                fut = self._client.submit(fn, *args, pure=pure, **kwargs)
            except BaseException as exc:  # the client closed: fail this task, go on
                result.set_exception(exc)
                with self._lock:
                    self._running -= 1
                continue
            fut.add_done_callback(lambda f, r=result: self._done(f, r))

    def _done(self, fut: Any, result: Any) -> None:
        try:
            result.set_result(fut.result())
        except BaseException as exc:
            result.set_exception(exc)
        with self._lock:
            self._running -= 1
        self._pump()


def _trials_protocol(quick: bool) -> dict[str, Any]:
    """Subjects, targets and repetitions of the trials and of the scheme comparison."""
    subjects = ["expert"] if quick else ["novice", "trained", "expert"]
    comp_subjects = subjects[:2] if not quick else subjects
    return {"machine": "log-loader-215", "subjects": subjects,
            "targets": [-5e3, 10e3] if quick else [-10e3, -5e3, 5e3, 10e3, 15e3],
            "reps": 1 if quick else 2, "comp_targets": [10e3] if quick else [5e3, 10e3, 15e3],
            "comp_subjects": comp_subjects, "comp_reps": 2 if quick else 1}


class TrialsJob:
    """The demo's force-target trials on a Dask client: one task per (scheme, subject),
    each :func:`~hydrohaptic.experiments.trials.run_trials` of that one subject (the same
    call, the subject's trials in order), submitted longest first.

    ``client``: a Dask client or a :class:`TaskFeeder` (anything with ``client.submit``'s
    signature whose futures have ``result()``).

    :meth:`collect` waits for them: for each label, the rows in run_trials' order (by
    subject, then trial order), the time from submission until the label's last subject
    finished, the summed wall time of its tasks on the workers and each task's worker
    process, start and wall and CPU time (``tasks``).
    """

    def __init__(self, client: Any, logs: Path, *, quick: bool) -> None:
        from hydrohaptic.experiments.trials import COMPARISON_SCHEMES, run_trials

        p = _trials_protocol(quick)
        self.protocol = p
        self.t0 = time.perf_counter()
        jobs: list[tuple[str, str, str, list[float], int, dict[str, Any], str | None]] = [
            ("rate-stiffness/trials", "rate-stiffness", s, p["targets"], p["reps"],
             {"K_r": 0.1}, str(logs)) for s in p["subjects"]]
        for label, scheme, opts in COMPARISON_SCHEMES:
            if label == "rate-stiffness":
                continue  # the trials above hold its protocol
            jobs += [(label, scheme, s, p["comp_targets"], p["comp_reps"], opts, None)
                     for s in p["comp_subjects"]]
        jobs.sort(key=lambda j: -len(j[3]) * j[4])  # longest first (stable: same order)
        # no ``workers=1`` here: submit() takes that keyword as the task's worker
        # restriction (every task was pinned to one worker, the other idled); run_trials
        # runs its one subject in the worker's process by default
        self.futures = [(label, subject, client.submit(
            _timed, run_trials, p["machine"], scheme, [subject], targets, reps,
            trial_time=10.0, log_dir=log_dir, options=opts, pure=False))
            for label, scheme, subject, targets, reps, opts, log_dir in jobs]

    def collect(self) -> dict[str, dict[str, Any]]:
        """Rows and timings per label (see the class)."""
        out: dict[str, dict[str, Any]] = {}
        for label, subject, fut in self.futures:
            done = fut.result()
            d = out.setdefault(label, {"rows": [], "worker_wall_s": 0.0, "wall_s": 0.0,
                                       "tasks": []})
            d["rows"].extend(done["result"])
            d["worker_wall_s"] += done["wall_s"]
            d["tasks"].append({"subject": subject, "trials": len(done["result"]),
                               **{k: done[k] for k in ("pid", "started_unix_s", "wall_s",
                                                       "cpu_s")}})
            d["wall_s"] = max(d["wall_s"], time.perf_counter() - self.t0)
        for d in out.values():
            d["rows"].sort(key=lambda r: (r["subject"], r["order"]))
        return out


def trials_compute(logs: Path, *, quick: bool, workers: int) -> dict[str, dict[str, Any]]:
    """:class:`TrialsJob` on a local cluster of its own (``workers`` processes)."""
    from dask.distributed import Client, LocalCluster

    from hydrohaptic.experiments.sweep import cluster_http

    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                      host="127.0.0.1", **cluster_http()) as cluster, \
            Client(cluster) as client:
        return TrialsJob(TaskFeeder(client, workers), logs, quick=quick).collect()
