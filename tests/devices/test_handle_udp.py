"""The handle bridge protocol: frames, the station's udp handle, the Python reference
bridge, the C example bridge (compiled with gcc) and the operator station end to end."""

from __future__ import annotations

import json
import math
import shutil
import signal
import socket
import struct
import subprocess
import time
import zlib
from pathlib import Path

import pytest
from live_cli import cli, read_stderr, wait_for

from hydrohaptic.devices import DeviceError
from hydrohaptic.devices.base import make_device_spec
from hydrohaptic.devices.can_ecu import free_udp_port
from hydrohaptic.devices.handle_udp import (
    HEADER,
    STATE,
    FrameError,
    HandleState,
    ReferenceBridge,
    Render,
    UdpHandle,
    decode,
    default_token_path,
    encode_render,
    encode_state,
    write_token,
)

ROOT = Path(__file__).resolve().parents[2]


def _run(h: UdpHandle, bridge: ReferenceBridge | None, seconds: float, f=(0.0, 0.0, 0.0),
         k=None):
    """Station and bridge stepped in turn at about 1 kHz of wall time."""
    t0 = time.monotonic()
    r = None
    while time.monotonic() - t0 < seconds:
        t = time.monotonic() - t0
        if bridge is not None:
            bridge.step(t)
        r = h.read(t)
        h.render(list(f), k)
        time.sleep(0.0005)
    return r


def test_frames_round_trip_and_match_the_documented_layout():
    s = HandleState(x=(0.5, -0.25, 1.0), xd=(1.0, 2.0, -3.0), enable=True, tare=True,
                    clutch=False, f_max=3.3)
    raw = encode_state(s, seq=7, t=12.5)
    assert len(raw) == 34 + 57 + 4
    assert raw[:4] == b"HB\x02\x01"
    assert struct.unpack_from("<I d H 16s", raw, 4) == (7, 12.5, 57, bytes(16))
    assert raw[34] == 0x01 | 0x08 | 0x10
    assert struct.unpack_from("<I", raw, len(raw) - 4)[0] == zlib.crc32(raw[:-4])
    assert decode(raw) == (1, 7, 12.5, s)
    r = Render(f=(1.0, 2.0, 3.0), k=(100.0, 0.0, 5.0), x_range=0.005, armed=True)
    assert decode(encode_render(r, seq=3, t=1.0))[3] == r
    r0 = Render(f=(0.0, 0.0, 0.0), k=None, x_range=0.005, stopping=True)
    assert decode(encode_render(r0, seq=4, t=1.0))[3] == r0


def _bad(raw: bytes) -> str:
    with pytest.raises(FrameError) as e:
        decode(raw)
    return e.value.reason


def _refit(body: bytes) -> bytes:
    return body + struct.pack("<I", zlib.crc32(body))


def test_malformed_frames_rejected_with_their_reason():
    good = encode_state(HandleState(), seq=1, t=0.0)
    assert _bad(good[:10]) == "too_short"
    assert _bad(good + bytes(300)) == "too_long"
    assert _bad(b"XX" + good[2:]) == "bad_magic"
    assert _bad(good[:-1]) == "bad_length"
    assert _bad(good[:-4] + b"\0\0\0\0") == "bad_crc"
    assert _bad(_refit(good[:2] + b"\x01" + good[3:-4])) == "bad_version"
    assert _bad(_refit(good[:3] + b"\x09" + good[4:-4])) == "bad_type"
    short = HEADER.pack(b"HB", 2, 1, 1, 0.0, 8, bytes(16)) + bytes(8)
    assert _bad(_refit(short)) == "bad_length"


def test_reference_bridge_drives_the_handle_and_renders_the_spring():
    h = UdpHandle(port=0, x_range=0.005)
    h.open()
    b = ReferenceBridge(h.port, lambda t: ((0.6, 0.0, 0.0), t > 0.05, False),
                        token=h.token_path)
    try:
        r = _run(h, b, 0.6, f=(0.2, -0.1, 0.0), k=[100.0, 0.0, 0.0])
        assert r.enable and r.x[0] > 0.5  # the hand pushed the mass forward
        assert r.x == pytest.approx([p / b.workspace for p in b.p], abs=0.05)
        assert h.accepted > 200 and h.rejected == 0
        # the bridge renders f - k x x_range, clamped: at x the fraction it reports
        x = b.p[0] / b.workspace
        assert b.f_rendered[0] == pytest.approx(0.2 - 100.0 * x * 0.005, abs=0.02)
        assert b.f_rendered[1] == pytest.approx(-0.1)
        assert b.render is not None and b.render.k == (100.0, 0.0, 0.0)
    finally:
        h.close()
        time.sleep(0.01)
        b.step(10.0)
        assert b.render is not None and b.render.stopping and b.f_rendered == [0.0] * 3
        b.close()


def test_force_bounded_by_the_bridge_f_max():
    h = UdpHandle(port=0, force_max_N=10.0)
    h.open()
    b = ReferenceBridge(h.port, lambda t: ((0.0, 0.0, 0.0), False, False), f_max=2.0,
                        token=h.token)
    try:
        _run(h, b, 0.1, f=(9.0, -9.0, math.nan))
        assert b.render is not None and b.render.f == (2.0, -2.0, 0.0)
    finally:
        h.close()
        b.close()


def test_bad_stale_duplicate_and_foreign_frames_counted_and_change_nothing():
    h = UdpHandle(port=0, max_age=0.02, timeout=0.05)
    h.open()
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind(("127.0.0.1", 0))
    addr = ("127.0.0.1", h.port)
    tok = h.token
    try:
        good = HandleState(x=(0.1, 0.0, 0.0), enable=True, f_max=3.0)
        s.sendto(encode_state(good, 10, time.monotonic(), tok), addr)
        time.sleep(0.005)
        assert h.read(0.0).x == [0.1, 0.0, 0.0]
        now = time.monotonic
        attacks = [
            (encode_state(HandleState(x=(0.9, 0, 0), enable=True), 10, now(), tok), "duplicate"),
            (encode_state(HandleState(x=(0.9, 0, 0), enable=True), 9, now(), tok), "reordered"),
            (encode_state(HandleState(x=(0.9, 0, 0), enable=True), 11, now() - 0.5, tok), "stale"),
            (encode_state(HandleState(x=(0.9, 0, 0), enable=True), 12, now() + 1.0, tok), "future"),
            (encode_state(HandleState(x=(math.nan, 0, 0), enable=True), 13, now(), tok),
             "not_finite"),
            (encode_state(HandleState(x=(1.5, 0, 0), enable=True), 14, now(), tok), "out_of_range"),
            (encode_state(HandleState(f_max=-1.0), 15, now(), tok), "out_of_range"),
            (encode_render(Render((0, 0, 0), None, 0.005), 16, now(), tok), "bad_type"),
            (b"HB\x02\x01" + b"garbage-" * 6, "bad_length"),
            (bytes(40), "bad_magic"),
        ]
        for raw, _ in attacks:
            s.sendto(raw, addr)
        other.sendto(encode_state(HandleState(x=(0.9, 0, 0), enable=True), 99, now(), tok),
                     addr)
        time.sleep(0.005)
        r = h.read(0.01)
        assert r.x == [0.1, 0.0, 0.0] and r.enable
        want: dict[str, int] = {"wrong_source": 1}
        for _, reason in attacks:
            want[reason] = want.get(reason, 0) + 1
        assert h.counts == want and h.rejected == len(attacks) + 1 and h.accepted == 1
        # silence: released after the timeout, counted; another bridge may then take over
        time.sleep(0.06)
        r = h.read(0.1)
        assert not r.enable and r.x == [0.0, 0.0, 0.0] and h.timeouts == 1
        other.sendto(encode_state(HandleState(x=(0.3, 0, 0)), 1, now(), tok), addr)
        time.sleep(0.005)
        assert h.read(0.2).x == [0.3, 0.0, 0.0] and h.peer == other.getsockname()
    finally:
        s.close()
        other.close()
        h.close()


def test_fuzzed_datagrams_never_accepted():
    import random

    rng = random.Random(5)
    h = UdpHandle(port=0)
    h.open()
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        base = encode_state(HandleState(x=(0.2, 0.0, 0.0), enable=True), 1, time.monotonic(),
                            h.token)
        for i in range(2000):
            raw = bytearray(base)
            for _ in range(rng.randint(1, 4)):
                raw[rng.randrange(len(raw))] ^= 1 << rng.randrange(8)
            if i % 4 == 0:
                raw = bytearray(rng.randbytes(rng.randint(0, 120)))
            s.sendto(bytes(raw), ("127.0.0.1", h.port))
            if i % 20 == 0:  # a read takes at most MAX_PER_READ (32) datagrams
                h.read(0.0)
        time.sleep(0.01)
        h.read(0.0)
        assert h.accepted == 0 and h.state is None and h.rejected > 1500
    finally:
        s.close()
        h.close()


def test_spec_errors_are_one_line():
    assert make_device_spec("udp:47999").port == 47999
    for spec, msg in (("udp:10.0.0.5:47999", "not loopback"), ("udp:abc", "must be a number"),
                      ("udp:70000", "1..65535"), ("virtual:3", "takes no argument")):
        with pytest.raises(DeviceError, match=msg):
            make_device_spec(spec)
    a = UdpHandle(port=0)
    a.open()
    try:
        with pytest.raises(DeviceError, match=f"cannot listen on 127.0.0.1:{a.port}"):
            UdpHandle(port=a.port).open()
    finally:
        a.close()


@pytest.fixture(scope="module")
def c_bridge(tmp_path_factory) -> Path:
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("gcc not installed: the C example bridge is not built")
    exe = tmp_path_factory.mktemp("bridge") / "handle_bridge"
    r = subprocess.run([gcc, "-O2", "-Wall", "-Wextra", "-Werror", "-std=c11", "-o", str(exe),
                        str(ROOT / "examples" / "handle_bridge.c"), "-lm"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return exe


def test_c_bridge_against_the_udp_handle(c_bridge):
    h = UdpHandle(port=0)
    h.open()
    p = subprocess.Popen([str(c_bridge), str(h.port), "0.8", str(h.token_path)],
                         stdout=subprocess.PIPE, text=True)
    try:
        seen_enable = False
        t0 = time.monotonic()
        while p.poll() is None and time.monotonic() - t0 < 5.0:
            r = h.read(time.monotonic() - t0)
            seen_enable |= r.enable
            h.render([0.75, -0.5, 0.25], [200.0, 0.0, 0.0])
            time.sleep(0.0005)
        out = json.loads(p.communicate(timeout=5)[0])
    finally:
        if p.poll() is None:
            p.kill()
        h.close()
    assert seen_enable  # the fake device's enable (after 0.2 s)
    assert out["rejected"] == 0 and h.rejected == 0
    assert h.accepted >= 0.9 * out["sent"] and out["received"] > 100
    assert out["f_cmd"] == [0.75, -0.5, 0.25] and out["k_cmd"] == [200.0, 0.0, 0.0]
    assert out["x_range"] == 0.005
    x = h.state.x[0]  # the bridge's last position: f - k x x_range on axis 0
    assert out["f_rendered"][0] == pytest.approx(0.75 - 200.0 * x * 0.005, abs=0.05)


def test_c_bridge_rejects_malformed_render_frames(c_bridge, tmp_path):
    """The bridge's side of the checks: a stranger's and a corrupted frame are counted."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    (tmp_path / "tok").mkdir(mode=0o700)
    tok = write_token(tmp_path / "tok" / "t.token")
    p = subprocess.Popen([str(c_bridge), str(port), "0.4", str(tmp_path / "tok" / "t.token")],
                         stdout=subprocess.PIPE, text=True)
    try:
        raw, addr = s.recvfrom(512)
        assert decode(raw, tok)[0] == 1
        s.sendto(encode_render(Render((2.0, 0.0, 0.0), None, 0.005), 4,
                               time.monotonic()), addr)                     # no token
        good = encode_render(Render((1.0, 0.0, 0.0), None, 0.005), 5, time.monotonic(), tok)
        s.sendto(good[:-1] + bytes([good[-1] ^ 1]), addr)                   # bad CRC
        s.sendto(good, addr)                                                # accepted
        s.sendto(good, addr)                                                # duplicate
        s.sendto(encode_render(Render((1.0, 0.0, 0.0), None, 0.005), 6,
                               time.monotonic() - 1.0, tok), addr)          # stale
        s.sendto(encode_render(Render((math.inf, 0.0, 0.0), None, 0.005), 7,
                               time.monotonic(), tok), addr)                # not finite
        out = json.loads(p.communicate(timeout=5)[0])
    finally:
        if p.poll() is None:
            p.kill()
        s.close()
    assert out["received"] == 1 and out["rejected"] == 5 and out["f_cmd"] == [1.0, 0.0, 0.0]


def test_state_payload_size_is_the_c_bridges():
    src = (ROOT / "examples" / "handle_bridge.c").read_text()
    assert f"#define STATE_SIZE {STATE.size}" in src and f"#define HEADER_SIZE {HEADER.size}" in src


def test_operator_station_with_the_c_bridge_arms_and_moves_the_machine(c_bridge):
    """Both CLI stations and the C bridge as processes: pair, arm (the bridge's enable
    edge with the handle centred), move (its hand pushes forward), stop."""
    mport, hport = free_udp_port(), free_udp_port()
    m = subprocess.Popen(cli("machine-station", "--listen", f"127.0.0.1:{mport}",
                              "--duration", "60", "--insecure"),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    mlines: list[str] = []
    read_stderr(m, mlines)
    o = b = None
    try:
        wait_for(mlines, "station_start", 60)
        o = subprocess.Popen(cli("operator-station", "--device", f"udp:{hport}", "--connect",
                                  f"127.0.0.1:{mport}", "--duration", "60", "--insecure"),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        read_stderr(o, [])
        wait_for(mlines, "paired", 60)
        b = subprocess.Popen([str(c_bridge), str(hport), "1.5",
                              str(default_token_path(hport))], stdout=subprocess.PIPE,
                             text=True)
        bout = json.loads(b.communicate(timeout=30)[0])
        time.sleep(0.3)  # the station reads the bridge's silence as released
        o.send_signal(signal.SIGINT)
        oout = json.loads(o.communicate(timeout=30)[0])
        m.send_signal(signal.SIGINT)
        mout = m.communicate(timeout=30)[0]
    finally:
        for p in (m, o, b):
            if p is not None and p.poll() is None:
                p.kill()
    mj = json.loads(mout)
    assert any("armed" in ln for ln in mlines), mlines[-20:]
    assert mj["counts"].get("armed", 0) >= 1, mj
    dev = oout["device"]
    # every state the bridge sent is accepted (but those before the station's socket was
    # read) and none refused but as late (13 of 1430 were 'stale' with the suite and
    # another job on the machine's 2 cores: the station's check of their age, working);
    # it receives a render frame per station tick once the station has heard it
    late = dev["rejected"].get("stale", 0)
    assert dev["accepted"] >= 0.95 * bout["sent"], (dev, bout)
    assert set(dev["rejected"]) <= {"stale"} and late <= 0.02 * bout["sent"], (dev, bout)
    assert bout["received"] >= 0.5 * bout["sent"] and bout["rejected"] == 0, (dev, bout)
    assert dev["timeouts"] == 1  # the bridge's end, once
