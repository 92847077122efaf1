"""The two CLI stations as processes on loopback (wall clock, a few seconds)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np

from hydrohaptic.datalog import read_log


def _port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return int(port)


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-c", "from hydrohaptic.cli import main; main()", *args]


def test_invalid_config_exits_before_any_bus(tmp_path):
    for args in (["machine-station", "--plant", "warp"],
                 ["operator-station", "--scheme", "nonsense"]):
        r = subprocess.run(_cli(*args, "--duration", "1"), capture_output=True, text=True,
                           timeout=60)
        assert r.returncode == 2, (args, r.stderr)
        assert "error" in r.stderr


def _reader(proc: subprocess.Popen, lines: list[str]) -> threading.Thread:
    def run() -> None:
        for line in proc.stderr:  # type: ignore[union-attr]
            lines.append(line)

    th = threading.Thread(target=run, daemon=True)
    th.start()
    return th


def _wait_for(lines: list[str], text: str, timeout: float) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if any(text in ln for ln in lines):
            return
        time.sleep(0.05)
    raise AssertionError(f"no {text!r} in {lines}")


def test_operator_sigstop_then_stops_machine_log_shows_watchdog(tmp_path):
    port = _port()
    mlog = tmp_path / "machine.mcap"
    m = subprocess.Popen(_cli("machine-station", "--listen", f"127.0.0.1:{port}",
                              "--duration", "20", "--log", str(mlog)),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    _reader(m, lines)
    _wait_for(lines, "station_start", 30)
    o = subprocess.Popen(_cli("operator-station", "--connect", f"127.0.0.1:{port}",
                              "--duration", "4", "--log", str(tmp_path / "op.mcap")),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for(lines, "armed", 30)
    time.sleep(1.0)
    os.kill(o.pid, signal.SIGSTOP)  # the operator hangs for 1 s
    time.sleep(1.0)
    os.kill(o.pid, signal.SIGCONT)
    out_o, err_o = o.communicate(timeout=30)
    assert o.returncode == 0, err_o
    time.sleep(0.5)
    m.send_signal(signal.SIGINT)
    out_m, _ = m.communicate(timeout=30)
    assert m.returncode == 0, "".join(lines)
    summary = json.loads(out_m)
    # SIGSTOP, then the operator's end (a loaded VM may stall a process past 200 ms too)
    assert summary["counts"]["watchdog"] >= 2, lines
    log = read_log(mlog)
    ev = log.events()
    trips = [e["t"] for e in ev if e["kind"] == "watchdog"]
    u = log.topic("/machine/valve_cmd")
    moving = np.abs(u["u"]).max(axis=1) > 1e-4
    assert moving[u["t"] < trips[0]].any()  # the valves moved before the first trip
    for t_trip in trips:
        after = (u["t"] > t_trip + 0.01) & (u["t"] < t_trip + 0.3)
        assert after.any() and not moving[after].any()
    # after SIGCONT the operator still holds enable: no resume without re-enabling
    assert not moving[u["t"] > trips[0] + 0.01].any()
    kinds = [e["kind"] for e in ev]
    assert kinds.count("armed") == 1 and "link_restored" in kinds
