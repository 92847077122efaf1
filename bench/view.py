"""The live view's cost to the 1 kHz loop: step time with and without the page connected.

One process, one run: a :class:`hydrohaptic.view.session.LiveSession` (both stations and
the simulated excavator on the block, machine at rest) with its :class:`ViewServer`, in
four phases of ``--seconds`` each: no page; the 30 Hz stream read by a plain WebSocket
client in this process (the server's own share of the cost); the page open in headless
Chromium on the same machine (a second WebSocket reader when Chromium is absent); no page
again. For each
phase: p50/p99/max of the tick's execution time (all tasks of both stations), overruns,
and the stream rate the server achieved. Prints JSON.

    python bench/view.py [--seconds 10] [--browser-cpu 1]

``--browser-cpu N`` runs Chromium on CPU N only and this process (the loop, the server) on
the other CPUs: the page then stands for an operator's browser on its own computer, which
is how a live session is used; without it the browser competes for the loop's cores.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

from hydrohaptic.view.live import SWITCH_INTERVAL
from hydrohaptic.view.server import ViewServer
from hydrohaptic.view.session import LiveSession, SessionConfig

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--window-size=1400,1000"]


def phase(session: LiveSession, server: ViewServer, seconds: float) -> dict[str, float]:
    k0, f0 = session.n_ticks, server.frames_sent
    o0 = session.loop.stats.overruns if session.loop else 0
    t0 = time.perf_counter()
    time.sleep(seconds)
    wall = time.perf_counter() - t0
    st = session.step_times(k0, session.n_ticks)
    return {"wall_s": wall, "ticks": int(st.size),
            "step_p50_us": float(np.percentile(st, 50) * 1e6),
            "step_p99_us": float(np.percentile(st, 99) * 1e6),
            "step_max_us": float(st.max() * 1e6),
            "overruns": (session.loop.stats.overruns if session.loop else 0) - o0,
            "clients": server.clients,
            "stream_hz": (server.frames_sent - f0) / wall / max(1, server.clients)}


def ws_reader(server: ViewServer, stop: threading.Event) -> None:
    from websockets.sync.client import connect

    with connect(server.ws_url, origin=server.origin) as ws:  # the page's token and origin
        while not stop.is_set():
            ws.recv(timeout=5)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--browser-cpu", type=int, default=None,
                    help="run Chromium on this CPU only and the session on the others")
    args = ap.parse_args()
    cpus = sorted(os.sched_getaffinity(0))
    if args.browser_cpu is not None:
        if args.browser_cpu not in cpus or len(cpus) < 2:
            ap.error(f"--browser-cpu must be one of {cpus} and leave another CPU free")
        os.sched_setaffinity(0, [c for c in cpus if c != args.browser_cpu])
    sys.setswitchinterval(SWITCH_INTERVAL)  # as run_live_session does
    session = LiveSession(SessionConfig())
    server = ViewServer(session, port=0, rate=30.0)
    server.start()
    session.start()
    time.sleep(2.0)  # warm-up
    out: dict[str, object] = {"machine": platform.processor() or platform.machine(),
                              "cpus": os.cpu_count(), "python": platform.python_version(),
                              "browser_cpu": args.browser_cpu,
                              "session_cpus": sorted(os.sched_getaffinity(0))}
    out["no_page"] = phase(session, server, args.seconds)
    # the same stream to a plain WebSocket reader: the server's share alone
    stop_r = threading.Event()
    threading.Thread(target=ws_reader, args=(server, stop_r), daemon=True).start()
    time.sleep(1.0)
    out["stream_reader"] = phase(session, server, args.seconds)
    stop_r.set()
    time.sleep(1.0)
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    stop = threading.Event()
    proc = None
    with tempfile.TemporaryDirectory() as profile:
        if exe is not None:
            client = "headless chromium"
            cmd = [exe, *FLAGS, f"--user-data-dir={profile}", server.url]
            pin = args.browser_cpu

            def to_browser_cpu() -> None:
                if pin is not None:
                    os.sched_setaffinity(0, [pin])

            proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                    preexec_fn=to_browser_cpu)  # noqa: PLW1509
        else:
            client = "websocket reader (chromium absent)"
            threading.Thread(target=ws_reader, args=(server, stop), daemon=True).start()
        t_end = time.monotonic() + 30.0
        while server.clients == 0 and time.monotonic() < t_end:
            time.sleep(0.05)
        time.sleep(1.0)  # page loaded and drawing
        out["page"] = phase(session, server, args.seconds)
        out["page"]["client"] = client  # type: ignore[index]
        if proc is not None:
            proc.terminate()
            proc.wait(10)
        stop.set()
        time.sleep(1.0)
    out["no_page_again"] = phase(session, server, args.seconds)
    server.stop()
    session.stop()
    a, b, c = (out[k]["step_p99_us"] for k in ("no_page", "page", "no_page_again"))  # type: ignore[index]
    out["p99_ratio_page_vs_no_page"] = b / (0.5 * (a + c))
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
