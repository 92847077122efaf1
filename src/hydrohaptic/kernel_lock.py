"""One compilation of each cached numba kernel across processes started together.

numba's ``cache=True`` writes a kernel's machine code to disk once it has compiled it, and a
process that finds it there loads it (milliseconds) instead of compiling (seconds). But
processes that start together on an empty cache each miss and compile the same kernel at
the same time: on a first ``hydrohaptic demo`` its two Dask workers and itself compiled 94
kernel signatures 176 times (38 of them in two or three processes; docs/performance.md,
"``hydrohaptic demo``"). :func:`compile_once` makes a kernel's compilation hold an
exclusive lock on a file beside its cache index (``fcntl.flock``): a second process waits
for the first to compile and save, then loads its code from the cache. Where no lock can
be had (no ``fcntl``, a read-only cache folder, a holder that keeps it past
:data:`WAIT_S`) the kernel compiles as before, so a lock costs time at worst, never a
result: the machine code is the same whichever process compiles it.

A kernel that calls other locked kernels takes their locks inside its own (numba compiles
a callee while typing its caller). The locks are so taken in the order of the call graph,
which has no cycles, so no two processes can each hold a lock the other waits for.

Example
-------
A dispatcher without a cache (here: one defined where numba has no file to cache it
beside) is returned as it is:

>>> import numba
>>> twice = numba.njit(lambda x: 2 * x)
>>> compile_once(twice) is twice and twice(3) == 6
True
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

try:
    import fcntl
except ImportError:  # pragma: no cover - not on Windows
    fcntl = None  # type: ignore[assignment]

F = TypeVar("F", bound=Callable[..., Any])

#: Longest wait for another process's compilation of one kernel [s] before compiling it
#: here anyway (the longest single compilation measured: 133 s at load 16, the plant's step
#: with its callees).
WAIT_S = 600.0
#: Poll period while another process holds a kernel's lock [s].
POLL_S = 0.02

#: Lock files this process holds, with how deep (a kernel compiled again while its own
#: compilation is under way, which numba's typing of a recursive call does, holds it once).
_HELD: dict[str, int] = {}
#: Lock waits of this process: (lock file, seconds waited), for the tests and benchmarks.
WAITS: list[tuple[str, float]] = []


def lock_path(kernel: Any) -> str | None:
    """The lock file of ``kernel`` (beside its numba cache index), or None without one."""
    cache_file = getattr(getattr(kernel, "_cache", None), "_cache_file", None)
    index = getattr(cache_file, "_index_path", None)
    return None if index is None else f"{index}.lock"


@contextlib.contextmanager
def _held(path: str) -> Iterator[None]:
    """Hold the exclusive lock ``path`` (nothing where it cannot be had)."""
    if path in _HELD:
        _HELD[path] += 1
        try:
            yield
        finally:
            _HELD[path] -= 1
        return
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError:  # a read-only cache: compile unlocked
        yield
        return
    try:
        t0 = time.monotonic()
        waited = False
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                waited = True
                if time.monotonic() - t0 > WAIT_S:
                    break  # compile here anyway
                time.sleep(POLL_S)
            except OSError:  # a file system without locks
                break
        if waited:
            WAITS.append((path, time.monotonic() - t0))
        _HELD[path] = 1
        try:
            yield
        finally:
            del _HELD[path]
    finally:
        os.close(fd)  # releases the lock


def _in_cache(kernel: Any, sig: Any) -> bool:
    """Whether ``kernel``'s cache index on disk has machine code for ``sig`` (numba's own
    key: the signature, the target and the function's bytecode). False where it cannot
    tell; an entry whose data file is still being written makes numba compile unlocked."""
    try:
        cache = kernel._cache
        key = cache._index_key(sig, kernel.targetctx.codegen())
        return key in cache._cache_file._load_index()
    except Exception:  # another numba's internals: take the lock
        return False


def compile_once(kernel: F) -> F:
    """Have ``kernel`` (a numba dispatcher with ``cache=True``) compile under its lock file.

    Returns the same dispatcher, whose ``compile`` now takes the lock when neither this
    process nor the cache on disk has machine code for the signature: numba then loads it
    from the cache if another process saved it while this one waited, or compiles and
    saves it. Loading from a warm cache takes no lock. A plain function (no
    numba) or a dispatcher without a cache is returned unchanged.
    """
    path = lock_path(kernel)
    if fcntl is None or path is None:
        return kernel
    from numba.core import sigutils
    from numba.core.compiler_lock import global_compiler_lock

    compile_unlocked = kernel.compile  # type: ignore[attr-defined]
    overloads = kernel.overloads  # type: ignore[attr-defined]

    def compile_locked(sig: Any) -> Any:
        args, _ = sigutils.normalize_signature(sig)
        if tuple(args) in overloads or _in_cache(kernel, sig):
            # compiled or loaded already in this process, or on disk: numba loads it, and
            # processes loading together do not queue on the lock
            return compile_unlocked(sig)
        # numba's own (reentrant) lock first: one thread of this process at a time takes
        # file locks, so two threads never wait on each other's files
        with global_compiler_lock, _held(path):
            return compile_unlocked(sig)

    kernel.compile = compile_locked  # type: ignore[attr-defined]
    return kernel


def cached(kernel: Any) -> bool | None:
    """Whether numba's cache index of ``kernel`` (a dispatcher with ``cache=True``) holds
    machine code for its current bytecode and this machine's target, for any signature: a
    read of the index file, no compilation. None where it cannot tell (no cache, another
    numba's internals)."""
    try:
        cache = kernel._cache
        _, magic, code = cache._index_key(None, kernel.targetctx.codegen())
        index = cache._cache_file._load_index()
    except Exception:
        return None
    return any(key[1:] == (magic, code) for key in index)
