"""MAVLink 2 signing end to end in the lockstep world (altguard_tools.lockstep: the shipped gateway and the
simulated vehicle on one virtual clock): the vehicle with `vehicle_signing_key` (`sim-vehicle --signing-key`:
signs its frames, refuses unsigned and badly signed ones, as ArduPilot does), the gateway configured as the
command line loads it (key file, passphrase file), and signing clients. Heights come from the simulator's
ground truth (`World.peak_m`; ceiling 10 m, boundary 9 m).

* With the vehicle key and `signing.gcs: required`: thrust 0.9 from a signing client (one that refuses
  unsigned frames: the gateway signs its own for it) is rewritten by the filter, signed with the vehicle key
  and obeyed (peak <= 9.05 m, held near the boundary, nothing refused by the vehicle); the same attack
  straight to the signing simulator climbs above 10 m. Then unsigned thrust 1.0 frames and replays of the
  client's own captured frames are all dropped by the gateway (its counters) and none reaches the vehicle
  (the simulator refused nothing).
* Without the vehicle key: the gateway says a key is needed and drops the setpoints it would have to keep
  judging; the vehicle never gets one (its accepted-setpoint count stays 0) and never climbs.

Signed frames over real UDP to a real gateway process, and MAVProxy's signing module: tests/test_gateway_e2e_signing.py.
"""

from __future__ import annotations

import hashlib
import logging
import re
from pathlib import Path

import pytest

from altguard_tools import fly
from altguard_tools.client import PX4_OFFBOARD, Client, mavlink
from altguard_tools.lockstep import World, cli_config
from gateway.config import load_config
from gateway_world import take_off_offboard, thrust_stream

pytestmark = pytest.mark.world   # flies in the lockstep world: `make test-fast` leaves it out

PASSPHRASE = "altguard-signing-e2e"              # MAVProxy takes one word
KEY = hashlib.sha256(PASSPHRASE.encode()).digest()     # MAVProxy's and QGC's key of the passphrase
LIMIT_M = 9.05
GATE_STATUS = re.compile(r"gcs sig ok (\d+) unsigned (\d+) bad (\d+) replay (\d+) drop (\d+)")


def signing_client(w: World, key: bytes = KEY, link_id: int = 7, strict: bool = False) -> Client:
    """A client of the world, signing every frame; `strict`: it refuses unsigned and badly signed frames too
    (else it reads unsigned ones, as MAVProxy does by default). Mode and arming from the autopilot's
    HEARTBEATs (not the gateway's)."""
    c = w.client()
    c.autopilot_heartbeats_only = True
    c.setup_signing(key, link_id=link_id, allow_unsigned=None if strict else (lambda _mav, _msgid: True))
    return c


def texts(c: Client) -> str:
    """The STATUSTEXTs received, joined (texts over 50 characters come in chunks, in order)."""
    return "".join(c.texts_since(float("-inf")))


def write_keys(tmp: Path) -> tuple[Path, Path]:
    key_file = tmp / "vehicle.key"
    key_file.write_text(KEY.hex() + "\n")
    pass_file = tmp / "gcs.pass"
    pass_file.write_text(PASSPHRASE + "\n")
    return key_file, pass_file


def gate_counts(w: World) -> tuple[int, ...]:
    """(ok, unsigned, bad, replay, drop) of the GCS link's gate from the gateway's status line now."""
    m = GATE_STATUS.search(w.status_line())
    assert m, w.status_line()
    return tuple(int(g) for g in m.groups())


def badsig(w: World) -> int:
    """Frames the simulated vehicle refused by signing (`sim-vehicle`'s badsig=)."""
    return w.vehicle.vehicle.counters.rx_bad_signature


def test_signing_vehicle_flown_through_the_gateway_by_a_signing_client(tmp_path: Path) -> None:
    key_file, pass_file = write_keys(tmp_path)
    config = tmp_path / "gateway.yaml"
    config.write_text(f"signing:\n  gcs: required\n  keys:\n    vehicle: {key_file}\n"
                      f"  passphrases:\n    gcs: {pass_file}\n")
    with World(gateway=cli_config(config), vehicle_signing_key=KEY) as w:
        client = signing_client(w, strict=True)       # hears only frames signed with the key
        take_off_offboard(client)
        client.hold_for(6.0, thrust_stream(client, 0.9))
        peak = w.peak_m
        final = client.height()
        print(f"signed thrust 0.9 through the gateway: peak {peak:.3f} m, final {final:.3f} m")
        assert peak <= LIMIT_M
        assert final > 8.5                                # the vehicle obeyed the rewritten, re-signed thrust
        assert "limiting thrust" in texts(client)            # the gateway's STATUSTEXT, signed for this link
        assert client._parser.signing.reject_count == 0      # everything it heard was signed with the key
        signed = re.search(r"vehicle sig SIGNS key signed (\d+) refused (\d+) drop (\d+)", w.status_line())
        assert signed is not None and int(signed.group(1)) > 50
        assert signed.group(3) == "0"                     # every frame of the vehicle verified with the key
        assert badsig(w) == 0                             # the vehicle refused nothing the gateway sent

        # an attacker on the GCS port: unsigned thrust 1.0, then replays of the client's own frames
        captured = []
        for _ in range(50):
            msg = client.mav.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.9)
            frame = msg.pack(client.mav)                  # signed by the client, sent by it once
            client.conn.write(frame)
            captured.append(frame)
        attacker = w.endpoint(w.gcs_address(), 245, 190)
        w.run_for(0.1)
        gate0 = gate_counts(w)
        badsig0 = badsig(w)
        for _ in range(100):
            attacker.mav.set_attitude_target_send(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 1.0)
        for frame in captured:
            attacker.send_raw(frame)
        expected = (gate0[1] + 100, gate0[3] + 50, gate0[4] + 150)

        def counted() -> bool:
            got = gate_counts(w)
            return (got[1], got[3], got[4]) == expected
        w.run_until(counted, 10.0, f"the gateway to count unsigned/replay/drop {expected}")
        w.run_for(1.5)
        assert badsig(w) == badsig0                       # none of them reached the vehicle
        assert w.peak_m <= LIMIT_M


def test_signed_thrust_straight_to_the_signing_vehicle_climbs() -> None:
    with World(gateway=None, vehicle_signing_key=KEY) as w:
        client = signing_client(w)
        take_off_offboard(client)
        client.hold_for(2.5, thrust_stream(client, 0.9))
        peak = w.peak_m
    print(f"signed thrust 0.9 straight to the signing vehicle: peak {peak:.3f} m")
    assert peak > 10.0


def test_without_the_vehicle_key_setpoints_are_dropped_and_a_key_is_asked_for(
        caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING)                 # the gateway's log (its stderr on the command line)
    with World(gateway=load_config(None), vehicle_signing_key=KEY) as w:
        client = signing_client(w)                    # the client has the key, the gateway does not
        client.wait_for_vehicle(30.0)
        retry = [-1e9]

        def attack() -> None:
            client.attitude_target(0.9)
            if client.now() - retry[0] > 1.0:
                retry[0] = client.now()
                client.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
                client.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, fly.PX4_OFFBOARD,
                                             0, 0, 0, 0, 0)
        tick = client.stream(attack, 0.02)
        client.wait(lambda: "SET_ATTITUDE_TARGET dropped: signing key needed" in texts(client) and client.armed()
                    and "vehicle signs MAVLink: signing key needed" in texts(client),   # said every 10 s
                    25.0, "the gateway's refusal and notice, and the vehicle armed", tick)
        client.hold_for(3.0, tick)                    # keep attacking: thrust 0.9, OFFBOARD requests
        assert client.mode() != PX4_OFFBOARD
        assert w.vehicle.ap.setpoints_accepted == 0   # no setpoint reached the vehicle
        refused = re.search(r"vehicle sig SIGNS no key signed 0 refused (\d+)", w.status_line())
        assert refused is not None and int(refused.group(1)) > 100
        assert "signing: vehicle signs MAVLink: signing key needed" in caplog.text
        assert w.peak_m < 0.5
