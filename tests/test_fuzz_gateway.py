"""Fuzz both ports of the gateway (tools/fuzz.py's harness, seeded, a few seconds): random valid-CRC frames of
random message ids and payloads, garbled, truncated, concatenated datagrams, unknown incompat flags, random
targets and source ids, from GCS peers and from vehicle-port peers that are not the vehicle. No frame that
reaches the (fake) vehicle may be of a message the policy does not pass unless a guard hook let it out or the
gateway made it; no vehicle-port peer's frame and no claim of the vehicle's system id may reach it; nothing
crashes. The check itself is shown to catch what the gateway let through before it had one vehicle peer."""

from __future__ import annotations


import pytest


from altguard_tools import fuzz  # noqa: E402


@pytest.fixture
def harness():
    made = []

    def make(seed: int, gate: bool = True) -> fuzz.FuzzHarness:
        h = fuzz.FuzzHarness(seed, gate=gate).start()
        made.append(h)
        return h
    yield make
    for h in made:
        h.close()


@pytest.mark.io
@pytest.mark.parametrize("seed", [1, 2])
def test_no_unjudged_frame_reaches_the_vehicle(harness, seed: int) -> None:
    rep = harness(seed).run(12_000)
    print(f"seed {seed}: {rep.frames_sent} frames, {rep.frames_per_s} frames/s; forwarded {rep.forwarded} "
          f"(judged {rep.forwarded_judged}); verdicts {rep.verdicts}; dropped {rep.dropped}; crashes {rep.crashes}, "
          f"guard errors {rep.guard_errors}; violations {rep.violations} {rep.examples[:3]}")
    assert rep.violations == 0, rep.examples
    assert not any(rep.crashes.values()) and rep.guard_errors == 0
    # the fuzz reached every part that judges: not a vacuous pass
    assert rep.read_gcs > 5_000 and rep.read_vehicle_port > 3_000
    assert rep.forwarded > 1_000 and rep.forwarded_judged > 10 and rep.verdicts.get("rewrite", 0) > 0
    assert rep.denied > 500
    d = rep.dropped
    assert d["foreign (vehicle port)"] == rep.read_vehicle_port and d["claims (GCS port)"] > 300
    assert d["malformed stretches"] > 500 and d["unknown msgid"] > 10


@pytest.mark.io
def test_the_check_catches_the_gateway_without_its_vehicle_peer_gate(harness) -> None:
    rep = harness(3, gate=False).run(4_000)
    print(f"without the vehicle peer gate: violations {rep.violation_kinds}")
    kinds = rep.violation_kinds
    assert kinds.get("unjudged frame forwarded from a vehicle-port peer", 0) > 50
    assert kinds.get("a vehicle-port peer's frame forwarded", 0) > 50
    assert kinds.get("a frame claiming the vehicle's system id forwarded", 0) > 50
    assert "unjudged frame forwarded from a GCS" not in kinds        # the GCS side was judged all along
