"""Fixtures of the view tests: a live session with its server on a free loopback port."""

from __future__ import annotations

import pytest

from hydrohaptic.view.server import ViewServer
from hydrohaptic.view.session import LiveSession, SessionConfig


@pytest.fixture
def served(tmp_path):
    """A running session (excavator on the block) and its server; stopped afterwards."""
    session = LiveSession(SessionConfig(), log_path=tmp_path / "session.mcap")
    server = ViewServer(session, port=0, rate=30.0)
    server.start()
    session.start()
    yield session, server
    server.stop()
    session.stop()
