"""``experiments.warm_start``: on a cold numba cache the demo's three processes compile the
closed loop's kernel groups at once (the plant's and the estimator's here, the controller's
and the operator's on one worker each, before any later task); on a warm cache nothing
starts; a group compiled ahead is loaded, not compiled, by the run; the signatures compiled
ahead are those a simulated trial calls."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import threading
from pathlib import Path
from typing import Any

import pytest

from hydrohaptic.experiments import warm_start
from hydrohaptic.experiments.demo_tasks import TaskFeeder
from hydrohaptic.hydraulics import HAVE_NUMBA

pytestmark = pytest.mark.skipif(not HAVE_NUMBA, reason="needs numba")


class _Future:
    """A Dask future's face: done when :meth:`finish` is called."""

    def __init__(self, fn: Any) -> None:
        self.fn = fn
        self._callbacks: list[Any] = []
        self._value: Any = None
        self._done = threading.Event()

    def finish(self) -> None:
        self._value = self.fn()
        self._done.set()
        for cb in self._callbacks:
            cb(self)

    def result(self) -> Any:
        assert self._done.wait(10.0)
        return self._value

    def add_done_callback(self, cb: Any) -> None:
        self._callbacks.append(cb)


class _Client:
    """Records submissions (function, keywords); two workers."""

    def __init__(self) -> None:
        self.submitted: list[tuple[Any, dict[str, Any], _Future]] = []

    def scheduler_info(self) -> dict[str, Any]:
        return {"workers": {"tcp://127.0.0.1:2": {}, "tcp://127.0.0.1:1": {}}}

    def submit(self, fn: Any, *args: Any, **kwargs: Any) -> _Future:
        fut = _Future(lambda: fn(*args))
        self.submitted.append((fn, kwargs, fut))
        return fut


@pytest.fixture()
def recorded(monkeypatch: pytest.MonkeyPatch) -> list[tuple[str, str]]:
    """COMPILERS replaced by recorders of (group, thread name)."""
    calls: list[tuple[str, str]] = []

    def recorder(group: str) -> Any:
        def fn() -> dict[str, Any]:
            calls.append((group, threading.current_thread().name))
            return {"pid": os.getpid(), "started_unix_s": 0.0, "wall_s": 0.0, "cpu_s": 0.0}
        return fn

    monkeypatch.setattr(warm_start, "COMPILERS", {g: recorder(g) for g in warm_start.GROUPS})
    return calls


def test_nothing_starts_when_every_group_is_in_the_cache(
        monkeypatch: pytest.MonkeyPatch, recorded: list[tuple[str, str]]) -> None:
    monkeypatch.setattr(warm_start, "cold_groups", lambda: [])
    client = _Client()
    ws = warm_start.WarmStart(client)
    ws.wait_submitted()
    assert ws.result() == {"cold_groups": [], "groups": {}}
    assert client.submitted == [] and recorded == []


def test_cold_groups_split_between_this_process_and_two_workers(
        monkeypatch: pytest.MonkeyPatch, recorded: list[tuple[str, str]]) -> None:
    monkeypatch.setattr(warm_start, "cold_groups", lambda: list(warm_start.GROUPS))
    client = _Client()
    ws = warm_start.WarmStart(client)
    ws.wait_submitted()
    remote = [g for g in warm_start.GROUPS if g not in warm_start.HERE]
    assert len(client.submitted) == len(remote) == 2
    pinned = [kw["workers"] for _, kw, _ in client.submitted]
    assert sorted(w for ws_ in pinned for w in ws_) == ["tcp://127.0.0.1:1",
                                                        "tcp://127.0.0.1:2"]
    assert all(kw["allow_other_workers"] for _, kw, _ in client.submitted)
    for _, _, fut in client.submitted:  # the workers run them
        fut.finish()
    out = ws.result()
    assert out["cold_groups"] == list(warm_start.GROUPS)
    assert set(out["groups"]) == set(warm_start.GROUPS)
    # this process's groups in the warm-start thread (the demo's main thread goes on)
    here = {g: name for g, name in recorded if g in warm_start.HERE}
    assert here == {g: "warm-start" for g in warm_start.HERE}
    assert sorted(g for g, name in recorded if name != "warm-start") == sorted(remote)


def test_later_tasks_wait_for_a_worker_the_warm_start_frees(
        monkeypatch: pytest.MonkeyPatch, recorded: list[tuple[str, str]]) -> None:
    """Through the demo's feeder the compiling tasks hold both slots: the compensation
    submitted after them goes out only when one ends (it used to be placed behind a
    compiling task on one worker while the other, done, had nothing to do)."""
    monkeypatch.setattr(warm_start, "cold_groups", lambda: list(warm_start.GROUPS))
    client = _Client()
    feeder = TaskFeeder(client, 2)
    ws = warm_start.WarmStart(client, submit=feeder.submit)
    ws.wait_submitted()
    later = feeder.submit(lambda: "compensation")
    assert len(client.submitted) == 2  # only the two warm-start tasks
    client.submitted[1][2].finish()
    assert len(client.submitted) == 3 and not later.done()  # sent, not yet run
    client.submitted[2][2].finish()
    assert later.result() == "compensation"
    client.submitted[0][2].finish()
    assert set(ws.result()["groups"]) == set(warm_start.GROUPS)


def _python(code: str, cache: Path) -> dict[str, Any]:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache / "numba"),
           "HYDROHAPTIC_CACHE_DIR": str(cache / "hh")}
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env=env,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])  # type: ignore[no-any-return]


@pytest.mark.slow  # compiles the estimator's kernel on an empty cache: ~10 s of CPU
def test_a_group_compiled_ahead_is_loaded_not_compiled_by_the_run(tmp_path: Path) -> None:
    first = _python("""
        import json
        from hydrohaptic.experiments import warm_start as w
        cold = w.cold_groups()
        out = w.WarmStart(None, groups=["estimator"]).result()
        print(json.dumps({"cold": cold, "after": w.cold_groups(), "out": out}))
    """, tmp_path)
    assert first["cold"] == list(warm_start.GROUPS)  # an empty cache: every group
    assert "error" not in first["out"]["groups"]["estimator"], first
    assert first["after"] == [g for g in warm_start.GROUPS if g != "estimator"]
    # a new process: the estimator as a machine station calls it loads the machine code
    run = _python("""
        import json
        import numpy as np
        import hydrohaptic as hh
        from hydrohaptic.estimation.endpoint import Actuators
        from hydrohaptic.estimation.force import QuasiStaticForce, _estimate_packed
        from hydrohaptic.sim.working_pose import working_pose
        from hydrohaptic.experiments import warm_start as w
        m = hh.load_machine("excavator-20t")
        names = list(Actuators.from_machine(m).names)
        est = QuasiStaticForce(m, names, 0.01)
        p = np.full(len(names), 5e6)
        est.update(np.ascontiguousarray(working_pose(m), dtype=float), p, p)
        print(json.dumps({"cold": w.cold_groups(),
                          "hits": sum(_estimate_packed.stats.cache_hits.values()),
                          "misses": sum(_estimate_packed.stats.cache_misses.values())}))
    """, tmp_path)
    assert "estimator" not in run["cold"]
    assert (run["hits"], run["misses"]) == (1, 0), run


_SIGNATURES = """
    def signatures():
        from hydrohaptic.experiments import warm_start as w
        return {g: {k.py_func.__qualname__: sorted(str(s) for s in k.signatures)
                    for k in w.kernels(g)} for g in w.GROUPS}
"""


@pytest.mark.slow  # a trial and the warm start in two processes (~10 s warm, minutes cold)
def test_the_signatures_compiled_ahead_are_those_of_a_trial() -> None:
    """Every kernel of every group: the signatures a demo trial calls (in a process of its
    own) equal those the warm start compiles (in another): none missed, none extra."""
    def run(code: str) -> dict[str, Any]:  # the suite's numba cache
        src = textwrap.dedent(_SIGNATURES) + textwrap.dedent(code)
        out = subprocess.run([sys.executable, "-c", src], capture_output=True, text=True,
                             timeout=900)
        assert out.returncode == 0, out.stderr[-3000:]
        return json.loads(out.stdout.strip().splitlines()[-1])  # type: ignore[no-any-return]

    trial = run("""
        import json
        from hydrohaptic.experiments.trials import run_trials
        from hydrohaptic.experiments.warm_start import MACHINE
        run_trials(MACHINE, "rate-stiffness", ["expert"], [10e3], 1, trial_time=1.0,
                   options={"K_r": 0.1})
        print(json.dumps(signatures()))
    """)
    ahead = run("""
        import json
        from hydrohaptic.experiments import warm_start as w
        out = w.WarmStart(None, groups=list(w.GROUPS)).result()
        assert not any("error" in r for r in out["groups"].values()), out
        print(json.dumps(signatures()))
    """)
    assert ahead == trial
    assert all(sigs for group in trial.values() for sigs in group.values()), trial
