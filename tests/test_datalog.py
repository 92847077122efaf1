"""MCAP logs: round trip, metadata, bad input, small chunks on disk early."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hydrohaptic.datalog import LogError, LogWriter, read_log


def test_round_trip_and_metadata(tmp_path: Path) -> None:
    p = tmp_path / "run.mcap"
    with LogWriter(p, {"machine": "excavator-20t", "params": {"K_r": 0.05}}) as log:
        for k in range(10):
            log.write("/machine/joint_state", k * 0.01, q=np.arange(4) * k, qd=[0, 0, 0, 0])
        log.write("/runtime/events", 0.05, kind="watchdog", detail="no command for 0.2 s")
    data = read_log(p)
    assert data.metadata == {"machine": "excavator-20t", "params": {"K_r": 0.05}}
    js = data.topic("/machine/joint_state")
    np.testing.assert_allclose(js["q"][3], [0, 3, 6, 9])
    np.testing.assert_allclose(js["t"], np.arange(10) * 0.01)
    assert data.events()[0]["kind"] == "watchdog"


def test_unknown_topic_missing_file_and_corrupt_file(tmp_path: Path) -> None:
    with LogWriter(tmp_path / "a.mcap", {}) as log, pytest.raises(LogError, match="unknown topic"):
        log.write("/nope", 0.0, x=1)
    with pytest.raises(LogError, match="no such log file"):
        read_log(tmp_path / "missing.mcap")
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(LogError, match="not a readable MCAP log"):
        read_log(bad)
    with pytest.raises(LogError, match="folder"):
        LogWriter(tmp_path / "no" / "x.mcap", {})
    with pytest.raises(LogError, match="no messages on '/machine/pressures'"):
        read_log(tmp_path / "a.mcap").topic("/machine/pressures")


def test_small_chunks_reach_the_disk_before_close(tmp_path: Path) -> None:
    p = tmp_path / "live.mcap"
    log = LogWriter(p, {}, chunk_size=4096)
    for k in range(2000):
        log.write("/machine/valve_cmd", k * 1e-3, u=[0.0, 0.1, -0.1, 0.0])
    assert p.stat().st_size > 4096  # chunks written while the log is still open
    log.close()
