"""datalog.sink.BatchingSink: per-topic blocks, the same log as one message at a time."""

from __future__ import annotations

import re
import time

import numpy as np
import pytest

from hydrohaptic.datalog import LogWriter, read_log
from hydrohaptic.datalog import sink as sink_mod
from hydrohaptic.datalog.sink import BatchingSink, LogError


class Recorder:
    """A sink that records every call (the reference: what reaches the writer)."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, str, object]] = []
        self.flushes = 0
        self.closed = 0

    def write(self, topic, t, **fields):
        self.calls.append(("write", topic, (t, {k: np.array(v) for k, v in fields.items()})))

    def write_block(self, topic, t, **fields):
        self.calls.append(("block", topic, (np.array(t), {k: np.array(v)
                                                        for k, v in fields.items()})))

    def flush(self):
        self.flushes += 1

    def close(self):
        self.closed += 1

    def rows(self, topic):
        """The messages of ``topic`` in the order they reached the recorder."""
        out = []
        for kind, tp, (t, f) in self.calls:
            if tp != topic:
                continue
            if kind == "write":
                out.append((float(t), {k: v.tolist() for k, v in f.items()}))
            else:
                for i in range(len(t)):
                    out.append((float(t[i]), {k: v[i].tolist() for k, v in f.items()}))
        return out


def test_blocks_per_topic_values_copied_and_events_straight_through():
    rec = Recorder()
    s = BatchingSink(rec, block=4, max_age_s=60.0)
    u = np.zeros(2)
    want = []
    for i in range(10):
        u[:] = (i, -i)  # the caller's array changes in place after each write
        s.write("/machine/valve_cmd", i * 1e-3, u=u)
        want.append((i * 1e-3, {"u": [float(i), float(-i)]}))
        if i == 5:
            s.write("/runtime/events", i * 1e-3, kind="k", detail="d")
            # the event reaches the writer at once, not buffered
            assert rec.calls[-1][0:2] == ("write", "/runtime/events")
    # first message direct (the writer checks topic and fields), then blocks of 4
    kinds = [(k, len(p[0]) if k == "block" else 1) for k, tp, p in rec.calls
             if tp == "/machine/valve_cmd"]
    assert kinds == [("write", 1), ("block", 4), ("block", 4)]
    s.flush()
    assert rec.flushes == 1
    assert rec.rows("/machine/valve_cmd") == want
    s.close()
    s.close()
    assert rec.closed == 1


def test_changed_fields_or_lengths_keep_the_order():
    rec = Recorder()
    s = BatchingSink(rec, block=100, max_age_s=60.0)
    msgs = [(0.0, {"f": [1.0, 2.0, 3.0]}), (0.1, {"f": [4.0, 5.0, 6.0]}),
            (0.2, {"f": [7.0, 8.0]}), (0.3, {"f": [9.0, 10.0]}),
            (0.4, {"f": np.array([1, 2, 3])}), (0.5, {"f": 2.5}),
            (0.6, {"f": [0.0, 1.0, 2.0], "g": 1.0}), (0.65, {"f": [1.0] * 3, "h": 2.0}),
            (0.7, {"f": [float("nan")] * 3}), (0.8, {"g": 3.0})]
    for t, f in msgs:
        s.write("/truth/endpoint_force", t, **f)
    s.close()
    got = rec.rows("/truth/endpoint_force")
    assert [t for t, _ in got] == [t for t, _ in msgs]
    for (_, g), (_, w) in zip(got, msgs, strict=True):
        assert set(g) == set(w)
        for k in w:
            np.testing.assert_array_equal(g[k], np.asarray(w[k], dtype=float))


def test_oldest_message_handed_on_and_flushed_within_max_age():
    rec = Recorder()
    s = BatchingSink(rec, block=1000, max_age_s=0.05)
    s.write("/machine/valve_cmd", 0.0, u=[0.0])
    s.write("/machine/valve_cmd", 0.001, u=[1.0])
    assert len(rec.calls) == 1 and rec.flushes == 0  # the second one waits
    time.sleep(0.06)
    s.write("/machine/valve_cmd", 0.002, u=[2.0])
    assert rec.flushes == 1
    assert [t for t, _ in rec.rows("/machine/valve_cmd")] == [0.0, 0.001, 0.002]


def test_bad_input_fails_at_the_call_as_without_batching(tmp_path):
    with pytest.raises(LogError, match="block must be"):
        BatchingSink(Recorder(), block=0)
    with pytest.raises(LogError, match="max_age_s"):
        BatchingSink(Recorder(), max_age_s=0.0)
    w = LogWriter(tmp_path / "a.mcap", {})
    s = BatchingSink(w)
    assert s.max_age_s == w.flush_interval == 0.5
    with pytest.raises(LogError, match="unknown topic"):
        s.write("/no/such", 0.0, x=[1.0])
    s.write("/machine/valve_cmd", 0.0, u=[0.0])
    with pytest.raises(LogError, match="no field 'v'"):
        s.write("/machine/valve_cmd", 0.1, v=[0.0])  # unknown field: straight to writer
    with pytest.raises(LogError, match="not a flat sequence of numbers"):
        s.write("/machine/valve_cmd", 0.2, u=[10**400])  # as the writer says it, at once
    s.close()
    assert read_log(tmp_path / "a.mcap").topic("/machine/valve_cmd")["u"].tolist() == [[0.0]]


def _passthrough(writer, *args, **kwargs):
    return writer


def _run(tmp_path, name, monkeypatch, batched, log_format="mcap", duration=2.0):
    from hydrohaptic import load_machine
    from hydrohaptic.closedloop import run_closed_loop

    path = tmp_path / name
    with monkeypatch.context() as m:
        if not batched:
            m.setattr(sink_mod, "BatchingSink", _passthrough)
        run_closed_loop(load_machine("excavator-20t"), scheme="rate-stiffness",
                        operator="force-target", env="block", duration=duration, seed=3,
                        log_path=path, log_format=log_format)
    return path


def _events(log):
    return [{**e, "detail": re.sub(r"session \d+", "session N", e["detail"])}
            for e in log.events()]


def _same_topics(a, b):
    assert a.topics == b.topics
    for topic in a.topics:
        if topic == "/runtime/events":
            # the pairing's session number is random per run; the rest is the same
            assert _events(a) == _events(b) and _events(a)
            continue
        ta, tb = a.topic(topic), b.topic(topic)
        assert sorted(ta) == sorted(tb), topic
        for k in ta:
            assert ta[k].shape == tb[k].shape, (topic, k)
            np.testing.assert_array_equal(ta[k], tb[k], err_msg=f"{topic}.{k}")


def test_closed_loop_log_same_topic_by_topic_with_and_without_batching(tmp_path, monkeypatch):
    from mcap.reader import make_reader

    plain = _run(tmp_path, "plain.mcap", monkeypatch, batched=False)
    batched = _run(tmp_path, "batched.mcap", monkeypatch, batched=True)
    a, b = read_log(plain), read_log(batched)
    assert {"/machine/valve_cmd", "/master/state", "/truth/joint_state",
            "/runtime/events"} <= set(a.topics)
    assert len(a.topic("/truth/joint_state")["t"]) >= 300  # 200 Hz: blocks of 256 and more
    _same_topics(a, b)
    # across topics the file order differs; a reader in log-time order sees times sorted
    # and, per topic, the messages of the unbatched file in the same order
    with open(batched, "rb") as fh:
        times = [m.log_time for _, _, m in make_reader(fh).iter_messages(log_time_order=False)]
    assert times != sorted(times)
    for path in (plain, batched):
        with open(path, "rb") as fh:
            times = [m.log_time for _, _, m in make_reader(fh).iter_messages(
                log_time_order=True)]
        assert times == sorted(times)


def test_closed_loop_ros2_log_same_with_and_without_batching(tmp_path, monkeypatch):
    pytest.importorskip("rosbags")
    from hydrohaptic.datalog.ros2_log import read_ros2_log

    plain = _run(tmp_path, "plain.mcap", monkeypatch, False, "ros2", duration=0.5)
    batched = _run(tmp_path, "batched.mcap", monkeypatch, True, "ros2", duration=0.5)
    _same_topics(read_ros2_log(plain), read_ros2_log(batched))


def test_a_recorder_writes_what_write_would():
    """``recorder(log, topic, *names)``: on a BatchingSink the values go straight into the
    topic's rows, and the writer receives exactly the calls that ``write`` with the same
    fields gives (the first message direct, blocks, a changed length and a bad value passed
    on as write passes them); on any other sink it is ``write`` itself."""
    from hydrohaptic.datalog.sink import Recorders, recorder

    msgs = [(i * 1e-3, [float(i), 2.0 * i], float(-i)) for i in range(9)]
    msgs.insert(5, (0.0045, [1.0, 2.0, 3.0], 0.5))  # another length: passed on, rebuffered
    msgs.insert(7, (0.0055, [np.nan, 1.0], 7))  # NaN and an int are numbers
    msgs.insert(8, (0.0058, [1.0, 1.0], "x"))  # not a number: passed on to the writer
    results = []
    for use_recorder in (True, False):
        rec = Recorder()
        s = BatchingSink(rec, block=3, max_age_s=60.0)
        write = recorder(s, "/x", "u", "k")
        for t, u, k in msgs:
            if use_recorder:
                write(t, np.array(u), k)
            else:
                s.write("/x", t, u=np.array(u), k=k)
        assert ("write", "/x") in [c[:2] for c in rec.calls[1:]]  # the string went on
        s.close()
        results.append(([(c[0], c[1], len(c[2][0]) if c[0] == "block" else 1)
                         for c in rec.calls], rec.rows("/x")))
    assert results[0][0] == results[1][0]
    a, b = results[0][1], results[1][1]
    assert len(a) == len(b) == len(msgs)
    for (ta, fa), (tb, fb) in zip(a, b, strict=True):
        assert ta == tb
        np.testing.assert_array_equal(fa["u"], fb["u"])
        assert fa["k"] == fb["k"]
        assert type(fa["k"]) is type(fb["k"])
    # any other sink: the recorder is its write
    plain = Recorder()
    recorder(plain, "/y", "f")(0.25, [1.0, 2.0])
    assert plain.rows("/y") == [(0.25, {"f": [1.0, 2.0]})]
    # Recorders: one recorder a topic, made again for another log
    recs = Recorders()
    s1, s2 = BatchingSink(Recorder()), BatchingSink(Recorder())
    r1 = recs.get(s1, "/z", "f")
    assert recs.get(s1, "/z", "f") is r1 and recs.get(s2, "/z", "f") is not r1
