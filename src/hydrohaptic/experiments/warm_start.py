"""The demo's first seconds on an empty numba cache: its three processes compile the
closed loop's kernels at the same time instead of one after another.

On a cold cache the demo's first cluster tasks used to find every kernel missing at once:
the torque compensation compiled the plant's kernels while the first trial's worker and
this process waited on their locks (:mod:`hydrohaptic.kernel_lock`), then the controller's,
the estimator's and the operator's were compiled by one worker while the other waited
(docs/performance.md, "``hydrohaptic demo``"). :class:`WarmStart` splits that work into
four groups of kernels that share no lock but a few small callees (:data:`GROUPS`): this
process compiles the plant's and the estimator's in a thread (:data:`HERE`), one worker the
controller's, the other the operator station's, all from the cluster's start, before the
sweep's cells (which compile nothing). Each group is compiled by calling what the demo
calls (the plant built as the demo builds it, the controller and estimator stepped on a
working pose) or, for the operator station's kernels, by compiling the signatures its call
sites pass (the same array and scalar types); ``tests/experiments/test_warm_start.py``
checks them all against a simulated trial's.

On a warm cache it does nothing: a look at the kernels' cache indexes
(:func:`hydrohaptic.kernel_lock.cached`, a few ms) finds machine code for every group, and
no task starts. Whichever process compiles a kernel, the machine code is the same, so the
demo's results are too.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

#: Kernel groups compiled at the start of a cold demo, each by one process: name -> the
#: (module, attribute) of its top-level kernels (their callees come with them).
GROUPS: dict[str, tuple[tuple[str, str], ...]] = {
    "plant": (("hydrohaptic.sim.step_kernel", "plant_step_table"),
              ("hydrohaptic.sim.step_kernel", "plant_steps_table"),
              ("hydrohaptic.sim.sensors", "_read_sensors")),
    "estimator": (("hydrohaptic.estimation.force", "_estimate_packed"),),
    "controller": (("hydrohaptic.teleop.coordinated", "coordinated_packed"),
                   ("hydrohaptic.kinematics_fast", "pose_cabin_packed")),
    "operator": (("hydrohaptic.runtime.operator_kernel", "operator_tick_kernel"),
                 ("hydrohaptic.runtime.operator_span", "operator_span_kernel")),
}

#: The groups this process compiles (in a thread); each of the others is one task on the
#: cluster. Their compile CPU in a cold demo (s, load 3-5, a probe on numba's
#: ``Dispatcher.compile``): plant 14.8 and estimator 8.3 here, controller 22.1 and operator
#: 19.6 on the workers.
HERE = ("plant", "estimator")

#: The machine the demo's trials run (its kernels' argument types are those of any machine).
MACHINE = "log-loader-215"


def kernels(group: str) -> list[Any]:
    """The top-level kernels of ``group`` (numba dispatchers; empty without numba)."""
    import importlib

    out = []
    for module, name in GROUPS[group]:
        k = getattr(importlib.import_module(module), name, None)
        if k is not None and hasattr(k, "overloads"):
            out.append(k)
    return out


def cold_groups() -> list[str]:
    """The groups of :data:`GROUPS` with a kernel that has no machine code in numba's cache
    index (for any signature: the index is of the kernel's current source); empty when
    numba is missing or its cache cannot be read (nothing is compiled ahead then)."""
    from hydrohaptic.kernel_lock import cached

    cold = []
    for group in GROUPS:
        ks = kernels(group)
        if any(cached(k) is False for k in ks):
            cold.append(group)
    return cold


def _timed(fn: Callable[[], None]) -> dict[str, Any]:
    """Run ``fn``; its wall and CPU time (this thread's) [s], process id and when it
    started (Unix time, s)."""
    import os

    started, w0, c0 = time.time(), time.perf_counter(), time.thread_time()
    fn()
    return {"wall_s": time.perf_counter() - w0, "cpu_s": time.thread_time() - c0,
            "pid": os.getpid(), "started_unix_s": started}


def compile_plant(machine: str = MACHINE) -> dict[str, Any]:
    """Compile (or load) the plant's kernels: a plant built and reset as the demo's runs
    build theirs (its construction binds the step kernels, its reset reads the sensors).
    Returns the wall and CPU time [s]."""

    def work() -> None:
        import hydrohaptic as hh
        from hydrohaptic.sim import Plant
        from hydrohaptic.sim.working_pose import working_pose

        m = hh.load_machine(machine)
        plant = Plant(m, env="none")
        plant.reset(seed=0, q=working_pose(m))

    return _timed(work)


def _station_parts(machine: str) -> tuple[Any, list[str], Any, Any]:
    """The machine, its valves (the plant's: actuators in joint order), a working pose
    (rad) and the moment-arm tables, as a machine station builds them."""
    import numpy as np

    import hydrohaptic as hh
    from hydrohaptic.estimation.endpoint import Actuators
    from hydrohaptic.sim.working_pose import working_pose

    m = hh.load_machine(machine)
    act = Actuators.from_machine(m)
    q = np.ascontiguousarray(working_pose(m), dtype=float)
    return m, list(act.names), q, act


def compile_controller(machine: str = MACHINE) -> dict[str, Any]:
    """Compile (or load) the machine station's controller and pose kernels, called as the
    station's warm-up calls them (the coordinated controller and the tool pose on a
    working pose; no plant). Returns the wall and CPU time [s]."""

    def work() -> None:
        import numpy as np

        from hydrohaptic.kinematics_fast import FastPose
        from hydrohaptic.teleop import CoordinatedController, default_valves
        from hydrohaptic.teleop.coordinated import FastCoordinated

        m, names, q, act = _station_parts(machine)
        FastCoordinated(CoordinatedController(m, default_valves(m)), names,
                        act).step_into(q, [0.0, 0.0, 0.0], np.zeros(len(names)))
        FastPose(m).tip_cabin(q)

    return _timed(work)


def compile_estimator(machine: str = MACHINE) -> dict[str, Any]:
    """Compile (or load) the quasi-static force estimator's kernel, called as the
    station's warm-up calls it (pressures in valve order; no plant). Returns the wall and
    CPU time [s]."""

    def work() -> None:
        import numpy as np

        from hydrohaptic.estimation.force import QuasiStaticForce

        m, names, q, _ = _station_parts(machine)
        p = np.full(len(names), 1e6)  # chamber pressures [Pa]
        QuasiStaticForce(m, names, 0.01).warm_up(q, p, p)

    return _timed(work)


def operator_signatures() -> list[tuple[Any, tuple[Any, ...]]]:
    """The operator station's kernels with the argument types their call sites pass
    (:meth:`CompiledOperatorPath.tick
    <hydrohaptic.runtime.operator_kernel.CompiledOperatorPath.tick>`, :meth:`OperatorSpan.run
    <hydrohaptic.runtime.operator_span.OperatorSpan.run>`): arrays of the same dtypes and
    layouts, Python ints and floats."""
    import numba
    import numpy as np

    from hydrohaptic.operator.perception import FloatDelay
    from hydrohaptic.runtime import operator_span as span
    from hydrohaptic.runtime.operator_kernel import L_END, layout, operator_tick_kernel

    L = layout(3)
    W = np.zeros(int(L[L_END]))
    O = np.zeros(8)  # noqa: E741 (the kernel's name for it)
    ring = FloatDelay(0.1, 0.01).ring_view
    normals = np.zeros((4, 3))
    S = np.zeros(4)
    i_noise, m, k0, base, kind = 0, 1, 0, 0.001, span.KIND_FORCE_TARGET

    def sig(*args: Any) -> tuple[Any, ...]:
        return tuple(numba.typeof(a) for a in args)

    return [(operator_tick_kernel, sig(W, L)),
            (span.operator_span_kernel,
             sig(W, L, O, ring, normals, i_noise, S, m, k0, base, kind))]


def compile_operator() -> dict[str, Any]:
    """Compile (or load) the operator station's kernels for the signatures of
    :func:`operator_signatures`. Returns the wall and CPU time [s]."""

    def work() -> None:
        for kernel, sig in operator_signatures():
            kernel.compile(sig)

    return _timed(work)


#: Where each group is compiled: this process's thread or a worker's task.
COMPILERS: dict[str, Callable[[], dict[str, Any]]] = {
    "plant": compile_plant, "estimator": compile_estimator,
    "controller": compile_controller, "operator": compile_operator}


class WarmStart:
    """A thread of this process that looks for cold groups (:func:`cold_groups`, unless
    ``groups`` is given) and, if there are any, compiles those of :data:`HERE` itself and
    submits each of the others as one task (``submit``: ``client.submit`` or a
    :class:`~hydrohaptic.experiments.demo_tasks.TaskFeeder`'s, so that the demo's later
    tasks go to a worker once it is free; pinned to distinct workers of ``client`` where
    there are enough). With no ``client`` it compiles every cold group itself. It starts
    at once and returns: the caller goes on (the demo's sweep); on a warm cache the thread
    ends after the look. :meth:`result` waits for it all and says what ran where."""

    def __init__(self, client: Any | None, groups: list[str] | None = None,
                 submit: Callable[..., Any] | None = None) -> None:
        self.groups: list[str] = []
        self._client = client
        self._submit = submit if submit is not None else getattr(client, "submit", None)
        self._wanted = groups
        self._done: dict[str, dict[str, Any]] = {}
        self._futures: dict[str, Any] = {}
        self._submitted = threading.Event()
        self._thread = threading.Thread(target=self._run, name="warm-start", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            self._look_and_submit()
        finally:
            self._submitted.set()
        for g in self.groups:
            if g in self._futures or g in self._done:
                continue
            try:
                self._done[g] = COMPILERS[g]()
            except Exception as exc:
                self._done[g] = {"error": f"{type(exc).__name__}: {exc}"}

    def wait_submitted(self, timeout_s: float = 60.0) -> None:
        """Wait until the look is done and the workers' groups are submitted (so that tasks
        submitted after them queue behind them), at most ``timeout_s``."""
        self._submitted.wait(timeout_s)

    def _look_and_submit(self) -> None:
        try:
            self.groups = cold_groups() if self._wanted is None else list(self._wanted)
        except Exception as exc:  # the run compiles what it calls, as without this
            self._done["look"] = {"error": f"{type(exc).__name__}: {exc}"}
            return
        remote = ([g for g in self.groups if g not in HERE]
                  if self._client is not None and self._submit is not None else [])
        if remote:
            try:
                addrs = sorted(self._client.scheduler_info()["workers"])  # type: ignore[union-attr]
            except Exception:  # no view of the workers: let the scheduler place them
                addrs = []
            for i, g in enumerate(remote):
                pin = ({"workers": [addrs[i]], "allow_other_workers": True}
                       if len(addrs) >= len(remote) else {})
                try:
                    self._futures[g] = self._submit(  # type: ignore[misc]
                        COMPILERS[g], pure=False, **pin)
                except Exception as exc:  # a closed client: the run compiles it
                    self._done[g] = {"error": f"{type(exc).__name__}: {exc}"}

    def result(self) -> dict[str, Any]:
        """Wait for every group; ``{"cold_groups": [...], "groups": {group: {"pid",
        "started_unix_s", "wall_s", "cpu_s"} or {"error"}}}``."""
        self._thread.join()
        for g, fut in self._futures.items():
            try:
                self._done[g] = fut.result()
            except Exception as exc:
                self._done[g] = {"error": f"{type(exc).__name__}: {exc}"}
        return {"cold_groups": list(self.groups), "groups": dict(self._done)}
