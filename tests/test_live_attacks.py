"""The live Foxglove server (``--foxglove``) against hostile or broken clients (security
review H9): what a client may send, a client that never reads, a client flooding junk, the
bind address. docs/reliability.md, "Devices and live sinks of issue 18"."""

from __future__ import annotations

import json
import logging
import socket
import struct
import time

import pytest

pytest.importorskip("foxglove")

from ws_client import connect, frame  # noqa: E402

from hydrohaptic.datalog import LogError  # noqa: E402
from hydrohaptic.datalog.live import FoxgloveLive  # noqa: E402

TOPIC = "/machine/joint_state"


def _connect(port: int, rcvbuf: int | None = None) -> tuple[socket.socket, bytes]:
    """A client from another site's page (its ``Origin``), stoppable: ws_client.connect."""
    return connect(port, rcvbuf, origin="https://evil.example")


def _send(s: socket.socket, data: bytes, opcode: int = 1) -> None:
    """One masked client frame (a zero mask: the payload as is)."""
    n = len(data)
    head = bytes([0x80 | opcode]) + (bytes([0x80 | n]) if n < 126 else
                                     bytes([0x80 | 126]) + struct.pack(">H", n))
    s.sendall(head + b"\0\0\0\0" + data)


def _hello(s: socket.socket, buf: bytes) -> tuple[dict, dict[str, int], bytes]:
    info, channels = None, {}
    while info is None or not channels:
        op, payload, buf = frame(s, buf)
        m = json.loads(payload)
        if m["op"] == "serverInfo":
            info = m
        elif m["op"] == "advertise":
            channels.update({c["topic"]: c["id"] for c in m["channels"]})
    return info, channels, buf


def test_clients_can_send_nothing_that_reaches_the_station():
    """No capability is advertised; client publish, parameters, services and the
    connection graph are refused with a status, a data frame on a channel of its own is
    refused, and the server goes on serving (a page of any Origin may connect and read:
    the residual risk in docs/reliability.md)."""
    live = FoxgloveLive(0, topics=[TOPIC])
    s, buf = _connect(live.port)
    try:
        info, channels, buf = _hello(s, buf)
        assert info["capabilities"] == [] and TOPIC in channels
        for m in ({"op": "advertise", "channels": [{"id": 1, "topic": "/cmd",
                                                    "encoding": "json", "schemaName": "x"}]},
                  {"op": "getParameters", "parameterNames": [], "id": "a"},
                  {"op": "setParameters", "parameters": [{"name": "x", "value": 1}]},
                  {"op": "subscribeParameterUpdates", "parameterNames": ["x"]},
                  {"op": "subscribeConnectionGraph"}):
            _send(s, json.dumps(m).encode())
        _send(s, b"\x01" + struct.pack("<I", 1) + b"{}", opcode=2)  # client message data
        statuses = []
        while len(statuses) < 6:
            op, payload, buf = frame(s, buf)
            if op == 1 and json.loads(payload)["op"] == "status":
                statuses.append(json.loads(payload)["message"])
        assert sum("does not support" in m for m in statuses) == 5, statuses
        assert any("nknown channel" in m for m in statuses), statuses
        _send(s, json.dumps({"op": "subscribe", "subscriptions": [
            {"id": 1, "channelId": channels[TOPIC]}]}).encode())
        time.sleep(0.2)
        live.write(TOPIC, 1.0, q=[0.1, 0.2], qd=[0.0, 0.0])
        while True:
            op, payload, buf = frame(s, buf)
            if op == 2 and payload[0] == 0x01:
                assert json.loads(payload[13:])["q"] == [0.1, 0.2]
                break
    finally:
        s.close()
        live.close()


def test_junk_flood_does_not_reach_pythons_logging():
    """Before, each malformed client message was an ERROR record through Python's logging
    (the interpreter lock, a stderr line: 28 638 lines in 3 s of a flood here); now none."""
    records: list[logging.LogRecord] = []

    class Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            records.append(record)

    h = Keep()
    logging.getLogger().addHandler(h)
    live = FoxgloveLive(0, topics=[TOPIC])
    s, buf = _connect(live.port)
    try:
        _hello(s, buf)
        for _ in range(300):
            _send(s, b'{"op": "callService"}')
        time.sleep(0.5)
        assert [r for r in records if r.name.startswith("foxglove")] == []
    finally:
        logging.getLogger().removeHandler(h)
        s.close()
        live.close()


def test_a_client_that_never_reads_does_not_hold_the_writer():
    """A client subscribes with a 4 KiB receive buffer and never reads: 20 000 messages
    of about 1 kB (20 MB, more than the kernel's socket buffers hold) are written without
    waiting on it, the SDK drops what does not fit (the client, read at last, got fewer
    bytes than were written), and a second client connected afterwards gets the
    newest."""
    live = FoxgloveLive(0, topics=[TOPIC])
    stalled, buf = _connect(live.port, rcvbuf=4096)
    fresh = None
    try:
        _, channels, _ = _hello(stalled, buf)
        _send(stalled, json.dumps({"op": "subscribe", "subscriptions": [
            {"id": 1, "channelId": channels[TOPIC]}]}).encode())
        time.sleep(0.2)
        worst = 0.0
        t0 = time.perf_counter()
        for i in range(20000):
            a = time.perf_counter()
            live.write(TOPIC, float(i), q=[float(i)] * 100, qd=[0.5] * 100)
            worst = max(worst, time.perf_counter() - a)
        total = time.perf_counter() - t0
        assert live.sent == 20000
        # no write waited for the stalled socket (a blocked one would wait for ever);
        # 2 s allows for the shared test machine's scheduling (0.60 s seen with the suite
        # and another job on its 2 cores)
        assert worst < 2.0 and total < 20.0, (worst, total)
        fresh, fbuf = _connect(live.port)
        _, ch2, fbuf = _hello(fresh, fbuf)
        _send(fresh, json.dumps({"op": "subscribe", "subscriptions": [
            {"id": 7, "channelId": ch2[TOPIC]}]}).encode())
        time.sleep(0.2)
        live.write(TOPIC, 99999.0, q=[1.0] * 4, qd=[0.0] * 4)
        while True:
            op, payload, fbuf = frame(fresh, fbuf)
            if op == 2 and payload[0] == 0x01:
                assert json.loads(payload[13:])["t"] == 99999.0
                break
        one = len(json.dumps({"t": 1.0, "q": [1.0] * 100, "qd": [0.5] * 100}))
        got = 0
        stalled.settimeout(1.0)
        try:
            while chunk := stalled.recv(1 << 20):
                got += len(chunk)
        except TimeoutError:
            pass
        assert got < 0.5 * 20000 * one, (got, 20000 * one)
    finally:
        stalled.close()
        if fresh is not None:
            fresh.close()
        live.close()


def test_non_loopback_bind_needs_allow_remote_and_warns(capsys):
    """Before, FoxgloveLive(host="0.0.0.0") served every interface without a word."""
    with pytest.raises(LogError, match="0.0.0.0 is not loopback"):
        FoxgloveLive(0, host="0.0.0.0")
    live = FoxgloveLive(0, host="0.0.0.0", allow_remote=True)
    live.close()
    assert "warning: --foxglove on 0.0.0.0" in capsys.readouterr().err
