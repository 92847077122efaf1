"""``kernel_lock.compile_once``: processes that start together on an empty numba cache
compile a kernel once; the others wait for its lock and load the machine code from the
cache (the demo's Dask workers and itself compiled 38 of its 94 kernel signatures two or
three times each before)."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from hydrohaptic.hydraulics import HAVE_NUMBA

pytestmark = pytest.mark.skipif(not HAVE_NUMBA, reason="needs numba")

_KERNEL = textwrap.dedent("""
    import numba
    from hydrohaptic.kernel_lock import compile_once

    @compile_once
    @numba.njit(cache=True)
    def poly(x):
        s = 0.0
        for i in range(10):
            s = s * x + i
        return s
""")

_OTHER = textwrap.dedent("""
    import json, sys
    sys.path.insert(0, sys.argv[1])
    import kmod
    from hydrohaptic import kernel_lock
    print("ready", flush=True)
    value = kmod.poly(0.5)
    print(json.dumps({"value": value, "hits": sum(kmod.poly.stats.cache_hits.values()),
                      "misses": sum(kmod.poly.stats.cache_misses.values()),
                      "waited_s": sum(w for _, w in kernel_lock.WAITS)}))
""")


@pytest.mark.slow  # three fresh processes compiling: 17 s in the loaded default run
def test_processes_wait_for_the_one_that_compiles_and_load_its_code(tmp_path: Path) -> None:
    from hydrohaptic import kernel_lock

    (tmp_path / "kmod.py").write_text(_KERNEL)
    (tmp_path / "other.py").write_text(_OTHER)
    sys.path.insert(0, str(tmp_path))
    try:
        import kmod  # type: ignore[import-not-found]

        path = kernel_lock.lock_path(kmod.poly)
        assert path is not None and path.endswith(".nbi.lock")
        with kernel_lock._held(path):  # this process is the one compiling
            others = [subprocess.Popen([sys.executable, str(tmp_path / "other.py"),
                                        str(tmp_path)], stdout=subprocess.PIPE, text=True)
                      for _ in range(2)]
            for p in others:
                assert p.stdout is not None and p.stdout.readline().strip() == "ready"
            time.sleep(1.5)  # both are now in their first call, waiting for the lock
            value = kmod.poly(0.5)  # compiles and saves (the lock is this process's)
            assert sum(kmod.poly.stats.cache_misses.values()) == 1
        results = []
        for p in others:
            out, _ = p.communicate(timeout=120)
            assert p.returncode == 0
            results.append(json.loads(out.strip().splitlines()[-1]))
    finally:
        sys.path.remove(str(tmp_path))
        sys.modules.pop("kmod", None)
    for r in results:
        assert r["value"] == value
        # loaded from the cache this process wrote, after waiting for it: not compiled
        assert (r["misses"], r["hits"]) == (0, 1), r
        assert r["waited_s"] >= 0.5, r


def test_a_warm_cache_loads_without_the_lock(tmp_path: Path) -> None:
    from hydrohaptic import kernel_lock

    (tmp_path / "kmod.py").write_text(_KERNEL)
    (tmp_path / "other.py").write_text(_OTHER)
    sys.path.insert(0, str(tmp_path))
    try:
        import kmod  # type: ignore[import-not-found]

        kmod.poly(0.5)  # compiles and saves
        path = kernel_lock.lock_path(kmod.poly)
        assert path is not None
        with kernel_lock._held(path):  # as if a process were compiling it for another type
            p = subprocess.run([sys.executable, str(tmp_path / "other.py"), str(tmp_path)],
                               capture_output=True, text=True, timeout=60, check=True)
    finally:
        sys.path.remove(str(tmp_path))
        sys.modules.pop("kmod", None)
    r = json.loads(p.stdout.strip().splitlines()[-1])
    assert (r["misses"], r["hits"], r["waited_s"]) == (0, 1, 0), r


def test_a_plain_function_or_an_uncached_kernel_is_returned_unchanged() -> None:
    import numba

    from hydrohaptic.kernel_lock import compile_once

    def f(x: float) -> float:
        return x + 1.0

    assert compile_once(f) is f
    k = numba.njit(f)
    assert compile_once(k) is k and "compile" not in vars(k)
    assert k(1.0) == 2.0


def test_cached_reads_the_index_of_the_current_source(tmp_path: Path) -> None:
    """``cached``: False on an empty cache, True once the kernel is compiled and saved,
    False again for a changed source (numba's index is of the bytecode), None for a
    function without a cache; no compilation."""
    import importlib

    import numba

    from hydrohaptic.kernel_lock import cached

    (tmp_path / "kmod.py").write_text(_KERNEL)
    sys.path.insert(0, str(tmp_path))
    try:
        import kmod

        assert cached(kmod.poly) is False
        assert sum(kmod.poly.stats.cache_misses.values()) == 0  # the look compiled nothing
        kmod.poly(0.5)  # compiles and saves
        assert cached(kmod.poly) is True
        (tmp_path / "kmod.py").write_text(_KERNEL.replace("range(10)", "range(11)"))
        kmod = importlib.reload(kmod)
        assert cached(kmod.poly) is False
    finally:
        sys.path.remove(str(tmp_path))
        sys.modules.pop("kmod", None)
    assert cached(numba.njit(lambda x: x)) is None
    assert cached(len) is None
