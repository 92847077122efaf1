"""Fault figures of the live runtime at full count (issue 8, item 5); JSON on stdout.

Sections (all on 127.0.0.1, every loop bounded by a count):

* ``loss`` — both stations in simulated time, 30 % random loss of every operator datagram
  for 10 s: watchdog trips, non-finite valve commands, whether the valves moved.
* ``blackout`` — 100 runs of a 1 s blackout of the operator's link in simulated time
  (``runtime.loop``'s tick schedule, the same tasks as the wall-clock loop), each at a
  random phase of the 10 ms control period, the handle re-armed (enable released,
  centred, pressed) between runs so that the valves move before every blackout: time
  from the blackout's start to the watchdog trip and to neutral valves at the plant.
* ``udp_fuzz`` — 1e5 fuzzed datagrams into the full machine station's receive path
  (socket -> ``MachineStation.base_tick`` -> safety gate) while a live operator keeps
  the machine moving: random bytes, single-bit flips of the operator's own frames,
  replays, wrong session, wrong type, wrong source, foreign hellos. Every class is
  rejected for a known reason; the counts are compared exactly.
* ``can_fuzz`` — 1e5 fuzzed frames over python-can's virtual bus into ``CanMachine`` and
  1e5 into ``SimulatedEcu``: random ids/DLC/bytes, single-bit flips of valid frames
  (bad MAC), replays (stale freshness).
* ``invalid_config`` — the CLI with bad settings: exit code, no log file, no datagram.
* ``live`` (``--live``) — both CLI stations as processes: SIGSTOP of the operator for 1 s,
  its exit, then SIGKILL of the machine station; and five machine stations SIGKILLed at
  staggered times: how much of the log was lost.
* ``loop`` — 1 kHz period error (``bench/runtime.py``'s measurement).

    .venv/bin/python bench/reliability.py [--quick] [--live] [--only SECTION ...]

Soft real time: a Python process on a general-purpose OS, here a shared VM.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import random
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from hydrohaptic.runtime.harness import StationPair
from hydrohaptic.runtime.link import Impairment
from hydrohaptic.runtime.protocol import Command, Feedback, Hello, HelloAck, encode

BASE = 0.001
FRAME_REASONS = ("too_short", "too_long", "bad_length", "bad_magic", "bad_crc",
                 "bad_version", "bad_type", "bad_payload", "bad_frame")


def Pair(impairment: Impairment | None = None) -> StationPair:
    """Both stations on loopback in simulated time, link impairments on that clock too."""
    return StationPair(impairment=impairment)


# ---------------------------------------------------------------------------- sections


def loss(duration: float = 10.0, p: float = 0.3) -> dict[str, Any]:
    pair = Pair(Impairment(loss=p, seed=3))
    pair.run(duration)
    u = np.array([u for _, u in pair.device.applied])
    out = {"loss": p, "duration_s": duration, "watchdog_trips": pair.count("watchdog"),
           "non_finite_valve_commands": int((~np.isfinite(u)).any(axis=1).sum()),
           "max_abs_u": float(np.abs(u).max()),
           "datagrams_dropped": pair.operator.link.impairment.dropped}  # type: ignore[union-attr]
    pair.close()
    out["ok"] = out["watchdog_trips"] == 0 and out["non_finite_valve_commands"] == 0 \
        and out["max_abs_u"] > 1e-3
    return out


def blackout(runs: int = 100, seed: int = 11) -> dict[str, Any]:
    pair = Pair(Impairment(seed=1))
    rng = random.Random(seed)
    wd = pair.machine.cfg.safety.watchdog
    period = pair.machine.cfg.control_period
    pair.run(1.5)
    trip_lat, neutral_lat, moved_before = [], [], 0
    for _ in range(runs):
        pair.run(rng.randrange(10) * BASE)  # random phase of the control period
        t0 = pair.now()
        before = [u for t, u in pair.device.applied if t0 - 0.1 <= t < t0]
        moved_before += any(np.any(u != 0.0) for u in before)
        n0 = len(pair.device.applied)
        pair.operator.link.blackout(1.0)  # type: ignore[union-attr]
        pair.run(1.0)
        trips = [t for t, k, _ in pair.machine.events if k == "watchdog" and t >= t0]
        trip_lat.append(trips[0] - t0 if trips else float("inf"))
        applied = pair.device.applied[n0:]
        nonzero = [t for t, u in applied if np.any(u != 0.0)]
        # neutral from the first tick after the last non-zero command to the blackout's end
        neutral_lat.append((nonzero[-1] + BASE - t0) if nonzero else 0.0)
        pair.rearm()
        pair.run(0.4)
    pair.close()
    limit = wd + period
    ok = sum(1 for a, b in zip(trip_lat, neutral_lat, strict=True)
             if a <= limit + 1e-9 and b <= limit + 1e-9)
    return {"runs": runs, "limit_s": limit, "within_limit": ok, "moved_before": moved_before,
            "trip_after_blackout_s": {"min": min(trip_lat), "median": statistics.median(trip_lat),
                                      "max": max(trip_lat)},
            "neutral_after_blackout_s": {"min": min(neutral_lat),
                                         "median": statistics.median(neutral_lat),
                                         "max": max(neutral_lat)},
            "ok": ok == runs and moved_before == runs}


def udp_fuzz(n: int = 100_000, per_tick: int = 10, seed: int = 7) -> dict[str, Any]:
    pair = Pair()
    pair.run(1.5)
    ms, op = pair.machine, pair.operator
    assert ms.link is not None and op.link is not None
    rng = random.Random(seed)
    sess = op.session
    target = ms.link.address
    sock_a = op.link.sock  # the paired operator's own address
    sock_b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # another source
    sock_b.bind(("127.0.0.1", 0))
    last_raw: list[bytes] = []
    orig_send = op.link.send

    def recording_send(data: bytes, addr: Any) -> None:
        last_raw[:] = [data]
        orig_send(data, addr)

    op.link.send = recording_send  # type: ignore[method-assign]
    accepted = [0, 0]  # accepted, rejected by the safety gate
    orig_receive = ms.safety.receive

    def counting_receive(raw: bytes, addr: Any, t: float) -> Any:
        acc = orig_receive(raw, addr, t)
        accepted[0 if acc is not None else 1] += 1
        return acc

    ms.safety.receive = counting_receive  # type: ignore[method-assign]
    classes = ("random", "bitflip", "replay", "wrong_session", "wrong_type",
               "wrong_source", "foreign_hello")
    sent = dict.fromkeys(classes, 0)
    counts0 = dict(ms.safety.counts)
    trips0 = pair.count("watchdog")
    rx0, op_sent0 = ms.link.received, op.link.sent
    n_done = [0]
    u_during: list[float] = []

    def inject(t: float) -> None:
        for _ in range(min(per_tick, n - n_done[0])):
            c = rng.choice(classes)
            sock = sock_a
            if c == "random":
                raw = rng.randbytes(rng.randrange(0, 600))
            elif c in ("bitflip", "replay"):
                b = bytearray(last_raw[0])
                if c == "bitflip":
                    b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
                raw = bytes(b)
            elif c == "wrong_session":
                raw = encode(Command(v=(0.5, 0, 0), enable=True),
                             session=sess ^ rng.randrange(1, 2**32), seq=2**31, t=t,
                             counter=rng.randrange(256))
            elif c == "wrong_type":  # a machine-to-operator frame sent to the machine
                msg = (Feedback(state=0, f_e=(0.0, 0.0, 0.0), force_source=0, p_tip=(0.0, 0.0, 0.0))
                       if rng.random() < 0.5 else HelloAck("x", 4, 100.0))
                raw = encode(msg, session=sess, seq=2**31, t=t, counter=0)
            elif c == "wrong_source":
                sock = sock_b
                raw = encode(Command(v=(0.5, 0, 0), enable=True), session=sess, seq=2**31,
                             t=t, counter=rng.randrange(256))
            else:
                sock = sock_b
                raw = encode(Hello("intruder"), session=rng.randrange(2**32), seq=1, t=t,
                             counter=0)
            sock.sendto(raw, target)
            sent[c] += 1
            n_done[0] += 1
        u_during.append(float(np.abs(ms.u).max()))

    t_start = time.perf_counter()
    ticks = 0
    while n_done[0] < n and ticks < 10 * n:  # bounded
        pair.run(BASE, before_machine=inject)
        ticks += 1
    pair.run(0.05)  # let the last datagrams in
    wall = time.perf_counter() - t_start
    sock_b.close()
    c = {k: v - counts0.get(k, 0) for k, v in ms.safety.counts.items()}
    genuine = op.link.sent - op_sent0

    def rej(*reasons: str) -> int:
        return sum(c.get(f"rejected:{r}", 0) for r in reasons)

    expect = {
        "frame_level (random + bitflip)": (rej(*FRAME_REASONS), sent["random"] + sent["bitflip"]),
        "replay -> duplicate/reordered": (rej("duplicate", "reordered"), sent["replay"]),
        "wrong_session": (rej("wrong_session"), sent["wrong_session"]),
        "wrong_type -> unexpected_type": (rej("unexpected_type"), sent["wrong_type"]),
        "wrong_source": (rej("wrong_source"), sent["wrong_source"]),
        "foreign_hello -> pairing_refused": (rej("pairing_refused"), sent["foreign_hello"]),
        "total rejected": (c.get("rejected", 0), n),
        "received by the station": (ms.link.received - rx0, n + genuine),
        "accepted = operator's genuine frames": (accepted[0], genuine),
    }
    out = {"datagrams": n, "sent_per_class": sent, "genuine_operator_frames": genuine,
           "checks": {k: {"counted": a, "expected": b, "exact": a == b}
                      for k, (a, b) in expect.items()},
           "watchdog_trips_during": pair.count("watchdog") - trips0,
           "valves_moving_during_fraction": float(np.mean(np.array(u_during) > 1e-4)),
           "plant_rejected_commands": ms.device.plant.rejected_commands,  # type: ignore[attr-defined]
           "wall_s": wall}
    pair.close()
    out["ok"] = all(v["exact"] for v in out["checks"].values()) \
        and out["watchdog_trips_during"] == 0 and out["plant_rejected_commands"] == 0
    return out


_chan = itertools.count()


def can_fuzz(n: int = 100_000, seed: int = 2) -> dict[str, Any]:
    """Three phases per receiver, each with an exact expectation.

    40 % single-bit flips of valid (secured) frames (all ``bad_mac``); 40 % as 20 % valid
    frames each followed at once by its replay (a fresh sender: the valid ones step the
    freshness by 1 and are accepted, every replay is ``stale_freshness``); 20 % random
    ids/DLC/bytes (accepted + rejected = sent, every rejection counted under a reason).
    """
    import can

    from hydrohaptic.devices.can_bus import CanCodec, CanMachine, SimulatedEcu

    key, session = bytes(range(32)), b"bench-run-nonce!"
    rng = random.Random(seed)
    ids = [0x100, 0x101, 0x200, 0x201, 0x210, 0x211, 0x220, 0x221, 0x300, 0x123, 0x7FF]
    n_flip, n_pairs = int(0.4 * n), int(0.2 * n)
    n_rand = n - n_flip - 2 * n_pairs
    out: dict[str, Any] = {}
    for target in ("CanMachine", "SimulatedEcu"):
        ch = f"fuzz{next(_chan)}"
        tx = can.Bus(interface="virtual", channel=ch)
        rx_bus = can.Bus(interface="virtual", channel=ch)
        if target == "CanMachine":
            dev: Any = CanMachine("excavator-20t", bus=rx_bus, clock=lambda: 0.0, key=key,
                                  session=session)
            dev.open()
            names = ["JOINTS_A", "P_HEAD_A", "P_ROD_A", "ECU_STATUS"]
        else:
            dev = SimulatedEcu("excavator-20t", rx_bus, key, session)
            names = ["VALVE_CMD_A"]
        db = CanCodec(key, session).db
        zeros = {nm: {sg.name: 0.0 for sg in db.get_message_by_name(nm).signals
                      if sg.name not in ("FRESHNESS", "MAC")} for nm in names}

        def drain(dev: Any = dev, target: str = target) -> None:
            if target == "CanMachine":
                dev.read()
            else:
                dev.step()

        def send(frames: list[tuple[int, bytes]], tx: Any = tx, drain: Any = drain) -> None:
            for k in range(0, len(frames), 500):  # the receivers drain <= 1000 per call
                for fid, data in frames[k:k + 500]:
                    tx.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False,
                                        is_fd=len(data) > 8))
                drain()

        def snapshot(dev: Any = dev) -> tuple[int, dict[str, int]]:
            return dev.rejected, dict(dev.counts)

        t_start = time.perf_counter()
        phases: dict[str, Any] = {}
        sender = CanCodec(key, session)
        flips = []
        for _ in range(n_flip):
            nm = rng.choice(names)
            fid, good = sender.encode(nm, zeros[nm])
            b = bytearray(good)
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
            flips.append((int(fid), bytes(b)))
        r0, c0 = snapshot()
        send(flips)
        r1, c1 = snapshot()
        phases["bitflip"] = {"sent": n_flip, "rejected": r1 - r0,
                             "bad_mac": c1.get("bad_mac", 0) - c0.get("bad_mac", 0)}
        phases["bitflip"]["exact"] = phases["bitflip"]["rejected"] == n_flip \
            == phases["bitflip"]["bad_mac"]
        fresh = CanCodec(key, session)
        pairs = []
        for _ in range(n_pairs):
            nm = rng.choice(names)
            fid, good = fresh.encode(nm, zeros[nm])
            pairs += [(int(fid), good), (int(fid), good)]
        send(pairs)
        r2, c2 = snapshot()
        frozen = c2.get("stale_freshness", 0) - c1.get("stale_freshness", 0)
        # the ECU rejects (counts) well-formed frames that are not valve commands
        phases["valid_then_replay"] = {"sent": 2 * n_pairs, "rejected": r2 - r1,
                                       "stale_freshness": frozen,
                                       "exact": r2 - r1 == n_pairs == frozen}
        ig0 = dev.ignored
        rand = []
        for _ in range(n_rand):
            rand.append((rng.choice(ids), rng.randbytes(rng.choice((0, 8, 24, 24, 24)))))
        send(rand)
        r3, c3 = snapshot()
        ignored = dev.ignored - ig0  # ids this end sends itself
        phases["random"] = {"sent": n_rand, "rejected": r3 - r2, "ignored_own_ids": ignored,
                            "accepted": n_rand - (r3 - r2) - ignored,
                            "by_reason": {k: v - c2.get(k, 0) for k, v in sorted(c3.items())
                                          if v - c2.get(k, 0)}}
        wall = time.perf_counter() - t_start
        res: dict[str, Any] = {"frames": n, "phases": phases, "rejected": dev.rejected,
                               "counts": dict(sorted(dev.counts.items())),
                               "counts_sum_equals_rejected":
                                   sum(dev.counts.values()) == dev.rejected,
                               "wall_s": wall}
        ok = res["counts_sum_equals_rejected"] and phases["bitflip"]["exact"] \
            and phases["valid_then_replay"]["exact"]
        if target == "CanMachine":
            res["frames_in"] = dev.frames_in
            res["reading_finite"] = bool(np.all(np.isfinite(dev.read().q)))
            ok = ok and dev.frames_in == n and res["reading_finite"]
            dev.close()
        else:
            res["valves_finite_and_bounded"] = bool(np.all(np.isfinite(dev.u))
                                                    and np.all(np.abs(dev.u) <= 1.0))
            ok = ok and res["valves_finite_and_bounded"]
            rx_bus.shutdown()
        tx.shutdown()
        res["ok"] = bool(ok)
        out[target] = res
    out["ok"] = all(v["ok"] for v in out.values() if isinstance(v, dict))
    return out


# ---------------------------------------------------------------------------- processes


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-c", "from hydrohaptic.cli import main; main()", *args]


def _port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = int(s.getsockname()[1])
    s.close()
    return port


def invalid_config() -> dict[str, Any]:
    tmp = Path(tempfile.mkdtemp())
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind(("127.0.0.1", 0))
    listener.setblocking(False)
    lport = listener.getsockname()[1]
    cases = {
        "machine --plant warp": ["machine-station", "--plant", "warp"],
        "machine --machine nosuch": ["machine-station", "--machine", "nosuch"],
        "machine --listen 127.0.0.1:99999": ["machine-station", "--listen", "127.0.0.1:99999"],
        "machine --duration -1": ["machine-station", "--duration", "-1"],
        "operator --scheme nonsense": ["operator-station", "--scheme", "nonsense"],
        "operator --device nosuch": ["operator-station", "--device", "nosuch"],
        "operator --duration 0": ["operator-station", "--duration", "0"],
    }
    procs = {}
    for name, args in cases.items():
        log = tmp / f"{len(procs)}.mcap"
        extra = ["--connect", f"127.0.0.1:{lport}"] if args[0] == "operator-station" else []
        if "--duration" not in args:
            extra += ["--duration", "1"]
        procs[name] = (subprocess.Popen(_cli(*args, *extra, "--log", str(log)),
                                        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                        text=True), log)
    res = {}
    for name, (p, log) in procs.items():
        _out, err = p.communicate(timeout=120)
        res[name] = {"exit": p.returncode, "message": err.strip().splitlines()[-1][:120],
                     "log_created": log.exists()}
    datagrams = 0
    while datagrams < 10_000:
        try:
            listener.recvfrom(2048)
            datagrams += 1
        except BlockingIOError:
            break
    listener.close()
    ok = all(r["exit"] == 2 and not r["log_created"] for r in res.values()) and datagrams == 0
    return {"cases": res, "datagrams_received_from_operators": datagrams, "ok": ok}


class _Stderr:
    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.lines: list[tuple[float, str]] = []

        def run() -> None:
            for line in proc.stderr:  # type: ignore[union-attr]
                self.lines.append((time.monotonic(), line))

        threading.Thread(target=run, daemon=True).start()

    def wait(self, text: str, timeout: float) -> tuple[float, str]:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for stamp, ln in list(self.lines):
                if text in ln:
                    return stamp, ln
            time.sleep(0.01)
        raise RuntimeError(f"no {text!r} on stderr")


def _loop_time(line: str) -> float:
    return float(line.split("]")[0].split()[-1])


def live() -> dict[str, Any]:
    from hydrohaptic.datalog import read_log

    tmp = Path(tempfile.mkdtemp())
    out: dict[str, Any] = {}
    # SIGSTOP of the operator, its exit, SIGKILL of the machine
    port = _port()
    mlog = tmp / "machine.mcap"
    m = subprocess.Popen(_cli("machine-station", "--listen", f"127.0.0.1:{port}",
                              "--duration", "60", "--log", str(mlog)),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        err = _Stderr(m)
        err.wait("station_start", 60)
        o = subprocess.Popen(_cli("operator-station", "--connect", f"127.0.0.1:{port}",
                                  "--duration", "5"),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        err.wait("armed", 60)
        time.sleep(1.0)
        stop_stamp, arm_line = time.monotonic(), err.wait("armed", 1)[1]
        os.kill(o.pid, signal.SIGSTOP)
        time.sleep(1.0)
        os.kill(o.pid, signal.SIGCONT)
        o.communicate(timeout=60)
        time.sleep(1.5)
        stamp, line = err.lines[-1]
        t_kill = _loop_time(line) + (time.monotonic() - stamp)
        m.kill()
        m.wait(timeout=30)
    finally:
        for p in (m,):
            if p.poll() is None:
                p.kill()
                p.wait(timeout=30)
    log = read_log(mlog)
    ev = log.events()
    trips = [e["t"] for e in ev if e["kind"] == "watchdog"]
    u = log.topic("/machine/valve_cmd")
    moving = np.abs(u["u"]).max(axis=1) > 1e-4
    first = trips[0] if trips else float("inf")
    neutral_after = [float(u["t"][(u["t"] >= tt) & ~moving].min() - tt) if trips else None
                     for tt in trips]
    arm_t = _loop_time(arm_line)
    out["sigstop"] = {
        "operator_stopped_at_loop_s": arm_t + (stop_stamp - err.wait("armed", 1)[0]),
        "watchdog_trips": trips, "valves_moved_before_first_trip":
            bool(moving[u["t"] < first].any()),
        "first_neutral_record_after_trip_s": neutral_after,
        "moving_records_after_first_trip": int(moving[u["t"] >= first].sum()),
        "armed_events": sum(1 for e in ev if e["kind"] == "armed"),
        "link_restored": any(e["kind"] == "link_restored" for e in ev),
    }
    out["sigkill_after_session"] = {"truncated": log.truncated,
                                    "last_message_before_kill_s": t_kill - float(u["t"][-1])}
    # five machine stations killed at staggered times (log only, no operator)
    procs = []
    for i in range(5):
        p = subprocess.Popen(_cli("machine-station", "--listen", f"127.0.0.1:{_port()}",
                                  "--duration", "60", "--log", str(tmp / f"k{i}.mcap")),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        procs.append((p, _Stderr(p), tmp / f"k{i}.mcap"))
    lost = []
    try:
        for _p, e, _ in procs:
            e.wait("station_start", 120)
        for i, (p, e, path) in enumerate(procs):
            time.sleep(0.37 + 0.23 * i)
            stamp, line = e.wait("station_start", 1)
            # station_start is logged at loop time 0 just before the loop starts
            t_kill = time.monotonic() - stamp
            p.kill()
            p.wait(timeout=30)
            d = read_log(path)
            last = max(float(m[-1]["t"]) for m in d.messages.values())  # any topic
            lost.append({"killed_at_s": t_kill, "truncated": d.truncated,
                         "messages": sum(len(m) for m in d.messages.values()),
                         "last_message_s": last})
    finally:
        for p, _, _ in procs:
            if p.poll() is None:
                p.kill()
                p.wait(timeout=30)
    for r in lost:
        r["lost_s"] = r["killed_at_s"] - r["last_message_s"]
    out["sigkill_staggered"] = {"runs": lost, "max_lost_s": max(r["lost_s"] for r in lost)}
    s = out["sigstop"]
    out["ok"] = bool(trips) and s["valves_moved_before_first_trip"] \
        and s["moving_records_after_first_trip"] == 0 and s["armed_events"] == 1 \
        and log.truncated and out["sigkill_after_session"]["last_message_before_kill_s"] < 1.0 \
        and out["sigkill_staggered"]["max_lost_s"] < 1.0
    return out


def loop(repeats: int = 3) -> dict[str, Any]:
    sys.path.insert(0, str(Path(__file__).parent))
    from runtime import run_once  # bench/runtime.py

    res = {}
    for name, station in (("light task", False), ("machine station tasks", True)):
        runs = [run_once(5000, station) for _ in range(repeats)]
        res[name] = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
    return {"rate_hz": 1000, "periods": 5000, "repeats": repeats, **res}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="reduced counts (smoke run)")
    ap.add_argument("--live", action="store_true", help="also the process (CLI) checks")
    ap.add_argument("--only", nargs="*", default=None)
    a = ap.parse_args()
    q = a.quick
    sections = {
        "loss": lambda: loss(2.0 if q else 10.0),
        "blackout": lambda: blackout(5 if q else 100),
        "udp_fuzz": lambda: udp_fuzz(5000 if q else 100_000),
        "can_fuzz": lambda: can_fuzz(5000 if q else 100_000),
        "invalid_config": invalid_config,
        "loop": lambda: loop(1 if q else 3),
    }
    if a.live:
        sections["live"] = live
    out: dict[str, Any] = {"host": os.uname().nodename, "cpus": os.cpu_count(),
                           "quick": q}
    for name, fn in sections.items():
        if a.only is not None and name not in a.only:
            continue
        t = time.perf_counter()
        out[name] = fn()
        out[name]["section_wall_s"] = time.perf_counter() - t
        sys.stderr.write(f"{name}: ok={out[name].get('ok')} "
                         f"({out[name]['section_wall_s']:.1f} s)\n")
    print(json.dumps(out, indent=2, default=float))


if __name__ == "__main__":
    main()
