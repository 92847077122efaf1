"""A bounded subset of bench/attacks.py that tests/runtime/test_secure.py does not cover:
a stranger's takeover 2.5 s after a link loss, and junk and fuzzed datagrams through both
full stations over UDP (half from the peer's own port) while the operator drives. Nothing
of the attacker's is accepted, no valve moves for it, the genuine operator keeps driving."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import pytest


@pytest.fixture(scope="module")
def attacks() -> ModuleType:
    path = Path(__file__).resolve().parents[2] / "bench" / "attacks.py"
    spec = importlib.util.spec_from_file_location("bench_attacks", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def test_no_takeover_after_a_link_loss(attacks: ModuleType) -> None:
    r = attacks.takeover(50)
    c = r["counts"]["machine_attacker"]
    assert c["received"] == 103 and c["accepted"] == 0
    assert c["rejected:replayed"] == 1  # the operator's own hello, replayed
    assert r["watchdog_tripped_at_loss"] and r["session_kept"]
    assert r["valves_moved_for_attacker"] == 0.0
    assert r["genuine_after"]["armed_again"] and r["genuine_after"]["moved_after"] > 1e-3
    assert r["genuine_rejected"] == 0 and r["ok"]


def test_fuzzed_datagrams_through_both_stations(attacks: ModuleType) -> None:
    r = attacks.fuzz(4000, 1000, seed=11)
    c = r["counts"]
    assert r["attacker_accepted"] == 0 and r["watchdog_trips"] == 0
    assert c["machine_attacker"]["received"] == 4000
    assert c["operator_attacker"]["received"] == 1000
    for side in ("machine_genuine", "operator_genuine"):
        assert c[side]["received"] > 0 and c[side]["accepted"] == c[side]["received"]
    assert r["valves_moving_ticks_fraction"] > 0.5 and r["ok"]
