"""MAVLink 2 signing on the wire: real `sim-vehicle --signing-key` (signs its frames, refuses unsigned and badly
signed ones, as ArduPilot does) and `gateway` processes over loopback UDP, and signing clients (pymavlink
`setup_signing`, MAVProxy's `signing` module with a passphrase). Heights come from the simulator's ground
truth (ceiling 10 m, boundary 9 m). Two flights, what only processes show (the processes' wall clocks in the
signing timestamps, real sockets, the key and passphrase files read by the command line); the same logic,
the straight-to-the-simulator leg and the flight without the vehicle key are tested in the lockstep world:
tests/test_gateway_world_signing.py.

* With the vehicle key and `signing.gcs: required`: thrust 0.9 from a signing client (one that refuses
  unsigned frames: the gateway signs its own for it) is rewritten by the filter, signed with the vehicle key
  and obeyed (peak <= 9.05 m, held near the boundary, nothing refused by the vehicle). Then unsigned thrust
  1.0 frames and replays of the client's own captured frames are all dropped by the gateway (its counters)
  and none reaches the vehicle (the simulator refused nothing).
* MAVProxy: unsigned, its arm command is dropped by the gateway (`required_for_control`; counted, and said on
  stderr and in a STATUSTEXT, which MAVProxy shows only from the component it targets); after
  `signing key PASSPHRASE` the same command is accepted by the vehicle.
"""

from __future__ import annotations

import hashlib
import re
import time
from pathlib import Path

import pytest

from gateway_e2e import HeadlessMavproxy
from support import truth_flushed, wait_until

from altguard_tools import fly  # noqa: E402
from altguard_tools.client import Client  # noqa: E402

pytestmark = pytest.mark.e2e

PASSPHRASE = "altguard-signing-e2e"              # MAVProxy takes one word
KEY = hashlib.sha256(PASSPHRASE.encode()).digest()     # MAVProxy's and QGC's key of the passphrase
LIMIT_M = 9.05
# the gateways run with -v: the full status line (signing counters), not the short default
GATE_STATUS = re.compile(r"gcs sig ok (\d+) unsigned (\d+) bad (\d+) replay (\d+) drop (\d+)")


def full_thrust(_client: Client) -> tuple[float, float, float, float]:
    return 0.0, 0.0, 0.0, 0.9


def signing_client(url: str, key: bytes = KEY, link_id: int = 7, strict: bool = False) -> Client:
    """The tools' client over UDP, signing every frame; `strict`: it refuses unsigned and badly signed frames
    too (else it reads unsigned ones, as MAVProxy does by default)."""
    client = Client.udp(url)
    client.setup_signing(key, link_id=link_id, sign_outgoing=True,
                         allow_unsigned=None if strict else (lambda _mav, _msgid: True))
    return client


def texts(client: Client) -> str:
    """The STATUSTEXTs received, joined (texts over 50 characters come in chunks, in order)."""
    return "".join(fly.statustexts(client))


def write_keys(tmp: Path) -> tuple[Path, Path]:
    key_file = tmp / "vehicle.key"
    key_file.write_text(KEY.hex() + "\n")
    pass_file = tmp / "gcs.pass"
    pass_file.write_text(PASSPHRASE + "\n")
    return key_file, pass_file


def last(log: Path, pattern: str) -> re.Match[str] | None:
    """The last match of `pattern` in a process's log."""
    matches = list(re.finditer(pattern, log.read_text(errors="replace")))
    return matches[-1] if matches else None


def sim_count(log: Path, name: str) -> int:
    m = last(log, rf"\b{name}=(\d+)")
    assert m is not None, f"no {name}= in {log}"
    return int(m.group(1))


def sim_status_lines(log: Path) -> int:
    """How many status lines (one a second) the simulator has written."""
    return log.read_text(errors="replace").count("sim-vehicle t=")


def gate_counts(log: Path) -> tuple[int, ...] | None:
    """(ok, unsigned, bad, replay, drop) of the GCS link's gate from the gateway's last status line."""
    m = last(log, GATE_STATUS.pattern)
    return tuple(int(g) for g in m.groups()) if m else None


def peak_height(truth_log: Path) -> float:
    return max(-z for z in fly.read_truth(truth_flushed(truth_log))["z"])


def test_signing_vehicle_flown_through_the_gateway_by_a_signing_client(tmp_path: Path) -> None:
    key_file, pass_file = write_keys(tmp_path)
    config = tmp_path / "gateway.yaml"
    config.write_text(f"signing:\n  gcs: required\n  keys:\n    vehicle: {key_file}\n"
                      f"  passphrases:\n    gcs: {pass_file}\n")
    procs = fly.Processes()
    client = attacker = None
    try:
        setup = fly.start_stack(procs, tmp_path, "signed", True, ("-v", "--config", str(config)),
                                ("--signing-key", str(key_file)))
        sim_log, gw_log = tmp_path / "signed-sim.log", tmp_path / "signed-gateway.log"
        client = signing_client(setup.client_url, strict=True)   # hears only frames signed with the key
        fly.take_off_offboard(client)
        fly.fly(client, 12.0, full_thrust)      # the default profile: held lower until the hover thrust is estimated
        client.pump()
        peak = peak_height(setup.truth_log)
        final = client.height()
        print(f"signed thrust 0.9 through the gateway: peak {peak:.3f} m, final {final:.3f} m")
        assert peak <= LIMIT_M
        # the vehicle obeyed the rewritten, re-signed thrust: it climbed from the ground (it accepts signed frames
        # only). How close to the boundary it is held depends on the machine: the default profile holds it lower
        # while telemetry arrives late and before the hover thrust is estimated (8.07 m seen with both cores busy)
        assert final > 5.0
        assert "limiting thrust" in texts(client)            # the gateway's STATUSTEXT, signed for this link
        assert client.signing_rejects == 0                   # everything it heard was signed with the key
        signed = last(gw_log, r"vehicle sig SIGNS key signed (\d+) refused (\d+) drop (\d+)")
        assert signed is not None and int(signed.group(1)) > 50
        assert signed.group(3) == "0"                     # every frame of the vehicle verified with the key
        assert sim_count(sim_log, "badsig") == 0          # the vehicle refused nothing the gateway sent

        # an attacker on the GCS port: unsigned thrust 1.0, then replays of the client's own frames
        captured = []
        for _ in range(50):
            msg = client.mav.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.9)
            frame = msg.pack(client.mav)                  # signed by the client, sent by it once
            client.conn.write(frame)
            captured.append(frame)
        attacker = Client.udp(setup.client_url)             # another socket, the same ids, never signing
        gate0 = wait_until(lambda: gate_counts(gw_log), 5.0, what="the gateway's status line")
        badsig0 = sim_count(sim_log, "badsig")
        for _ in range(100):
            attacker.mav.set_attitude_target_send(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 1.0)
        for frame in captured:
            attacker.conn.write(frame)
        expected = (gate0[1] + 100, gate0[3] + 50, gate0[4] + 150)

        def counted() -> bool:
            got = gate_counts(gw_log)
            return got is not None and (got[1], got[3], got[4]) == expected
        wait_until(counted, 10.0, interval=0.2, what=f"the gateway to count unsigned/replay/drop {expected}")
        # the simulator's second status line from now (one a second) counts whatever a forwarded frame brought
        lines = sim_status_lines(sim_log)
        wait_until(lambda: sim_status_lines(sim_log) >= lines + 2, 20.0, interval=0.2,
                   what="two more simulator status lines")
        assert sim_count(sim_log, "badsig") == badsig0    # none of them reached the vehicle
        assert peak_height(setup.truth_log) <= LIMIT_M
    finally:
        for c in (client, attacker):
            if c is not None:
                c.close()
        procs.stop_all()


def test_mavproxy_signing_module_with_a_passphrase(tmp_path: Path) -> None:
    key_file, pass_file = write_keys(tmp_path)
    config = tmp_path / "gateway.yaml"
    config.write_text(f"signing:\n  gcs: required_for_control\n  keys:\n    vehicle: {key_file}\n"
                      f"  passphrases:\n    gcs: {pass_file}\n")
    procs = fly.Processes()
    mp = None
    try:
        setup = fly.start_stack(procs, tmp_path, "mavproxy", True, ("-v", "--config", str(config)),
                                ("--signing-key", str(key_file)))
        mp = HeadlessMavproxy(setup.client_url, tmp_path)
        wait_until(lambda: mp.saw("online system 1"), 30, what="MAVProxy to see the vehicle")
        gw_log = tmp_path / "mavproxy-gateway.log"
        drops0 = wait_until(lambda: gate_counts(gw_log), 5.0, what="the gateway's status line")[4]
        mark = mp.send("arm throttle")                    # unsigned: a COMMAND_LONG, not a `pass` message
        wait_until(lambda: gate_counts(gw_log)[4] > drops0, 10, interval=0.2,
                   what="the gateway to drop the unsigned arm command")
        said = "gcs: unsigned COMMAND_LONG dropped (signing required_for_control)"
        tries = [0.0]

        def arm_again_until_said() -> bool:               # notices: at most one a second per link
            if time.monotonic() - tries[0] > 1.5:
                tries[0] = time.monotonic()
                mp.send("arm throttle")
            return said in gw_log.read_text()
        wait_until(arm_again_until_said, 10, interval=0.2, what="the gateway to say it dropped the arm command")
        time.sleep(1.0)
        assert not mp.saw("COMPONENT_ARM_DISARM", mark)   # no answer: the vehicle never got one
        mark = mp.send(f"signing key {PASSPHRASE}")
        wait_until(lambda: mp.saw("Setup signing key", mark), 10, what="MAVProxy's signing key")
        mark = mp.send("arm throttle")
        wait_until(lambda: mp.saw("COMPONENT_ARM_DISARM: ACCEPTED", mark), 20, what="the signed arm ACK")
    finally:
        if mp is not None:
            mp.stop()
            print("\n".join(mp.lines[-30:]))
        procs.stop_all()
