"""CAN machine against a simulated ECU on python-can's virtual bus."""

from __future__ import annotations

import itertools
import random

import can
import numpy as np
import pytest

from hydrohaptic.devices.can_bus import (
    CanCodec,
    CanFrameError,
    CanMachine,
    SimulatedEcu,
    crc8_j1850,
    load_dbc,
)

_chan = itertools.count()


@pytest.fixture
def rig():
    ch = f"test{next(_chan)}"
    ecu = SimulatedEcu("excavator-20t", can.Bus(interface="virtual", channel=ch))
    dev = CanMachine("excavator-20t", bus=can.Bus(interface="virtual", channel=ch),
                     clock=lambda: ecu.plant.time)
    dev.open()
    yield ecu, dev
    dev.close()
    ecu.close()


def test_dbc_and_crc():
    db = load_dbc()
    assert {m.name for m in db.messages} >= {"VALVE_CMD_A", "JOINTS_A", "P_HEAD_A", "P_ROD_A"}
    assert crc8_j1850(b"123456789") == 0x4B  # SAE J1850 check value


def test_codec_counter_checksum():
    tx, rx = CanCodec(), CanCodec()
    fid, data = tx.encode("VALVE_CMD_A", {f"VALVE_{i}": 0.5 for i in range(4)})
    name, vals = rx.decode(fid, data)
    assert name == "VALVE_CMD_A" and vals["VALVE_0"] == pytest.approx(0.5, abs=3e-4)
    with pytest.raises(CanFrameError, match="frozen_counter"):
        rx.decode(fid, data)  # the same frame again
    bad = bytearray(tx.encode("VALVE_CMD_A", {f"VALVE_{i}": 0.0 for i in range(4)})[1])
    bad[0] ^= 0x10
    with pytest.raises(CanFrameError, match="bad_checksum"):
        rx.decode(fid, bytes(bad))
    with pytest.raises(CanFrameError, match="unknown_id"):
        rx.decode(0x7FF, bytes(8))


def test_sensors_and_valves_over_the_bus(rig):
    ecu, dev = rig
    for _ in range(50):
        dev.write_valves(np.zeros(4))
        ecu.step()
    r = dev.read()
    assert r.fresh
    assert np.allclose(r.q, ecu.plant.measurement.q, atol=2e-3)
    assert np.allclose(r.p_head, ecu.plant.measurement.p_head, atol=1e4)
    u = np.array([0.0, 0.4, -0.3, 0.0])
    dev.write_valves(u)
    ecu.step()
    assert np.allclose(ecu.u, u, atol=3e-4)


def test_bad_command_sent_as_neutral(rig):
    ecu, dev = rig
    dev.write_valves(np.array([0.0, 0.5, 0.0, 0.0]))
    ecu.step()
    dev.write_valves(np.array([0.0, np.nan, 0.0, 0.0]))
    ecu.step()
    assert np.all(ecu.u == 0.0) and dev.counts["bad_command"] == 1


def test_ecu_watchdog_and_staleness(rig):
    ecu, dev = rig
    dev.write_valves(np.array([0.0, 0.5, 0.0, 0.0]))
    for _ in range(150):  # controller silent for 150 ms
        ecu.step()
    assert ecu.neutral_by_watchdog and np.all(ecu.u == 0.0)
    assert not dev.read().fresh  # ECU reports its watchdog state


def test_fuzzed_can_frames_counted_exactly(rig):
    ecu, dev = rig
    rng = random.Random(2)
    ids = [0x100, 0x101, 0x200, 0x201, 0x210, 0x220, 0x300, 0x123, 0x7FF]
    n = 100_000
    for _ in range(n):
        data = bytes(rng.getrandbits(8) for _ in range(rng.choice((0, 3, 8, 8, 8))))
        fid = rng.choice(ids)
        dev.handle_frame(fid, data)
    # a random 8-byte payload passes the CRC-8 with probability 1/256 and the counter
    # check after; everything else is rejected, and the counts add up exactly
    accepted = n - dev.rejected
    assert accepted < n * 0.01
    assert sum(dev.counts.values()) == dev.rejected
    assert np.all(np.isfinite(dev.read().q))
