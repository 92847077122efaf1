"""CAN machine against a simulated ECU on python-can's virtual bus: the secured frames."""

from __future__ import annotations

import itertools
import random

import can
import numpy as np
import pytest

from hydrohaptic.devices.base import DeviceError
from hydrohaptic.devices.can_bus import (
    CanCodec,
    CanFrameError,
    CanMachine,
    SimulatedEcu,
    load_dbc,
)
from hydrohaptic.devices.can_secoc import FRAME_BYTES, FRESHNESS_WINDOW, bus_key

_chan = itertools.count()
KEY = bytes(range(32))
SESSION = b"test-run-nonce00"


def _msg(fid: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=fid, data=data, is_extended_id=False, is_fd=True)


@pytest.fixture
def rig():
    ch = f"test{next(_chan)}"
    ecu = SimulatedEcu("excavator-20t", can.Bus(interface="virtual", channel=ch), KEY, SESSION)
    dev = CanMachine("excavator-20t", bus=can.Bus(interface="virtual", channel=ch),
                     clock=lambda: ecu.plant.time, key=KEY, session=SESSION)
    attacker = can.Bus(interface="virtual", channel=ch)
    dev.open()
    yield ecu, dev, attacker
    dev.close()
    ecu.close()
    attacker.shutdown()


def _settle(ecu, dev, steps=50, u=None):
    for _ in range(steps):
        dev.write_valves(np.zeros(4) if u is None else u)
        ecu.step()
        dev.read()


def test_dbc_is_can_fd_with_freshness_and_mac():
    db = load_dbc()
    assert {m.name for m in db.messages} >= {"VALVE_CMD_A", "JOINTS_A", "P_HEAD_A", "P_ROD_A",
                                             "ECU_STATUS"}
    for m in db.messages:
        assert m.is_fd and m.length == FRAME_BYTES == 24, m.name
        sig = {s.name: s for s in m.signals}
        assert (sig["FRESHNESS"].start, sig["FRESHNESS"].length) == (64, 64)
        assert (sig["MAC"].start, sig["MAC"].length) == (128, 64)
        assert all(s.start + s.length <= 64 for s in m.signals
                   if s.name not in ("FRESHNESS", "MAC"))
    # the bus key is not the station key and depends on the run nonce
    assert bus_key(KEY) != KEY and bus_key(KEY, b"a") != bus_key(KEY, b"b")


def test_codec_mac_and_freshness():
    tx, rx = CanCodec(KEY, SESSION), CanCodec(KEY, SESSION)
    fid, data = tx.encode("VALVE_CMD_A", {f"VALVE_{i}": 0.5 for i in range(4)})
    name, vals = rx.decode(fid, data)
    assert name == "VALVE_CMD_A" and vals["VALVE_0"] == pytest.approx(0.5, abs=3e-4)
    assert rx.last_freshness(fid) == 1
    with pytest.raises(CanFrameError, match="stale_freshness"):
        rx.decode(fid, data)  # the same frame again
    good = tx.encode("VALVE_CMD_A", {f"VALVE_{i}": 0.0 for i in range(4)})[1]
    for k in range(FRAME_BYTES):  # any flipped bit: PDU, freshness or MAC
        bad = bytearray(good)
        bad[k] ^= 1 << (k % 8)
        with pytest.raises(CanFrameError, match="bad_mac"):
            rx.decode(fid, bytes(bad))
    with pytest.raises(CanFrameError, match="bad_mac"):  # the frame under another id
        rx.decode(0x101, good)
    for other in (CanCodec(bytes(32), SESSION), CanCodec(KEY, b"an earlier run!!")):
        with pytest.raises(CanFrameError, match="bad_mac"):
            rx.decode(*other.encode("VALVE_CMD_A", {f"VALVE_{i}": 0.0 for i in range(4)}))
    with pytest.raises(CanFrameError, match="unknown_id"):
        rx.decode(0x7FF, bytes(24))
    with pytest.raises(CanFrameError, match="bad_dlc"):
        rx.decode(fid, good[:8])
    assert rx.last_freshness(fid) == 1  # nothing that failed moved it
    rx.decode(fid, good)  # freshness 2: the genuine frame still passes after all that
    tx._tx[fid] = 2 + FRESHNESS_WINDOW  # a sender far ahead (frames lost beyond the window)
    with pytest.raises(CanFrameError, match="freshness_ahead"):
        rx.decode(*tx.encode("VALVE_CMD_A", {f"VALVE_{i}": 0.0 for i in range(4)}))
    assert rx.last_freshness(fid) == 2


def test_a_can_bus_needs_a_key():
    with pytest.raises(DeviceError, match="key"):
        CanMachine("excavator-20t", bus=can.Bus(interface="virtual", channel="nokey"))


def test_sensors_and_valves_over_the_bus(rig):
    ecu, dev, _ = rig
    _settle(ecu, dev)
    r = dev.read()
    assert r.fresh
    assert np.allclose(r.q, ecu.plant.measurement.q, atol=2e-3)
    assert np.allclose(r.p_head, ecu.plant.measurement.p_head, atol=1e4)
    u = np.array([0.0, 0.4, -0.3, 0.0])
    dev.write_valves(u)
    ecu.step()
    assert np.allclose(ecu.u, u, atol=3e-4)
    assert ecu.rejected == 0 and dev.rejected == 0


def test_bad_command_sent_as_neutral(rig):
    ecu, dev, _ = rig
    dev.write_valves(np.array([0.0, 0.5, 0.0, 0.0]))
    ecu.step()
    dev.write_valves(np.array([0.0, np.nan, 0.0, 0.0]))
    ecu.step()
    assert np.all(ecu.u == 0.0) and dev.counts["bad_command"] == 1


def test_ecu_watchdog_and_staleness(rig):
    ecu, dev, _ = rig
    _settle(ecu, dev, 20)
    dev.write_valves(np.array([0.0, 0.5, 0.0, 0.0]))
    ecu.step()
    for _ in range(190):  # controller silent for 190 ms: still held
        ecu.step()
    assert not ecu.neutral_by_watchdog and ecu.u[1] > 0.4
    for _ in range(20):  # past 200 ms (+ one 1 ms period) on the ECU's clock
        ecu.step()
    assert ecu.neutral_by_watchdog and np.all(ecu.u == 0.0)
    (t_trip, t_last), = ecu.trips
    assert 0.2 < t_trip - t_last <= 0.2 + 0.001 + 1e-9
    assert not dev.read().fresh  # ECU reports its watchdog state


def test_forged_valve_frames_rejected_0_of_500(rig):
    """The attack of issue 15: forged valve frames on the bus (unkeyed: applied 500 of
    500 steps). The attacker knows the DBC and frame layout but not the key."""
    ecu, dev, attacker = rig
    _settle(ecu, dev, 20)
    forger = CanCodec(bytes(32), SESSION)
    applied = 0
    for _ in range(500):
        dev.write_valves(np.zeros(4))  # the genuine controller holds the machine still
        attacker.send(_msg(*forger.encode("VALVE_CMD_A", {"VALVE_0": 0.0, "VALVE_1": 0.8,
                                                           "VALVE_2": 0.0, "VALVE_3": 0.0})))
        ecu.step()
        applied += bool(np.any(ecu.u != 0.0))
    assert applied == 0
    assert ecu.counts == {"bad_mac": 500}
    # with the genuine controller gone, forgeries do not feed the watchdog either
    for _ in range(300):
        attacker.send(_msg(*forger.encode("VALVE_CMD_A", {f"VALVE_{i}": 0.8 for i in range(4)})))
        ecu.step()
    assert ecu.neutral_by_watchdog and np.all(ecu.u == 0.0)


def test_forged_angles_and_status_rejected_0_of_50(rig):
    """Forged joint angles (unkeyed: accepted 50 of 50) and a forged ECU_STATUS (unkeyed:
    marked readings fresh) change nothing in the machine station's device."""
    ecu, dev, attacker = rig
    _settle(ecu, dev, 20)
    q0 = dev.read().q.copy()
    forger = CanCodec(bytes(32), SESSION)
    accepted = 0
    for _ in range(50):
        attacker.send(_msg(*forger.encode("JOINTS_A", {f"Q_{i}": 1.0 for i in range(4)})))
        before = dev.rejected
        r = dev.read()
        accepted += dev.rejected == before
        assert np.allclose(r.q, q0)
    assert accepted == 0 and dev.counts == {"bad_mac": 50}
    # the ECU silent for 100 ms: stale; forged status and sensor frames do not freshen it
    t0 = ecu.plant.time
    dev.clock = lambda: t0 + 0.1
    for _ in range(20):
        attacker.send(_msg(*forger.encode("ECU_STATUS", {"STATE": 0, "REJECTED": 0})))
        for g, p in (("JOINTS_A", "Q_"), ("P_HEAD_A", "PH_"), ("P_ROD_A", "PR_")):
            attacker.send(_msg(*forger.encode(g, {f"{p}{i}": 0.0 for i in range(4)})))
        assert not dev.read().fresh
    assert dev.counts["bad_mac"] == 50 + 80 and dev.ecu_state == 0


def test_replayed_genuine_frames_rejected(rig):
    ecu, dev, attacker = rig
    ch_frames: list[can.Message] = []
    _settle(ecu, dev, 20)
    _drain(attacker)
    # record the genuine frames of a motion (the attacker's bus sniffs them)
    u = np.array([0.0, 0.6, 0.0, 0.0])
    for _ in range(30):
        dev.write_valves(u)
        ch_frames.extend(_drain(attacker))
        ecu.step()
        dev.read()
        ch_frames.extend(_drain(attacker))
    valve = [m for m in ch_frames if m.arbitration_id == 0x100]
    sensor = [m for m in ch_frames if m.arbitration_id in (0x200, 0x300)]
    assert len(valve) == 30 and sensor
    _settle(ecu, dev, 20)  # the genuine controller goes neutral
    assert np.all(ecu.u == 0.0)
    rej0, q_before = ecu.rejected, dev.read().q.copy()
    for m in valve:  # the motion's frames again
        attacker.send(m)
        ecu.step()
        assert np.all(ecu.u == 0.0)
    assert ecu.rejected - rej0 == len(valve) == ecu.counts["stale_freshness"]
    d0 = dev.rejected
    for m in sensor:
        attacker.send(m)
    assert np.allclose(dev.read().q, q_before)
    assert dev.rejected - d0 == len(sensor) == dev.counts["stale_freshness"]


def _drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (m := bus.recv(timeout=0.0)) is not None:
        out.append(m)
    return out


def test_valve_cmd_b_for_missing_valves_does_not_feed_the_watchdog(rig):
    """Issue 15: VALVE_CMD_B (valves 4-7, which a four-valve machine does not have) fed
    the ECU's watchdog: with the controller dead the valves stayed at 0.5 for 1 s. Even
    authentic, fresh VALVE_CMD_B frames (made with the key) feed nothing now."""
    ecu, dev, attacker = rig
    _settle(ecu, dev, 20)
    dev.write_valves(np.array([0.0, 0.5, 0.0, 0.0]))
    ecu.step()
    t_last = ecu.last_valid
    keyed = CanCodec(KEY, SESSION)
    for _ in range(1000):  # 1 s of VALVE_CMD_B, nothing else
        attacker.send(_msg(*keyed.encode("VALVE_CMD_B", {f"VALVE_{i}": 0.5
                                                          for i in range(4, 8)})))
        ecu.step()
    assert ecu.last_valid == t_last and ecu.neutral_by_watchdog and np.all(ecu.u == 0.0)
    (t_trip, last), = ecu.trips
    assert last == t_last and t_trip - t_last <= 0.2 + 0.001 + 1e-9
    assert ecu.counts == {"no_such_valve": 1000, "watchdog": 1}


def test_fuzzed_can_frames_none_accepted(rig):
    ecu, dev, _ = rig
    rng = random.Random(2)
    ids = [0x100, 0x101, 0x200, 0x201, 0x210, 0x220, 0x300, 0x123, 0x7FF]
    n = 100_000
    accepted = 0
    for _ in range(n):
        data = bytes(rng.getrandbits(8) for _ in range(rng.choice((0, 8, 24, 24, 24))))
        fid = rng.choice(ids)
        accepted += dev.handle_frame(fid, data)
        if fid in (0x100, 0x101):
            accepted += ecu.handle_frame(fid, data)
    assert accepted == 0
    assert sum(dev.counts.values()) == dev.rejected
    assert dev.rejected + dev.ignored == n
    assert np.all(np.isfinite(dev.read().q)) and np.all(ecu.u == 0.0)
