"""Adversarial review of the live link (H8): frames reflected back to their sender.
Each test failed on the code before its fix (the commit that adds it says what it allowed)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from hydrohaptic.devices.virtual import VirtualHandle
from hydrohaptic.runtime.harness import RecordingMachine
from hydrohaptic.runtime.protocol import T_HELLO
from hydrohaptic.runtime.secure import generate_key
from hydrohaptic.runtime.session import SimulatedSession


def _session(key: bytes) -> SimulatedSession:
    """Both stations over loopback UDP with the station key ``key`` (a virtual handle:
    enable at 0.3 s, motion from 0.5 s)."""
    return SimulatedSession(RecordingMachine(), VirtualHandle(), scheme="rate-force",
                            link="udp", key=key)


def _tap_hellos(s: SimulatedSession, into: list[bytes],
                before: Callable[[bytes, tuple[str, int]], None] | None = None) -> None:
    """Record every hello the operator sends (what a sniffer sees); ``before`` runs on
    each one before it leaves."""
    link = s.operator.link
    assert link is not None
    send = link.send  # before the link's impairment: what leaves the host

    def tap(data: bytes, addr: tuple[str, int]) -> None:
        if data[3] == T_HELLO:
            into.append(data)
            if before is not None:
                before(data, addr)
        send(data, addr)

    link.send = tap  # type: ignore[method-assign]


def _genuine_drives(s: SimulatedSession) -> bool:
    ms, op = s.machine, s.operator
    assert op.link is not None
    return (ms.safety.session == op.session and ms.safety.peer == op.link.address
            and any(k == "armed" for _, k, _ in ms.events)
            and any(float(np.abs(u).max()) > 0.0 for _, u in s.device.applied))  # type: ignore[attr-defined]


def test_operator_hello_reflected_back_does_not_delay_pairing() -> None:
    """The operator's own hello (sealed under the pairing key, its own session id) sent
    back to it from the machine's port. Before: the operator took it for a machine frame,
    moved its last received sequence number to the hello's and then refused the
    machine's answers as ``reordered`` until the machine's sequence caught up (here
    5 s of hellos to an unreachable machine: 0.5 s of refused answers)."""
    s = _session(generate_key())
    try:
        op, ms = s.operator, s.machine
        assert op.link is not None and ms.link is not None
        sent: list[bytes] = []
        _tap_hellos(s, sent)
        op.link.blackout(5.0)  # the machine unreachable for 5 s: 50 hellos
        s.run(5.0)
        assert op.paired is None and op.seq >= 50
        ms.link._raw_send(sent[-1], op.link.address)  # reflected, from the machine's port
        s.run(0.2)  # the next hello (0.1 s) is answered at once
        assert op.paired is not None
        assert op.counts.get("rejected:reordered", 0) == 0
        assert op.counts.get("rejected:unexpected_type", 0) == 1
    finally:
        s.close()
