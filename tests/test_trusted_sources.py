"""gateway.guards.trusted: `gateway.trusted_sources` lets a denied reading through from one source only.

The config is validated (unknown, guarded, passing and untrustable messages, no source restriction, bad
fields: one clear error each); it is not a parameter (no PARAM_SET, no overrides file); with a real router
on loopback sockets the listed message passes only from its link, address and system id, everything else
stays denied and counted; the start announcement and the status line say what is trusted."""

from __future__ import annotations

import ipaddress
import logging
import os
import socket
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from gateway.app import Gateway  # noqa: E402
from gateway.config import GatewayConfig, load_config  # noqa: E402
from gateway.guards import policy  # noqa: E402
from gateway.guards.trusted import TrustedSource, TrustedSources, parse  # noqa: E402
from gateway.mavlink.links import Link  # noqa: E402
from gateway.params import PARAMS, load_overrides  # noqa: E402
from gateway.safety.config import ConfigError  # noqa: E402
from tests.test_router import Client, Harness, hb  # noqa: E402
from altguard_tools.lockstep import World  # noqa: E402

ODOMETRY = policy.DIALECT_MESSAGES["ODOMETRY"]
VISION = policy.DIALECT_MESSAGES["VISION_POSITION_ESTIMATE"]


def config(*entries: dict) -> GatewayConfig:
    base = GatewayConfig()
    return GatewayConfig(base.safety, base.gateway.replace(trusted_sources=list(entries)))


# ------------------------------------------------------------------------------------------ validation

@pytest.mark.parametrize("entry, key, words", [
    ({"message": "ODOMETRI", "link": "gcs"}, "[0].message", "unknown MAVLink message 'ODOMETRI'"),
    ({"message": "SET_POSITION_TARGET_LOCAL_NED", "link": "gcs"}, "[0].message",
     "judged by the position guard, not denied"),
    ({"message": "COMMAND_LONG", "link": "gcs"}, "[0].message", "judged by the command guard"),
    ({"message": "HEARTBEAT", "link": "gcs"}, "[0].message", "not denied (it passes already)"),
    ({"message": "SETUP_SIGNING", "link": "gcs"}, "[0].message", "cannot be trusted (signing and keys"),
    ({"message": "MANUAL_SETPOINT", "link": "gcs"}, "[0].message", "cannot be trusted"),
    ({"message": "SET_HOME_POSITION", "link": "gcs"}, "[0].message", "cannot be trusted"),
    ({"message": "SET_ACTUATOR_CONTROL_TARGET", "link": "gcs"}, "[0].message", "cannot be trusted"),
    ({"message": "ODOMETRY", "sysid": 1}, "[0]", "needs link and/or address"),
    ({"message": "ODOMETRY"}, "[0]", "needs link and/or address"),
    ({"message": "ODOMETRY", "link": "gcs", "port": 5}, "[0].port", "unknown field"),
    ({"message": "ODOMETRY", "address": "localhost"}, "[0].address", "must be an IP address"),
    ({"message": "ODOMETRY", "address": "127.0.0.1:70000"}, "[0].address", "must be an IP address"),
    ({"message": "ODOMETRY", "link": "gcs", "sysid": 256}, "[0].sysid", "0..255"),
    ({"message": "ODOMETRY", "link": "gcs", "compid": True}, "[0].compid", "0..255"),
    ({"message": "ODOMETRY", "link": 3}, "[0].link", "must be a GCS link name"),
    ("ODOMETRY", "[0]", "must be a mapping"),
])
def test_bad_entries_are_refused_naming_the_key_and_the_reason(entry: object, key: str, words: str) -> None:
    with pytest.raises(ConfigError) as e:
        config(entry)                                           # type: ignore[arg-type]
    assert e.value.key == f"gateway.trusted_sources{key}" and words in e.value.reason, str(e.value)


def test_the_config_file_form_loads_and_a_non_list_is_refused(tmp_path: Path) -> None:
    p = tmp_path / "gw.yaml"
    p.write_text("gateway:\n  trusted_sources:\n    - {message: ODOMETRY, link: gcs1, address: '[::1]:14650'}\n"
                 "    - {message: DISTANCE_SENSOR, address: 127.0.0.1, sysid: 1, compid: 158}\n")
    cfg = load_config(p)
    assert [dict(e) for e in cfg.gateway.trusted_sources] == [
        {"message": "ODOMETRY", "link": "gcs1", "address": "[::1]:14650"},
        {"message": "DISTANCE_SENSOR", "address": "127.0.0.1", "sysid": 1, "compid": 158}]
    assert TrustedSources(cfg.gateway.trusted_sources).start_notices() == [
        "trusted source: ODOMETRY from link gcs1, [::1]:14650 passes (policy: deny)",
        "trusted source: DISTANCE_SENSOR from 127.0.0.1, sysid 1, compid 158 passes (policy: deny)"]
    p.write_text("gateway:\n  trusted_sources: ODOMETRY\n")
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert e.value.key == "gateway.trusted_sources" and "must be a list" in e.value.reason


def test_every_trustable_message_is_a_denied_reading_and_no_setpoint() -> None:
    for name in policy.TRUSTABLE_MESSAGES:
        assert policy.MESSAGES[name].policy is policy.Policy.DENY, name
        parse({"message": name, "link": "gcs"}, "k")
    for name in ("SET_ATTITUDE_TARGET", "MANUAL_CONTROL", "RC_CHANNELS_OVERRIDE", "MISSION_ITEM_INT",
                 "FOLLOW_TARGET", "SERIAL_CONTROL", "HIL_STATE", "TERRAIN_DATA"):
        assert name not in policy.TRUSTABLE_MESSAGES, name


def test_a_source_matches_only_when_every_given_field_does() -> None:
    s = parse({"message": "ODOMETRY", "link": "gcs1", "address": "127.0.0.1:14650", "sysid": 1, "compid": 197}, "k")
    assert s == TrustedSource("ODOMETRY", "gcs1", ipaddress.ip_address("127.0.0.1"), 14650, 1, 197)
    assert s.matches("gcs1", ("127.0.0.1", 14650), 1, 197)
    assert s.matches("gcs1", ("::ffff:127.0.0.1", 14650, 0, 0), 1, 197)        # IPv4 on a dual-stack socket
    assert not s.matches("gcs0", ("127.0.0.1", 14650), 1, 197)                 # other link
    assert not s.matches("gcs1", ("127.0.0.2", 14650), 1, 197)                 # other host
    assert not s.matches("gcs1", ("127.0.0.1", 14651), 1, 197)                 # other port
    assert not s.matches("gcs1", ("127.0.0.1", 14650), 2, 197)                 # other system
    assert not s.matches("gcs1", ("127.0.0.1", 14650), 1, 1)                   # other component
    assert not s.matches("gcs1", "/dev/ttyUSB0", 1, 197)                       # no socket address
    v6 = parse({"message": "ODOMETRY", "address": "::1"}, "k")
    assert v6.matches("gcs", ("::1", 5, 0, 0), 9, 9) and not v6.matches("gcs", ("127.0.0.1", 5), 9, 9)


# ------------------------------------------------------------------------------------------ not a parameter

def test_trusted_sources_are_no_parameter_and_an_overrides_file_cannot_add_them(tmp_path: Path) -> None:
    assert not any("trusted" in spec.key for spec in PARAMS)
    p = tmp_path / "params.yaml"
    p.write_text("gateway:\n  trusted_sources: [{message: ODOMETRY, link: gcs}]\n")
    assert load_overrides(p, GatewayConfig()).gateway.trusted_sources == ()


# ------------------------------------------------------------------------------------------ real sockets

def odometry(sysid: int, n: int) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=197)
    return mav.odometry_encode(n, 1, 1, 0, 0, -float(n), [1, 0, 0, 0], 0, 0, 0, 0, 0, 0,
                               [float("nan")] * 21, [float("nan")] * 21).pack(mav)


def vision(sysid: int, n: int) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=197)
    return mav.vision_position_estimate_encode(n, 0, 0, -float(n), 0, 0, 0).pack(mav)


def client_from(link: Link, host: str) -> Client:
    """A client of `link` sending from `host` (any 127/8 address is loopback on Linux)."""
    c = Client(link)
    c.sock.close()
    c.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    c.sock.bind((host, 0))
    return c


def received(c: Client, marker: bytes) -> list[int]:
    """Message ids `c` received before `marker` (a heartbeat sent after the frames under test)."""
    return [f[7] | (f[8] << 8) | (f[9] << 16) for f in c.recv_until(marker) if f[0] == 0xFD]


@pytest.mark.io
def test_the_listed_message_passes_only_from_its_source_on_a_real_router(caplog: pytest.LogCaptureFixture) -> None:
    h = Harness(n_gcs=2)
    cfg = config({"message": "ODOMETRY", "link": "gcs1", "address": "127.0.0.1", "sysid": 245})
    try:
        with caplog.at_level(logging.WARNING, logger="gateway.app"):
            gw = Gateway(cfg, h.router, [h.vehicle_link, *h.gcs_links])
        assert "trusted source: ODOMETRY from link gcs1, 127.0.0.1, sysid 245 passes (policy: deny)" in caplog.text
        h.start()
        v = h.client(h.vehicle_link, 1)
        trusted = h.client(h.gcs_links[1], 245)                             # gcs1, 127.0.0.1
        other_link = h.client(h.gcs_links[0], 245)                          # gcs0, 127.0.0.1
        other_host = client_from(h.gcs_links[1], "127.0.0.2")               # gcs1, 127.0.0.2
        h.clients.append(other_host)
        other_host.send(hb(245, 1))
        n = 10
        trusted.send(odometry(245, 1), vision(245, 2), odometry(246, 3), hb(245, n))
        assert received(v, hb(245, n)).count(ODOMETRY) == 1                 # only the first: right source
        for c in (other_link, other_host):
            n += 1
            c.send(odometry(245, n), hb(245, n))
            assert ODOMETRY not in received(v, hb(245, n))
        assert gw.runner.trusted.passed["ODOMETRY"] == 1
        assert gw.runner.denied["ODOMETRY"] == 3 and gw.runner.denied["VISION_POSITION_ESTIMATE"] == 1
        assert "trusted ODOMETRY 1" in gw.status_line()
    finally:
        h.close()


@pytest.mark.io
def test_without_trusted_sources_the_reading_is_denied_and_the_status_line_says_nothing() -> None:
    h = Harness(n_gcs=1)
    try:
        gw = Gateway(GatewayConfig(), h.router, [h.vehicle_link, *h.gcs_links])
        h.start()
        v = h.client(h.vehicle_link, 1)
        c = h.client(h.gcs_links[0], 245)
        c.send(odometry(245, 1), hb(245, 2))
        assert ODOMETRY not in received(v, hb(245, 2))
        assert gw.runner.denied["ODOMETRY"] == 1 and "trusted" not in gw.status_line()
    finally:
        h.close()


# ------------------------------------------------------------------------------------------ unknown link

@pytest.mark.world
@pytest.mark.parametrize("n_gcs, link, known", [(1, "gcs1", "gcs"), (2, "gcs", "gcs0, gcs1"),
                                                (1, "vehicle", "gcs")])
def test_an_entry_naming_a_link_the_gateway_does_not_have_is_refused(n_gcs: int, link: str, known: str) -> None:
    with pytest.raises(ConfigError) as e:
        World(gateway=config({"message": "ODOMETRY", "address": "127.0.0.1"}, {"message": "ODOMETRY", "link": link}),
              n_gcs=n_gcs).close()
    assert e.value.key == "gateway.trusted_sources[1].link", str(e.value)
    assert e.value.reason == f"unknown link {link!r}: the GCS links are {known}", str(e.value)


@pytest.mark.io
def test_the_command_line_says_a_bad_entry_in_one_line_and_exits_2(tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    from gateway.cli import main
    p = tmp_path / "gw.yaml"
    for entry, words in (("{message: VISION_POSITION_ESTIMATE, link: gcs2}",
                          "gateway.trusted_sources[0].link: unknown link 'gcs2': the GCS links are gcs"),
                         ("{message: VISION_POSITION_ESTIMAT, link: gcs}",
                          "gateway.trusted_sources[0].message: unknown MAVLink message 'VISION_POSITION_ESTIMAT'"),
                         ("{message: SET_ATTITUDE_TARGET, link: gcs}",
                          "gateway.trusted_sources[0].message: SET_ATTITUDE_TARGET is judged by the attitude "
                          "guard, not denied")):
        p.write_text(f"gateway:\n  trusted_sources:\n    - {entry}\n")
        code = main(["--config", str(p), "--vehicle", "udpin:127.0.0.1:0", "--gcs", "udpin:127.0.0.1:0",
                     "--log-dir", str(tmp_path / "logs"), "--param-file", "none"])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and words in err[0], err


# ------------------------------------------------------------------------------------------ lockstep

def _arrivals(world: World) -> list[tuple[str, int]]:
    """(message type, source sysid) of every frame the simulated vehicle decodes from now on."""
    seen: list[tuple[str, int]] = []
    mv = world.vehicle.vehicle
    dispatch = mv._dispatch

    def record(msg: object, frame: bytes) -> None:
        seen.append((msg.get_type(), msg.get_srcSystem()))       # type: ignore[attr-defined]
        dispatch(msg, frame)
    mv._dispatch = record                                           # type: ignore[method-assign]
    return seen


def _send_readings(*clients: object) -> None:
    for c in clients:
        mav = c.mav                                                 # type: ignore[attr-defined]
        mav.vision_position_estimate_send(1, 0.0, 0.0, -50.0, 0.0, 0.0, 0.0)   # a fake 50 m
        mav.odometry_send(1, 1, 1, 0.0, 0.0, -50.0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0,
                          [float("nan")] * 21, [float("nan")] * 21)


@pytest.mark.world
def test_lockstep_the_listed_message_passes_only_from_its_link_and_param_set_cannot_change_that() -> None:
    """The shipped gateway (app.build) and the simulated vehicle: VISION_POSITION_ESTIMATE trusted from
    gcs1 reaches the vehicle from gcs1 only; ODOMETRY (not listed) from gcs1 and both from gcs0 stay denied;
    no parameter names the list, a PARAM_SET of a made-up AG_TRUST* name is not answered, and after a
    PARAM_SET that applies (a lower ceiling) the list is what it was."""
    cfg = config({"message": "VISION_POSITION_ESTIMATE", "link": "gcs1"})
    with World(gateway=cfg, n_gcs=2) as world:
        other, trusted = world.client(gcs=0, sysid=245), world.client(gcs=1, sysid=246)
        for c in (other, trusted):
            c.wait_for_vehicle(10.0)
        t0 = other.now()
        seen = _arrivals(world)
        _send_readings(trusted, other)
        world.run_for(0.5)
        assert ("VISION_POSITION_ESTIMATE", 246) in seen
        assert ("VISION_POSITION_ESTIMATE", 245) not in seen
        assert not [s for s in seen if s[0] == "ODOMETRY"]
        runner = world.app.runner                                   # type: ignore[union-attr]
        assert runner.trusted.passed["VISION_POSITION_ESTIMATE"] == 1
        assert runner.denied["VISION_POSITION_ESTIMATE"] == 1 and runner.denied["ODOMETRY"] == 2
        assert "trusted VISION_POSITION_ESTIMATE 1" in world.status_line()

        # not a parameter: the list has no such name, a made-up one is not answered, a real set keeps it
        other.mav.param_request_list_send(1, 191)
        other.wait(lambda: len({m.param_id for m in other.messages_since(t0, "PARAM_VALUE")}) >= len(PARAMS),
                   5.0, "every parameter")
        assert not [m.param_id for m in other.messages_since(t0, "PARAM_VALUE") if "TRUST" in m.param_id]
        for name in ("AG_TRUSTED", "AG_TRUST_SRC"):
            t1 = other.now()
            other.mav.param_set_send(1, 191, name.encode(), 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
            other.hold_for(0.3)
            assert not [m for m in other.messages_since(t1, "PARAM_VALUE") if m.param_id == name]
        assert other.set_param("AG_CEIL_H", 8.0, mavlink.MAV_PARAM_TYPE_REAL32, target=(1, 191)).param_value == 8.0
        assert world.app.config.safety.ceiling_height_m == 8.0     # type: ignore[union-attr]
        del seen[:]
        _send_readings(trusted, other)
        world.run_for(0.5)
        assert [s for s in seen if s[0] in ("VISION_POSITION_ESTIMATE", "ODOMETRY")] == [
            ("VISION_POSITION_ESTIMATE", 246)]
        assert runner.denied["VISION_POSITION_ESTIMATE"] == 2 and runner.denied["ODOMETRY"] == 4
        assert [dict(e) for e in world.app.config.gateway.trusted_sources] == [  # type: ignore[union-attr]
            {"message": "VISION_POSITION_ESTIMATE", "link": "gcs1"}]


@pytest.mark.world
def test_lockstep_the_start_announcement_is_logged_and_the_status_line_counts(caplog: pytest.LogCaptureFixture) -> None:
    cfg = config({"message": "VISION_POSITION_ESTIMATE", "link": "gcs", "sysid": 245})
    with caplog.at_level(logging.WARNING, logger="gateway.app"), World(gateway=cfg) as world:
        assert "trusted source: VISION_POSITION_ESTIMATE from link gcs, sysid 245 passes (policy: deny)" \
            in caplog.text
        gcs = world.client(sysid=245)
        gcs.wait_for_vehicle(10.0)
        assert "trusted VISION_POSITION_ESTIMATE 0" in world.status_line()
        _send_readings(gcs)
        world.run_until(lambda: "trusted VISION_POSITION_ESTIMATE 1" in world.status_line(), 1.0, "status line")


def test_the_announcement_is_repeated_like_the_relaxed_state_for_gcss_that_connect_later(
        caplog: pytest.LogCaptureFixture) -> None:
    from fakes import FakeClock, FakeRouter
    from gateway.params import RELAXED_ANNOUNCE_PERIOD_S
    router, clock = FakeRouter(), FakeClock(100.0)
    router.clock = clock
    cfg = config({"message": "ODOMETRY", "address": "127.0.0.1"})
    with caplog.at_level(logging.WARNING, logger="gateway.app"):
        gw = Gateway(cfg, router, [router.link], clock=clock)          # type: ignore[arg-type]
    text = "altguard: trusted source: ODOMETRY from 127.0.0.1 passes (policy: deny)"
    dec = mavlink.MAVLink(None)

    def texts() -> str:                                             # the chunks of one long text, joined
        return "".join(m.text for m in (dec.decode(bytearray(f)) for f in router.to_gcs)
                       if m.get_type() == "STATUSTEXT")
    assert texts() == text and caplog.text.count("trusted source: ODOMETRY") == 1
    router.to_gcs.clear()
    clock.advance(RELAXED_ANNOUNCE_PERIOD_S)
    router.tick(RELAXED_ANNOUNCE_PERIOD_S)
    assert texts() == text and caplog.text.count("trusted source: ODOMETRY") == 1     # the journal: once
    gw.close()
