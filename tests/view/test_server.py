"""Page server: command validation, static files, origin check, stream, commands reach the
loop's safety state machine."""

from __future__ import annotations

import json
import math
import time
import urllib.error
import urllib.request

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from websockets.sync.client import connect

from hydrohaptic.view.server import CommandError, parse_command


def test_parse_accepts_the_page_commands():
    assert parse_command('{"type": "estop"}') == {"type": "estop"}
    assert parse_command('{"type": "reset", "junk": 1}') == {"type": "reset"}
    assert parse_command('{"type": "scheme", "name": "rate-force"}')["name"] == "rate-force"
    c = parse_command('{"type": "input", "x": [1, -1, 0.25], "enable": false, '
                      '"source": "gamepad"}')
    assert c == {"type": "input", "x": [1.0, -1.0, 0.25], "enable": False,
                 "source": "gamepad"}


@pytest.mark.parametrize(("text", "reason"), [
    ('{"type": "input", "x": [NaN, 0, 0], "enable": true}', "not_finite"),
    ('{"type": "input", "x": [Infinity, 0, 0], "enable": true}', "not_finite"),
    ('{"type": "input", "x": [1.01, 0, 0], "enable": true}', "out_of_range"),
    ('{"type": "input", "x": [true, 0, 0], "enable": true}', "not_a_number"),
    ('{"type": "input", "x": ["0", 0, 0], "enable": true}', "not_a_number"),
    ('{"type": "input", "x": [0, 0], "enable": true}', "bad_axes"),
    ('{"type": "input", "x": [0, 0, 0], "enable": 1}', "bad_enable"),
    ('{"type": "input", "x": [0, 0, 0], "enable": true, "source": "ghost"}', "bad_source"),
    ('{"type": "scheme", "name": "warp-drive"}', "unknown_scheme"),
    ('{"type": "launch"}', "unknown_type"),
    ("[1, 2]", "not_an_object"),
    ("{nope", "not_json"),
    ('{"type": "estop", "pad": "' + "x" * 2000 + '"}', "too_long"),
])
def test_parse_rejects_bad_input_with_a_reason(text, reason):
    with pytest.raises(CommandError) as exc:
        parse_command(text)
    assert exc.value.reason == reason


@settings(max_examples=200, deadline=None)
@given(st.one_of(st.text(max_size=300), st.binary(max_size=300),
                 st.dictionaries(st.text(max_size=8), st.one_of(
                     st.floats(allow_nan=True, allow_infinity=True), st.booleans(),
                     st.text(max_size=8), st.lists(st.floats(), max_size=4)),
                     max_size=5).map(json.dumps)))
def test_parse_never_raises_anything_else_and_accepts_only_finite_axes(text):
    try:
        c = parse_command(text)
    except CommandError:
        return
    if c["type"] == "input":
        assert all(math.isfinite(v) and abs(v) <= 1.0 for v in c["x"])


def _get(url: str) -> tuple[int, bytes, str]:
    try:
        with urllib.request.urlopen(url, timeout=5) as r:
            return r.status, r.read(), r.headers.get("Content-Type", "")
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read(), ""


def test_static_files_scene_and_404(served):
    _, server = served
    code, body, ctype = _get(server.url)
    assert code == 200 and b"<canvas id=\"view3d\"" in body and ctype.startswith("text/html")
    code, body, ctype = _get(server.url + "app.js")
    assert code == 200 and b"function fk(" in body and "javascript" in ctype
    assert b"http://" not in body and b"https://" not in body  # nothing from a CDN
    code, body, _ = _get(server.url + "scene.json")
    scene = json.loads(body)
    assert [j["name"] for j in scene["joints"]] == ["swing", "boom", "stick", "bucket"]
    assert {g["name"] for g in scene["env"]} >= {"ground", "block"}
    for path in ("../pyproject.toml", "static/app.js", "nope", "%2e%2e/cli.py"):
        assert _get(server.url + path)[0] == 404


def test_other_origins_cannot_open_the_socket(served):
    _, server = served
    with pytest.raises(Exception, match="403"):
        connect(f"ws://127.0.0.1:{server.port}/ws", origin="http://evil.example")
    assert server.counts["rejected:origin"] == 1


def _states(ws, n: int, timeout: float = 10.0) -> list[dict]:
    out = []
    t_end = time.monotonic() + timeout
    while len(out) < n and time.monotonic() < t_end:
        m = json.loads(ws.recv(timeout=5))
        if m["type"] == "state":
            out.append(m)
    return out


def test_stream_rate_and_bad_commands_rejected_and_counted(served):
    session, server = served
    with connect(f"ws://127.0.0.1:{server.port}/ws") as ws:
        first = json.loads(ws.recv(timeout=5))
        assert first["type"] == "scene"
        states = _states(ws, 3)
        t0 = time.monotonic()
        states = _states(ws, 30)
        rate = (len(states) - 1) / (time.monotonic() - t0)
        assert len(states) == 30 and 10.0 < rate < 45.0  # 30 Hz asked; loaded CI tolerated
        assert all(b["t"] > a["t"] for a, b in zip(states, states[1:], strict=False))
        ws.send('{"type": "input", "x": [NaN, 0, 0], "enable": true, "source": "test"}')
        ws.send('{"type": "input", "x": [5, 0, 0], "enable": true, "source": "test"}')
        replies = [json.loads(ws.recv(timeout=5)) for _ in range(20)]
        reasons = [r["reason"] for r in replies if r["type"] == "rejected"]
        assert reasons == ["not_finite", "out_of_range"]
    assert server.counts["rejected"] == 2
    assert session.handle.t_input == -math.inf  # nothing reached the handle


def test_page_drives_the_safety_state_machine(served):
    session, server = served
    with connect(f"ws://127.0.0.1:{server.port}/ws") as ws:
        _states(ws, 2)

        def hold(x, enable, seconds):
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end:
                ws.send(json.dumps({"type": "input", "x": x, "enable": enable,
                                    "source": "test"}))
                time.sleep(0.03)

        hold([0.0, 0.0, 0.0], False, 0.3)
        hold([0.0, 0.0, 0.0], True, 0.4)   # rising edge of enable, handle centred
        assert session.ms.safety.active
        ws.send(json.dumps({"type": "scheme", "name": "rate-force"}))
        hold([0.6, 0.0, 0.0], True, 0.6)
        assert session.op.cfg.scheme == "rate-stiffness"  # refused while enabled
        assert session.counts["scheme_refused"] == 1
        assert any(abs(u) > 0.0 for u in session.ms.u)
        ws.send('{"type": "estop"}')
        hold([0.6, 0.0, 0.0], True, 0.3)
        s = session.ms.safety
        assert s.estop_latched and not s.active and all(u == 0.0 for u in session.ms.u)
        ws.send('{"type": "reset"}')
        hold([0.0, 0.0, 0.0], False, 0.4)
        assert not s.estop_latched
        ws.send(json.dumps({"type": "scheme", "name": "rate-force"}))
        hold([0.0, 0.0, 0.0], False, 0.2)
        assert session.op.cfg.scheme == "rate-force" and session.op.scheme.mode == "rate"
        # the page goes silent while enabled: its input expires, the machine stops
        hold([0.0, 0.0, 0.0], True, 0.4)
        hold([0.5, 0.0, 0.0], True, 0.4)
        assert s.active
    time.sleep(0.6)
    assert not session.ms.safety.active and session.handle.timeouts >= 1
    assert all(u == 0.0 for u in session.ms.u)


def test_a_client_that_never_reads_does_not_hold_up_another(served):
    session, server = served
    with connect(f"ws://127.0.0.1:{server.port}/ws") as lazy, \
            connect(f"ws://127.0.0.1:{server.port}/ws") as ws:
        assert lazy is not None
        ticks0 = session.n_ticks
        t0 = time.monotonic()
        states = _states(ws, 25)
        elapsed = time.monotonic() - t0
        assert len(states) == 25
    # the loop kept stepping (ticks plus the overrun-skipped ones cover the wall time)
    assert session.n_ticks - ticks0 > 0.3 * elapsed / session.cfg.base_period
