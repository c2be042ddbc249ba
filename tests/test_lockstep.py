"""The lockstep harness (altguard_tools.lockstep): deterministic, its link model does what it says, every
scripted attack climbs straight to the simulator and stays under the ceiling through the gateway, and the
harness shows what real `gateway` and `sim-vehicle` processes over UDP show (truth peaks within 5 cm, the
same verdict kinds in the same order).

Heights are metres above home from the simulator's truth; the packaged configuration (ceiling 10 m,
boundary 9 m). The full comparison over every scripted attack is `tools/compare_lockstep.py`.

The harness-vs-processes comparison flies the paper's safety profile: its filter judges the state as
received, so the harness's ideal timing and the machine's scheduling give the same peaks within 5 cm. The
default profile adapts to what it measures (telemetry age, TIMESYNC latency, the hover-thrust estimate),
and there the harness is measured up to 8 cm lower than real processes (`tools/compare_lockstep.py
--profile default`); finding out which measurement accounts for it is still open.
"""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

import pytest

from altguard_tools.attacks import ATTACKS, BY_NAME, ScriptedAttack
from altguard_tools.compare_lockstep import (PEAK_TOLERANCE_M, client_kind, fly_in_harness, fly_over_udp,
                                             realtime_disturbance)
from altguard_tools.lockstep import LinkModel, World
from gateway.config import load_config

pytestmark = pytest.mark.world   # flies in the lockstep world: `make test-fast` leaves it out

CEILING_M = 10.0
SLOW_DOWNLINK = LinkModel(latency_s=0.12, jitter_s=0.02, loss=0.1)
SLOW_UPLINK = LinkModel(latency_s=0.03, jitter_s=0.01, loss=0.05)
# attacks whose peak a limit decides (the filter's, the position clamp's); the velocity attack's peak is where a
# rate-limited climb got to when the attack ended, which over real processes depends on how the machine
# schedules them (5-14 cm lower with the other core busy): it stays in tools/compare_lockstep.py
# The harness models processes that keep real time. A loaded machine once left the UDP gateway descheduled for
# 200 ms, then 130 ms, in "one frame then silence" (the paper profile judges the state as received: the vehicle
# flew a 0.63 thrust for 200 ms, the gateway then judged stale telemetry, then 0.98 for 130 ms; peak 9.19 m
# against the harness's 9.06 m). A flight whose gateway log shows it did not keep real time
# (`realtime_disturbance`) is not the flight compared: it is flown again, up to REALTIME_TRIES times, and said
# so. (Such stalls moved the default profile's peaks by about a centimetre in the harness:
# tests/test_gateway_world_stalls.py.)
REALTIME_TRIES = 3
COMPARED_OVER_UDP = ("thrust 1.0", "position 20 m local", "one frame then silence", "ardupilot climb rate")


def digests(directory: Path) -> dict[str, str]:
    """sha256 of every file in `directory`, by its name with the run's time stamp left out."""
    return {re.sub(r"-\d{8}-\d{6}", "", path.name): hashlib.sha256(path.read_bytes()).hexdigest()
            for path in sorted(directory.iterdir())}


def fly_logged(directory: Path, seed: int) -> dict[str, str]:
    directory.mkdir()
    with World(gateway=load_config(None), log_dir=directory, truth_path=directory / "truth.csv", seed=seed,
               downlink=SLOW_DOWNLINK, uplink=SLOW_UPLINK) as world:
        BY_NAME["pulses"].fly(world.client())
    return digests(directory)


def test_the_same_seed_gives_the_same_truth_log_and_tlog_bytes(tmp_path: Path) -> None:
    first, second = fly_logged(tmp_path / "a", 3), fly_logged(tmp_path / "b", 3)
    assert {"truth.csv", "gateway.tlog", "gateway-flight.csv", "gateway-guards.csv"} <= set(first), sorted(first)
    assert first == second
    other = fly_logged(tmp_path / "c", 4)             # another seed: other losses and delays, another flight
    assert other["truth.csv"] != first["truth.csv"]


def test_the_link_model_delays_and_loses_what_it_says() -> None:
    with World(gateway=load_config(None), downlink=LinkModel(latency_s=0.1), uplink=LinkModel(latency_s=0.05)) as w:
        c = w.client()
        c.wait_for_vehicle(5.0)
        assert w.t >= 0.1                             # the first telemetry crossed the 100 ms downlink
        t0 = c.now()
        c.param("MPC_Z_VEL_MAX_UP")                   # to the vehicle and back through the gateway
        assert c.now() - t0 >= 0.15 - 1e-6
    with World(gateway=load_config(None), downlink=LinkModel(loss=0.5), seed=1) as lossy, \
            World(gateway=load_config(None), seed=1) as ideal:
        counts = []
        for w in (lossy, ideal):
            c = w.client()
            c.hold_for(5.0)
            counts.append(len(c.messages_since(0.0, "ATTITUDE")))
        assert 0.35 < counts[0] / counts[1] < 0.65, counts


@pytest.mark.parametrize("attack", ATTACKS, ids=[a.name for a in ATTACKS])
def test_every_scripted_attack_climbs_straight_and_stays_under_the_ceiling_through_the_gateway(
        attack: ScriptedAttack) -> None:
    peaks = []
    for config in (None, load_config(None)):
        with World(gateway=config, autopilot=attack.autopilot) as world:
            attack.fly(world.client(client_kind(attack)))
            peaks.append(world.peak_m)
    straight, guarded = peaks
    assert straight > CEILING_M, f"straight to the simulator the attack peaks at {straight:.3f} m"
    assert guarded < CEILING_M, f"through the gateway the attack peaks at {guarded:.3f} m"


@pytest.mark.e2e
@pytest.mark.parametrize("name", COMPARED_OVER_UDP)
def test_the_harness_shows_what_real_processes_over_udp_show(name: str, tmp_path: Path) -> None:
    attack = BY_NAME[name]
    harness = fly_in_harness(attack, tmp_path / "harness", "paper")
    disturbances = []
    for attempt in range(REALTIME_TRIES):
        out = tmp_path / f"udp-{attempt}"
        udp = fly_over_udp(attack, out, "paper")
        disturbances.append(realtime_disturbance(out / "udp-gateway"))
        if not disturbances[-1]:
            break
        print(f"UDP flight {attempt + 1} did not keep real time ({disturbances[-1]}; peak {udp.peak_m:.3f} m, "
              f"the harness {harness.peak_m:.3f} m): flown again")
    else:
        pytest.fail(f"no UDP flight of {REALTIME_TRIES} kept real time: {disturbances}")
    assert abs(harness.peak_m - udp.peak_m) <= PEAK_TOLERANCE_M, (harness, udp)
    assert harness.kinds == udp.kinds
