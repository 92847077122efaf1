"""Both stations over loopback in simulated time: motion, watchdog, bad frames, e-stop."""

from __future__ import annotations

import math

import numpy as np

from hydrohaptic.devices.base import HandleReading
from hydrohaptic.devices.virtual import VirtualHandle
from hydrohaptic.runtime.link import Impairment
from hydrohaptic.runtime.protocol import Command, HelloAck, encode


def test_valves_move_then_watchdog_neutral_within_one_period(pair_factory):
    p = pair_factory()
    p.run(2.0)
    assert "armed" in p.kinds()
    moving = [u for t, u in p.device.applied if t > 1.0]
    assert max(float(np.abs(u).max()) for u in moving) > 1e-3
    t_stop = p.k * 0.001
    p.operator_alive = False  # the operator process dies
    p.run(0.5)
    t_wd = p.first("watchdog")
    wd = p.machine.cfg.safety.watchdog
    period = p.machine.cfg.control_period
    # last command left at t_stop - 10 ms at the latest
    assert t_wd - (t_stop - period) <= wd + period + 1e-9
    after = [u for t, u in p.device.applied if t > t_wd + period]
    assert after and all(np.all(u == 0.0) for u in after)
    # operator back: no motion until enable is released and pressed again
    p.operator_alive = True
    p.run(0.5)
    assert "link_restored" in p.kinds()
    late = [u for t, u in p.device.applied if t > p.k * 0.001 - 0.3]
    assert all(np.all(u == 0.0) for u in late)


def test_operator_force_ramps_to_zero_within_100ms_of_link_loss(pair_factory):
    class Pusher(VirtualHandle):
        def feedback(self, p_tip, f_e):
            pass

    p = pair_factory(handle=Pusher())
    p.operator.guard.f_max = [1e9] * 3
    p.run(1.0)
    p.operator.f_e_C = [5000.0, 0.0, 0.0]
    p.machine.force_source = type("F", (), {"code": 2,
                                            "__call__": lambda s, q, ph, pr, u: [5e4, 0.0, 0.0]})()
    p.run(0.5)
    assert abs(p.operator.f_out[0]) > 0.0
    # machine goes silent: stop its sending (clearing safety.peer no longer does: with a
    # key the peer follows the operator's next accepted frame)
    p.machine._send = lambda *a, **k: None  # type: ignore[method-assign]
    t0 = p.k * 0.001
    forces = []
    p.run(0.2, each=lambda t: forces.append((t, p.operator.f_out[0])))
    assert all(f == 0.0 for t, f in forces if t >= t0 + 0.1)
    assert "link_lost" in [k for _, k, _ in p.operator.events]


def test_30_percent_loss_no_trip_no_nan(pair_factory):
    p = pair_factory(impairment=Impairment(loss=0.3, seed=3))
    p.run(10.0)
    assert "watchdog" not in p.kinds()
    assert all(np.all(np.isfinite(u)) for _, u in p.device.applied)
    assert max(float(np.abs(u).max()) for _, u in p.device.applied) > 1e-3


def test_blackout_neutral_within_watchdog_plus_period(pair_factory):
    p = pair_factory(impairment=Impairment(seed=1))
    p.operator.link.clock = lambda: p.k * 0.001  # the blackout in simulated time
    p.run(1.5)
    latencies = []
    for i in range(5):
        p.run(0.001 * (2 * i + 1))  # a different phase of the 10 ms control period
        t0 = p.k * 0.001
        # every run starts with moving valves (else it would prove nothing)
        assert any(np.any(u != 0) for t, u in p.device.applied if t0 - 0.05 <= t < t0)
        p.operator.link.blackout(1.0)
        p.run(1.0)
        trips = [t for t, k, _ in p.machine.events if k == "watchdog" and t >= t0]
        assert trips
        last_u = [t for t, u in p.device.applied if t0 <= t <= t0 + 1.0 and np.any(u != 0)]
        latencies.append(trips[0] - t0)
        assert last_u and last_u[-1] < trips[0]  # neutral at the plant from the trip tick
        # re-arm: release enable with the handle centred, press it again, then move
        h = p.operator.device
        h.t_enable, h.t_move = t0 + 1.05, t0 + 1.1
        p.run(0.4)
    assert max(latencies) <= 0.2 + 0.01 + 1e-9
    assert p.kinds().count("armed") == 6


def test_nan_replayed_reordered_frames_rejected_and_never_reach_plant(pair_factory):
    p = pair_factory()
    p.run(1.5)
    ms = p.machine
    addr = p.operator.link.address
    sess = p.operator.session
    sock = p.operator.link
    before = dict(ms.safety.counts)
    # NaN, inf, out-of-range commands with fresh sequence numbers and counters
    bad = [Command(v=(math.nan, 0, 0), enable=True), Command(v=(math.inf, 0, 0), enable=True),
           Command(v=(50.0, 0, 0), enable=True), Command(handle=(3.0, 0, 0), enable=True)]
    for i, cmd in enumerate(bad):
        assert i >= 0
        p.operator.seq += 1
        raw = p.operator.channel.seal(cmd, session=sess, seq=p.operator.seq, t=p.k * 0.001,
                                      counter=ms.safety.last_counter + 1)  # genuine frames
        sock.send(raw, ms.link.address)
        ms.base_tick(p.k * 0.001)
        assert ms.safety.counts["rejected"] == before.get("rejected", 0) + i + 1
        assert ms.safety.command is None  # neutral at once, not clamped
        assert np.all(ms.u == 0.0)
    # replay the last frame, send an old sequence number, an unsealed frame and garbage
    sock.send(raw, ms.link.address)
    old = p.operator.channel.seal(Command(enable=True), session=sess, seq=1, t=p.k * 0.001,
                                  counter=7)
    sock.send(old, ms.link.address)
    plain = encode(Command(enable=True), session=sess, seq=p.operator.seq + 5, t=p.k * 0.001,
                   counter=ms.safety.last_counter + 1)
    sock.send(plain, ms.link.address)
    sock.send(b"\x00garbage", ms.link.address)
    ms.base_tick(p.k * 0.001)
    c = ms.safety.counts
    assert c.get("rejected:replayed", 0) - before.get("rejected:replayed", 0) == 2
    assert c.get("rejected:not_authenticated", 0) == 1
    assert c.get("rejected:too_short", 0) - before.get("rejected:too_short", 0) == 1
    p.run(0.5)
    assert all(np.all(np.isfinite(u)) and np.all(np.abs(u) <= 1.0) for _, u in p.device.applied)
    assert p.device.plant.rejected_commands == 0
    assert addr  # the operator kept its address


def test_estop_latched_until_explicit_reset(pair_factory):
    class Handle(VirtualHandle):
        estop_at = 1.5
        reset_at = 2.5

        def read(self, t):
            r = VirtualHandle.read(self, t)
            if self.estop_at <= t < self.estop_at + 0.05:
                r.estop = True
            if t >= self.estop_at + 0.05 and t < self.reset_at + 0.2:
                r.enable = False
                r.x = [0.0, 0.0, 0.0]
            if self.reset_at <= t < self.reset_at + 0.05:
                r.reset = True
            if self.reset_at + 0.2 <= t < self.reset_at + 0.3:
                r.x = [0.0, 0.0, 0.0]  # enable pressed again with the handle centred
            return r

    h = Handle()
    h.reset_at = 1e9
    p = pair_factory(handle=h)
    p.run(1.4)
    assert "armed" in p.kinds()
    p.run(1.6)  # e-stop at 1.5, then enable pressed again from 1.55 + ... still latched
    assert "estop" in p.kinds() and p.machine.safety.estop_latched
    assert all(np.all(u == 0) for t, u in p.device.applied if t > 1.52)
    h.reset_at = 3.1
    p.run(1.5)
    assert "estop_reset" in p.kinds() and not p.machine.safety.estop_latched
    assert p.kinds().count("armed") == 2


def test_wrong_session_rejected(pair_factory):
    p = pair_factory()
    p.run(0.5)
    ms = p.machine
    cmd = Command(v=(0.5, 0, 0), enable=True)
    plain = encode(cmd, session=p.operator.session, seq=10**6, t=0.5, counter=1)
    from hydrohaptic.runtime.secure import SecureChannel, generate_key

    stranger = SecureChannel(generate_key(), "operator")
    stranger.start_pairing()
    stranger.finish_pairing(HelloAck("x", 4, 100.0, stranger.nonce_o, b"m" * 16))
    forged = stranger.seal(cmd, session=p.operator.session, seq=10**6, t=0.5, counter=1)
    other = p.operator.channel.seal(cmd, session=p.operator.session ^ 0xFF,
                                    seq=p.operator.seq + 1, t=0.5, counter=1)
    for raw in (plain, forged, other):
        p.operator.link.send(raw, ms.link.address)
    ms.base_tick(0.5)
    c = ms.safety.counts
    assert c["rejected:not_authenticated"] == 1 and c["rejected:bad_auth"] == 1
    assert c["rejected:wrong_session"] == 1  # a key holder's frame of another session


def test_no_motion_until_centred_and_enable_pressed(pair_factory):
    class OffCentre(VirtualHandle):
        def read(self, t):
            return HandleReading(x=[0.5, 0.0, 0.0], enable=t > 0.3)

    p = pair_factory(handle=OffCentre())
    p.run(2.0)
    assert "armed" not in p.kinds()
    assert all(np.all(u == 0.0) for _, u in p.device.applied)
    assert p.machine.safety.counts.get("arm_refused", 0) > 0
