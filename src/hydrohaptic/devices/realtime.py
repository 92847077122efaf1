"""Real-time priority and CPU affinity for a periodic loop, where the system permits.

:func:`apply_realtime` asks Linux for ``SCHED_FIFO`` at a priority and pins the calling
process to CPUs; what it cannot do it reports in one line (the caller prints it once) and
the process runs on as before. A ``SCHED_FIFO`` loop that sleeps between its ticks (as
:class:`~hydrohaptic.runtime.loop.MultiRateLoop` and the ECU process do) is preempted by
nothing of normal priority; the kernel's real-time throttling (95 % by default) still
leaves the rest of the system a share.
"""

from __future__ import annotations

import os
from collections.abc import Iterable


def apply_realtime(priority: int = 0, cpus: Iterable[int] | None = None,
                   pid: int = 0) -> tuple[bool, str]:
    """Try ``SCHED_FIFO`` at ``priority`` (0: leave the policy) and affinity ``cpus``.

    Returns
    -------
    (ok, line)
        ``ok`` when all that was asked for was done; ``line`` says what was done or, as a
        warning, what was not permitted and that the process runs without it.
    """
    done: list[str] = []
    failed: list[str] = []
    if priority:
        setter = getattr(os, "sched_setscheduler", None)
        if setter is None:
            failed.append("SCHED_FIFO (not on this system)")
        else:
            try:
                lo = os.sched_get_priority_min(os.SCHED_FIFO)
                hi = os.sched_get_priority_max(os.SCHED_FIFO)
                prio = min(max(int(priority), lo), hi)
                setter(pid, os.SCHED_FIFO, os.sched_param(prio))
                done.append(f"SCHED_FIFO priority {prio}")
            except (OSError, ValueError) as exc:
                failed.append(f"SCHED_FIFO priority {priority} ({exc})")
    if cpus is not None:
        want = sorted(set(int(c) for c in cpus))
        setter_aff = getattr(os, "sched_setaffinity", None)
        if setter_aff is None:
            failed.append("CPU affinity (not on this system)")
        else:
            try:
                setter_aff(pid, want)
                done.append(f"CPUs {want}")
            except (OSError, ValueError) as exc:
                failed.append(f"CPU affinity {want} ({exc})")
    if failed:
        line = ("warning: realtime: not permitted: " + "; ".join(failed)
                + ("; done: " + ", ".join(done) if done else "")
                + "; running with the normal scheduler there")
        return False, line
    return True, "realtime: " + (", ".join(done) if done else "nothing asked")
