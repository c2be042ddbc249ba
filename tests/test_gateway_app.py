"""gateway.app wired to a fake router and clock: guarding, re-emitter, notices, fallback modes, rate
requests, monitor-only, flight log. Frames are built with pymavlink and read back with it."""

from __future__ import annotations

import csv
import math
import os
import struct
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from gateway.mavlink import frames  # noqa: E402
from gateway.app import HOUSEKEEPING_PERIOD_S, Gateway  # noqa: E402
from gateway.safety.barriers import GRAVITY_MPS2  # noqa: E402
from gateway.component import Component  # noqa: E402
from gateway.config import GatewayConfig  # noqa: E402
from gateway.logfiles import LogSettings  # noqa: E402
from gateway.safety.config import SafetyConfig  # noqa: E402
from gateway.params import PARAMS  # noqa: E402
from fakes import FakeClock, FakeRouter  # noqa: E402

VEH = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
GCS = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)


def decode(frame: bytes) -> mavlink.MAVLink_message:
    return mavlink.MAVLink(None).decode(bytearray(frame))


def sat(thrust: float, target: int = 1, mask: int = 7, q: tuple[float, ...] = (1, 0, 0, 0)) -> bytes:
    frame = GCS.set_attitude_target_encode(5, target, 1, mask, list(q), 0, 0, 0, thrust).pack(GCS)
    GCS.seq = (GCS.seq + 1) % 256
    return frame


def paper_config() -> GatewayConfig:
    """The gateway's defaults with the paper's filter (`safety.profile: paper`): the app tests here check the
    gateway's mechanics against the paper filter's numbers (tests/test_safety_defaults.py flies the default
    profile)."""
    import dataclasses
    return dataclasses.replace(GatewayConfig(), safety=SafetyConfig.from_dict({"profile": "paper"}))


def make(tmp_path: Path | None = None, **gateway_changes: object) -> tuple[Gateway, FakeRouter, FakeClock]:
    cfg = paper_config()
    cfg = GatewayConfig(cfg.safety, cfg.gateway.replace(**gateway_changes))
    router, clock = FakeRouter(), FakeClock(100.0)
    router.clock = clock
    gw = Gateway(cfg, router, [router.link], log_dir=tmp_path, clock=clock)  # type: ignore[arg-type]
    return gw, router, clock


def telemetry(router: FakeRouter, z: float = -2.0, vz: float = 0.0, offboard: bool = True,
              autopilot: int = mavlink.MAV_AUTOPILOT_PX4) -> None:
    mode = (6 << 16) if offboard else (4 << 16) | (3 << 24)
    router.vehicle_frame(VEH.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, autopilot, 129, mode, 4))
    router.vehicle_frame(VEH.local_position_ned_encode(1, 0, 0, z, 0, 0, vz))
    router.vehicle_frame(VEH.attitude_encode(1, 0, 0, 0.3, 0, 0, 0))


def texts(router: FakeRouter) -> list[str]:
    return [decode(f).text for f in router.to_gcs if decode(f).get_type() == "STATUSTEXT"]


def test_inactive_filter_forwards_the_same_bytes_and_active_filter_rewrites_in_place() -> None:
    gw, router, clock = make()
    telemetry(router, z=-2.0)
    frame = sat(0.5)
    assert router.gcs_frame(frame) is frame
    telemetry(router, z=-8.5, vz=-1.0)
    out = router.gcs_frame(sat(0.9))
    msg = decode(out)
    assert msg.thrust == pytest.approx(35.93 / 73.575, abs=1e-3)
    assert (msg.get_srcSystem(), msg.get_srcComponent()) == (245, 190) and msg.time_boot_ms == 5
    assert gw.counters.decisions == 2 and gw.counters.interventions == 1
    assert any("limiting thrust" in t for t in texts(router))


def test_thrust_body_extension_and_unknown_trailing_bytes_survive_a_frame_rewrite() -> None:
    gw, router, clock = make()
    telemetry(router, z=-8.5, vz=-1.0)
    base = GCS.set_attitude_target_encode(5, 1, 1, 7 | 32, [1, 0, 0, 0], 0, 0, 0, 0.0)
    base.pack(GCS)
    payload = base.get_payload().ljust(39, b"\0") + struct.pack("<3f", 0.125, -0.25, -0.9) + b"\x05\x06"
    frame = frames.build_frame(82, payload, 245, 190, 77)
    out = router.gcs_frame(frame)
    h = frames.parse_header(out)
    new = frames.payload(out, h)
    assert (h.seq, h.sysid, h.compid) == (77, 245, 190) and frames.check_crc(out, h)
    assert len(new) == len(payload) and new[:32] == payload[:32] and new[36:47] == payload[36:47]
    assert new[51:] == b"\x05\x06"                                   # the scalar and thrust_body[2] both rewritten
    assert struct.unpack_from("<f", new, 47)[0] == pytest.approx(-35.93 / 73.575, abs=1e-3)
    assert struct.unpack_from("<f", new, 32)[0] == pytest.approx(35.93 / 73.575, abs=1e-3)


def test_commands_for_another_system_pass_untouched_and_thrust_ignored_is_judged() -> None:
    gw, router, clock = make()
    telemetry(router, z=-8.5, vz=-1.0)
    other = sat(0.9, target=7)
    assert router.gcs_frame(other) is other
    assert gw.counters.decisions == 0
    out = decode(router.gcs_frame(sat(0.9, mask=7 | 64)))             # carries the judged neutral thrust
    assert out.type_mask == 7 and out.thrust == pytest.approx(0.4) and gw.counters.decisions == 1


def test_reemitter_refilters_the_held_command_as_the_vehicle_climbs() -> None:
    gw, router, clock = make()
    telemetry(router, z=-2.0)
    router.gcs_frame(sat(0.9))                     # passes unchanged, held
    router.to_vehicle.clear()
    clock.t += 0.01
    router.tick(0.01)
    assert router.to_vehicle == []                 # nothing changed: nothing re-sent
    telemetry(router, z=-8.5, vz=-1.0)             # the vehicle climbed between two commands
    clock.t += 0.01
    router.tick(0.01)
    sats = [decode(f) for f in router.to_vehicle if decode(f).get_type() == "SET_ATTITUDE_TARGET"]
    assert len(sats) == 1 and sats[0].thrust < 0.6
    assert (sats[0].get_srcSystem(), sats[0].get_srcComponent()) == (1, 191)   # the gateway's own frame
    clock.t += 0.6                                 # the client silent for longer than command_timeout
    telemetry(router, z=-8.9, vz=-1.0)
    router.to_vehicle.clear()
    router.tick(0.01)
    sats = [decode(f) for f in router.to_vehicle if decode(f).get_type() == "SET_ATTITUDE_TARGET"]
    assert len(sats) == 1 and sats[0].thrust < 0.4            # neutral thrust limited: kept flowing


def test_reemitter_stops_outside_offboard() -> None:
    gw, router, clock = make()
    telemetry(router, z=-2.0, offboard=False)
    router.gcs_frame(sat(0.9))
    telemetry(router, z=-8.5, vz=-1.0, offboard=False)
    router.to_vehicle.clear()
    clock.t += 0.01
    router.tick(0.01)
    assert not [f for f in router.to_vehicle if decode(f).get_type() == "SET_ATTITUDE_TARGET"]


def test_stale_state_fallback_hover_with_one_statustext_per_interval() -> None:
    gw, router, clock = make(fallback="hover")
    telemetry(router, z=-5.0)
    clock.t += 0.3
    for _ in range(20):
        out = decode(router.gcs_frame(sat(0.7)))
        assert out.thrust == pytest.approx(0.4)
        clock.t += 0.02
    fallback_texts = [t for t in texts(router) if "fallback" in t]
    assert len(fallback_texts) == 1 and "stale" in fallback_texts[0]
    assert gw.counters.fallbacks == 20


def test_hold_fallback_asks_the_autopilot_for_its_hold_mode() -> None:
    gw, router, clock = make(fallback="hold")
    telemetry(router, z=-5.0)
    clock.t += 0.3
    router.gcs_frame(sat(0.7))
    router.gcs_frame(sat(0.7))
    cmds = [decode(f) for f in router.to_vehicle if decode(f).get_type() == "COMMAND_LONG"
            and decode(f).command == mavlink.MAV_CMD_DO_SET_MODE]
    assert len(cmds) == 1 and (cmds[0].param1, cmds[0].param2, cmds[0].param3) == (1, 4, 3)   # AUTO.LOITER
    assert (cmds[0].target_system, cmds[0].target_component) == (1, 1)


def test_a_silent_client_during_a_stale_fast_climb_gets_no_hold_request_until_the_brake_stopped_it() -> None:
    """fallback: brake, telemetry lost at 8 m/s up from 2 m, the client silent: the held setpoint turns
    neutral after command_timeout but the hold mode (which brakes more gently than thrust_min) is asked for
    only once the worst-case climb has stopped."""
    gw, router, clock = make()
    telemetry(router, z=-2.0, vz=-8.0)
    router.gcs_frame(sat(0.9))
    lost_t = clock.t
    hold_requests: list[float] = []
    while clock.t - lost_t < 3.0:
        clock.t += 0.01
        router.to_vehicle.clear()
        router.tick(0.01)
        if any(decode(f).get_type() == "COMMAND_LONG" and decode(f).command == mavlink.MAV_CMD_DO_SET_MODE
               for f in router.to_vehicle):
            hold_requests.append(clock.t - lost_t)
    first = hold_requests[0]
    assert first > 0.5 + 0.2                                # after command_timeout and the braking
    assert first >= 0.8 * 8.0 / GRAVITY_MPS2                # 8 m/s braked at about g takes ~0.8 s


def test_a_braking_decision_defers_the_hold_request_only_while_it_is_current() -> None:
    """Once the thrust decisions stop (the client went on with other setpoints), an old braking decision
    must not keep the held-setpoint service's hold request back."""
    from gateway.guards.attitude import Decision
    gw, router, clock = make()
    telemetry(router, z=-5.0)
    gw.thrust_report.on_decision(Decision(clock.t, -5.0, -3.0, 1.0, 0.5, 0.0, True, False, False, "", True, 0.4,
                                          True))

    def holds() -> int:
        return sum(decode(f).get_type() == "COMMAND_LONG" and decode(f).command == mavlink.MAV_CMD_DO_SET_MODE
                   for f in router.to_vehicle)
    gw.thrust_report.request_hold(clock.t + 0.1)
    assert holds() == 0
    gw.thrust_report.request_hold(clock.t + 0.5)
    assert holds() == 1


def test_invalid_command_is_replaced_and_counted() -> None:
    gw, router, clock = make()
    telemetry(router, z=-2.0)
    out = decode(router.gcs_frame(sat(math.nan)))
    assert out.thrust == pytest.approx(0.4) and out.type_mask & 7 == 7
    assert gw.counters.rejected_invalid == 1 and gw.counters.fallbacks == 1
    assert any("invalid" in t for t in texts(router))


def test_monitor_only_changes_nothing_but_logs_and_counts(tmp_path: Path) -> None:
    gw, router, clock = make(tmp_path, monitor_only=True)
    telemetry(router, z=-8.5, vz=-1.0)
    frame = sat(0.9)
    assert router.gcs_frame(frame) is frame
    router.to_vehicle.clear()
    clock.t += 0.01
    router.tick(0.01)
    assert not [f for f in router.to_vehicle if decode(f).get_type() == "SET_ATTITUDE_TARGET"]
    assert gw.counters.interventions == 1
    assert any(t.startswith("altguard: monitor: limiting") for t in texts(router))
    assert "MONITOR-ONLY" in gw.status_line()
    gw.close()
    rows = list(csv.DictReader(open(next(tmp_path.glob("gateway-flight-*.csv")))))
    assert len(rows) == 1 and rows[0]["active"] == "1" and float(rows[0]["filtered"]) < 0.6
    assert float(rows[0]["nominal"]) == pytest.approx(0.9) and float(rows[0]["z"]) == pytest.approx(-8.5)


def test_release_notice_after_release_delay() -> None:
    gw, router, clock = make()
    telemetry(router, z=-8.5, vz=-1.0)
    router.gcs_frame(sat(0.9))
    telemetry(router, z=-2.0)
    router.gcs_frame(sat(0.5))
    router.tick(0.1)
    assert not any("stopped" in t for t in texts(router))
    clock.t += 1.1
    router.tick(0.1)
    assert sum("stopped limiting" in t for t in texts(router)) == 1


def test_rates_requested_one_at_a_time_and_again_when_the_vehicle_reappears() -> None:
    gw, router, clock = make()
    telemetry(router)

    def interval_requests() -> list[mavlink.MAVLink_message]:
        return [decode(f) for f in router.to_vehicle if decode(f).get_type() == "COMMAND_LONG"
                and decode(f).command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL]

    assert [(m.param1, m.param2) for m in interval_requests()] == [(32, 20000)]   # LOCAL_POSITION_NED 50 Hz
    assert (interval_requests()[0].target_system, interval_requests()[0].get_srcComponent()) == (1, 191)
    for _ in range(4):
        router.vehicle_frame(VEH.command_ack_encode(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 0, 0, 1, 191))
    got = [int(m.param1) for m in interval_requests()]
    assert got == [32, 30, 242, 245, 33]
    assert gw.observer.intervals.results == {32: 0, 30: 0, 242: 0, 245: 0}
    clock.t += 5.0                                  # silence: the vehicle rebooted
    router.to_vehicle.clear()
    telemetry(router)
    assert [int(m.param1) for m in interval_requests()] == [32]


def test_heartbeat_as_onboard_computer_with_the_vehicles_sysid() -> None:
    gw, router, clock = make()
    router.tick(1.0)
    assert router.to_gcs == []                      # vehicle unknown: no identity yet
    telemetry(router)
    router.tick(1.0)
    hb = [decode(f) for f in router.to_gcs if decode(f).get_type() == "HEARTBEAT"]
    assert len(hb) == 1 and (hb[0].get_srcSystem(), hb[0].get_srcComponent()) == (1, 191)
    assert hb[0].type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER and hb[0].autopilot == mavlink.MAV_AUTOPILOT_INVALID


def test_apply_config_takes_effect_live() -> None:
    gw, router, clock = make()
    telemetry(router, z=-7.5, vz=0.0)
    frame = sat(0.45)
    assert router.gcs_frame(frame) is frame             # 7.5 m, boundary 9 m: no intervention
    lower = gw.config.safety.replace(ceiling_height_m=8.0)
    gw.apply_config(type(gw.config)(lower, gw.config.gateway.replace(monitor_only=True)))
    assert router.gcs_frame(frame) is frame             # monitor-only now: unchanged, but judged
    assert gw.counters.interventions == 1 and any("monitor-only on" in t for t in texts(router))
    gw.apply_config(type(gw.config)(lower, gw.config.gateway.replace(monitor_only=False)))
    assert decode(router.gcs_frame(sat(0.45))).thrust < 0.4    # above the new 7 m boundary: limited



def test_disabling_the_filter_forwards_thrust_untouched_and_says_so() -> None:
    """safety.enabled false (AG_ENABLE 0) means what it means for the other guards: no filtering. The switch
    is announced (CRITICAL when off) and shown on the status line; enabling again filters again."""
    gw, router, clock = make()
    telemetry(router, z=-8.5, vz=-1.0)
    assert decode(router.gcs_frame(sat(0.9))).thrust < 0.9                   # limited near the boundary
    gw.apply_config(type(gw.config)(gw.config.safety.replace(enabled=False), gw.config.gateway))
    frame = sat(0.9)
    decisions = gw.counters.decisions
    assert router.gcs_frame(frame) is frame and gw.counters.decisions == decisions
    assert any("altitude filter DISABLED" in t for t in texts(router)) and "FILTER DISABLED" in gw.status_line()
    gw.apply_config(type(gw.config)(gw.config.safety.replace(enabled=True), gw.config.gateway))
    assert decode(router.gcs_frame(sat(0.9))).thrust < 0.9
    assert any("altitude filter enabled" in t for t in texts(router)) and "FILTER DISABLED" not in gw.status_line()


# ---------------------------------------------------------------------------------------- own component

def gcs_msg(msg: mavlink.MAVLink_message) -> bytes:
    frame = msg.pack(GCS)
    GCS.seq = (GCS.seq + 1) % 256
    return frame


def own(router: FakeRouter, kind: str) -> list[mavlink.MAVLink_message]:
    return [m for m in map(decode, router.to_gcs) if m.get_type() == kind and m.get_srcComponent() == 191]


def test_param_requests_for_the_gateway_are_answered_and_not_forwarded() -> None:
    gw, router, clock = make()
    telemetry(router)
    assert router.gcs_frame(gcs_msg(GCS.param_request_list_encode(1, 191))) is None
    values = own(router, "PARAM_VALUE")
    assert len(values) == values[0].param_count == len(PARAMS) and values[0].get_srcSystem() == 1
    router.to_gcs.clear()
    frame = gcs_msg(GCS.param_request_read_encode(1, 0, b"AG_CEIL_H", -1))    # broadcast: answered + forwarded
    assert router.gcs_frame(frame) is frame
    assert [(m.param_id, m.param_value) for m in own(router, "PARAM_VALUE")] == [("AG_CEIL_H", 10.0)]
    router.to_gcs.clear()
    frame = gcs_msg(GCS.param_request_list_encode(1, 1))                        # the autopilot's: not ours
    assert router.gcs_frame(frame) is frame and own(router, "PARAM_VALUE") == []


def test_param_set_applies_live_persists_and_refuses_with_the_reason(tmp_path: Path) -> None:
    router, clock = FakeRouter(), FakeClock(100.0)
    router.clock = clock
    gw = Gateway(paper_config(), router, [router.link], clock=clock,  # type: ignore[arg-type]
                 param_file=tmp_path / "params.yaml")
    telemetry(router, z=-7.5, vz=0.0)
    assert router.gcs_frame(gcs_msg(GCS.param_set_encode(1, 191, b"AG_CEIL_H", 8.0, 9))) is None
    assert gw.config.safety.ceiling_height_m == 8.0 and gw.filter.config.ceiling_height_m == 8.0
    assert decode(router.gcs_frame(sat(0.45))).thrust < 0.4          # above the new 7 m boundary: limited
    assert "ceiling_height_m: 8.0" in (tmp_path / "params.yaml").read_text()
    router.to_gcs.clear()
    assert router.gcs_frame(gcs_msg(GCS.param_set_encode(1, 191, b"AG_ALPHA", 40.0, 9))) is None
    (answer,) = own(router, "PARAM_VALUE")
    assert answer.param_id == "AG_ALPHA" and answer.param_value == 30.0 and gw.config.safety.alpha == 30.0
    assert "rejected" in " ".join(texts(router)) and "beta" in " ".join(texts(router))


def test_ftp_for_the_gateway_is_nakked_and_not_forwarded() -> None:
    gw, router, clock = make()
    telemetry(router)
    request = [0] * 251
    request[0:4] = [7, 0, 0, 4]                      # seq 7, session 0, opcode 4 (OpenFileRO)
    assert router.gcs_frame(gcs_msg(GCS.file_transfer_protocol_encode(0, 1, 191, request))) is None
    (nak,) = own(router, "FILE_TRANSFER_PROTOCOL")
    assert (nak.target_system, nak.target_component) == (245, 190)
    assert list(nak.payload[:4]) == [8, 0, 0, 129] and nak.payload[5] == 4 and nak.payload[12] == 7
    frame = gcs_msg(GCS.file_transfer_protocol_encode(0, 1, 1, request))         # the autopilot's
    assert router.gcs_frame(frame) is frame and len(own(router, "FILE_TRANSFER_PROTOCOL")) == 1


def param_reads(router: FakeRouter, name: str | None = None) -> list[mavlink.MAVLink_message]:
    return [m for m in map(decode, router.to_vehicle) if m.get_type() == "PARAM_REQUEST_READ"
            and name in (None, m.param_id)]


def test_hover_auto_reads_the_vehicle_parameter_and_retries() -> None:
    gw, router, clock = make(hover_thrust="auto")
    telemetry(router)
    (req,) = param_reads(router, "MPC_THR_HOVER")
    assert (req.param_id, req.param_index, req.target_system, req.target_component) == ("MPC_THR_HOVER", -1, 1, 1)
    assert (req.get_srcSystem(), req.get_srcComponent()) == (1, 191)
    assert gw.filter.hover_thrust == 0.25 and any("unknown" in t for t in texts(router))
    clock.t += 1.1
    router.tick(0.1)
    assert len(param_reads(router, "MPC_THR_HOVER")) == 2                       # no answer yet: asked again
    router.vehicle_frame(VEH.param_value_encode(b"MPC_THR_HOVER", 0.42, 9, 60, 7))
    assert gw.filter.hover_thrust == pytest.approx(0.42) and gw.guard.hover_thrust == pytest.approx(0.42)
    assert any("0.420 from MPC_THR_HOVER" in t for t in texts(router))
    clock.t += 1.1
    router.tick(0.1)
    assert len(param_reads(router, "MPC_THR_HOVER")) == 2                       # answered: done
    assert "hover 0.420 MPC_THR_HOVER" in gw.status_line()


def test_ardupilot_parameters_climb_map_and_the_vehicles_thrust_semantics() -> None:
    gw, router, clock = make()                                           # config: thrust
    telemetry(router, autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert {m.param_id for m in param_reads(router)} >= {"MOT_THST_HOVER", "WPNAV_SPEED_UP", "WPNAV_SPEED_DN",
                                                         "WPNAV_ACCEL_Z", "GUID_OPTIONS", "PILOT_TKOFF_ALT"}
    router.vehicle_frame(VEH.param_value_encode(b"WPNAV_SPEED_UP", 400.0, 9, 900, 10))
    router.vehicle_frame(VEH.param_value_encode(b"WPNAV_ACCEL_Z", 250.0, 9, 900, 12))
    assert (gw.guard.climb_map.up_mps, gw.guard.climb_map.accel_mps2) == (4.0, 2.5)
    assert gw.guard.semantics == "both"                      # GUID_OPTIONS not known yet: both readings
    router.vehicle_frame(VEH.param_value_encode(b"GUID_OPTIONS", 0.0, 6, 900, 11))   # as ArduPilot ships
    assert gw.guard.semantics == "climb_rate"                            # the vehicle's reading wins, said once
    said = [m for m in map(decode, router.to_gcs) if m.get_type() == "STATUSTEXT" and "per vehicle" in m.text]
    assert [(m.text, m.severity) for m in said] == [("altguard: thrust_semantics climb_rate per vehicle",
                                                     mavlink.MAV_SEVERITY_INFO)]          # a fact, no alarm
    for _ in range(3):
        clock.t += 10.5
        router.tick(0.1)
    router.vehicle_frame(VEH.param_value_encode(b"GUID_OPTIONS", 0.0, 6, 900, 11))   # read again: no news
    assert sum("per vehicle" in t for t in texts(router)) == 1           # not repeated
    router.vehicle_frame(VEH.param_value_encode(b"GUID_OPTIONS", 8.0, 6, 900, 11))        # a GCS set bit 3
    assert gw.guard.semantics == "thrust"
    assert sum("thrust_semantics thrust per vehicle" in t for t in texts(router)) == 1    # a change: said once
    clock.t += 10.5
    router.tick(0.1)
    assert sum("per vehicle" in t for t in texts(router)) == 2
    gw.apply_config(GatewayConfig(gw.config.safety, gw.config.gateway.replace(climb_rate_up_mps=3.0)))
    assert gw.guard.climb_map.up_mps == 4.0                              # the vehicle's value still wins


def test_px4_reads_thrust_as_thrust_whatever_the_config_says() -> None:
    gw, router, clock = make(thrust_semantics="climb_rate")
    telemetry(router)
    assert gw.guard.semantics == "thrust" and any("thrust_semantics thrust per vehicle" in t for t in texts(router))


def test_climb_rate_semantics_through_the_app() -> None:
    gw, router, clock = make(thrust_semantics="climb_rate")
    guided = 4
    router.vehicle_frame(VEH.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                              129, guided, 4))
    router.vehicle_frame(VEH.local_position_ned_encode(1, 0, 0, -8.5, 0, 0, -1.0))
    router.vehicle_frame(VEH.attitude_encode(1, 0, 0, 0, 0, 0, 0))
    unknown = decode(router.gcs_frame(sat(1.0))).thrust          # GUID_OPTIONS not read yet: both readings
    router.vehicle_frame(VEH.param_value_encode(b"GUID_OPTIONS", 0.0, 6, 900, 11))
    climb_rate = decode(router.gcs_frame(sat(1.0))).thrust
    assert climb_rate == pytest.approx(0.5 + (math.sqrt(2) - 1) / 5, abs=1e-6)
    assert unknown < climb_rate                                  # the thrust reading is the tighter one here
    assert decode(router.gcs_frame(sat(0.5))).thrust == 0.5


def test_the_rejudge_timer_runs_only_while_a_setpoint_is_held() -> None:
    """Nothing held: the re-judgement timer is parked (it would wake the router for nothing at 100 Hz)."""
    gw, router, clock = make()
    assert gw._filter_timer is not None and gw._filter_timer.parked
    telemetry(router, z=-2.0)
    router.gcs_frame(sat(0.9))                            # held
    assert gw.runner.held.kind and not gw._filter_timer.parked
    gw.apply_config(GatewayConfig(gw.config.safety, gw.config.gateway.replace(filter_rate_hz=50)))
    assert not gw._filter_timer.parked                    # the new rate's timer, still holding
    gw.apply_config(GatewayConfig(gw.config.safety, gw.config.gateway.replace(monitor_only=True)))
    assert not gw.runner.held.kind and gw._filter_timer.parked
    gw.apply_config(GatewayConfig(gw.config.safety, gw.config.gateway.replace(monitor_only=False)))
    router.gcs_frame(sat(0.9))
    assert not gw._filter_timer.parked
    telemetry(router, z=-2.0, offboard=False)             # the vehicle left external control ...
    clock.t += 1.0                                        # ... and the client is silent
    router.tick(0.02)
    assert not gw.runner.held.kind and gw._filter_timer.parked
    gw.apply_config(GatewayConfig(gw.config.safety, gw.config.gateway.replace(filter_rate_hz=40)))
    assert gw._filter_timer.parked                        # made parked: nothing held


def test_the_filter_timer_keeps_running_for_the_flight_guard_with_nothing_held() -> None:
    """The flight guard watches the vehicle flying itself every filter period, whatever is held: with it on
    (the default profile's value) the timer runs while the vehicle is armed (disarmed, the guard's tick does
    nothing: parked until a HEARTBEAT says armed); turned off live, it parks while nothing is held."""
    gw, router, clock = make()
    gw.apply_config(GatewayConfig(gw.config.safety.replace(flight_guard=True), gw.config.gateway))
    assert not gw.runner.held.kind and gw._filter_timer.parked           # no vehicle yet
    telemetry(router, offboard=False)                                    # armed (base_mode 129)
    assert not gw.runner.held.kind and not gw._filter_timer.parked
    gw.apply_config(GatewayConfig(gw.config.safety, gw.config.gateway.replace(filter_rate_hz=40)))
    assert not gw._filter_timer.parked                    # the new rate's timer, made running
    router.vehicle_frame(VEH.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 1,
                                              (4 << 16) | (3 << 24), 3))     # disarmed
    assert gw._filter_timer.parked
    telemetry(router, offboard=False)
    assert not gw._filter_timer.parked
    gw.apply_config(GatewayConfig(gw.config.safety.replace(flight_guard=False), gw.config.gateway))
    assert gw._filter_timer.parked


def test_filter_rate_is_live() -> None:
    gw, router, clock = make()
    telemetry(router, z=-2.0)
    router.gcs_frame(sat(0.9))
    gw.apply_config(GatewayConfig(gw.config.safety, gw.config.gateway.replace(filter_rate_hz=50)))
    telemetry(router, z=-8.5, vz=-1.0)
    router.to_vehicle.clear()
    clock.t += 0.01
    router.tick(0.01)                                     # the old 100 Hz timer does nothing now
    assert not [f for f in router.to_vehicle if decode(f).get_type() == "SET_ATTITUDE_TARGET"]
    clock.t += 0.01
    router.tick(0.02)
    assert [f for f in router.to_vehicle if decode(f).get_type() == "SET_ATTITUDE_TARGET"]
    timers = len(router.timers)
    for k in range(1500):                                 # every distinct rate replaces the timer, none piles up
        gw.apply_config(GatewayConfig(gw.config.safety, gw.config.gateway.replace(filter_rate_hz=20 + k / 10)))
    assert len(router.timers) == timers


def test_online_hover_estimate_from_an_offboard_hover(tmp_path: Path) -> None:
    """A vehicle holding 4 m at thrust 0.46 (level): the estimate converges to 0.46 and, in auto mode, is used."""
    gw, router, clock = make(tmp_path, hover_thrust="auto")
    router.vehicle_frame(VEH.param_value_encode(b"MPC_THR_HOVER", 0.4, 9, 60, 7))   # before the vehicle: ignored
    telemetry(router, z=-4.0)
    router.vehicle_frame(VEH.param_value_encode(b"MPC_THR_HOVER", 0.4, 9, 60, 7))
    router.vehicle_frame(VEH.extended_sys_state_encode(0, mavlink.MAV_LANDED_STATE_IN_AIR))
    for i in range(300):                                  # 6 s at 50 Hz
        clock.t += 0.02
        router.gcs_frame(sat(0.46))
        router.vehicle_frame(VEH.local_position_ned_encode(1, 0, 0, -4.0, 0, 0, 0.0))
        router.vehicle_frame(VEH.attitude_encode(1, 0, 0, 0, 0, 0, 0))
        if i % 50 == 0:
            router.vehicle_frame(VEH.extended_sys_state_encode(0, mavlink.MAV_LANDED_STATE_IN_AIR))
        if i % 5 == 0:                                    # the estimator is fed at the housekeeping tick
            router.tick(HOUSEKEEPING_PERIOD_S)
    assert gw.hover.source == "estimate" and gw.filter.hover_thrust == pytest.approx(0.46, abs=1e-3)
    assert any(t.startswith("altguard: hover est 0.46") for t in texts(router))
    gw.close()
    rows = list(csv.DictReader(open(next(tmp_path.glob("gateway-flight-*.csv")))))
    assert float(rows[0]["hover"]) == pytest.approx(0.4) and float(rows[-1]["hover"]) == pytest.approx(0.46, abs=1e-3)
    assert float(rows[-1]["hover_est"]) == pytest.approx(0.46, abs=1e-3)
    assert (float(rows[-1]["ceiling"]), float(rows[-1]["boundary"])) == (10.0, 9.0)


def test_tlog_records_both_directions_and_own_frames(tmp_path: Path) -> None:
    from pymavlink import mavutil
    gw, router, clock = make(tmp_path)
    telemetry(router)
    router.gcs_frame(gcs_msg(GCS.param_request_list_encode(1, 191)))     # consumed: recorded anyway
    router.tick(1.0)                                                      # heartbeat
    gw.component.statustext("hello")
    router.gcs_frame(sat(0.5))                                           # recorded as the router forwards it
    gw.close()
    log = mavutil.mavlink_connection(str(next(tmp_path.glob("gateway-*.tlog"))))
    seen = []
    while (m := log.recv_match()) is not None:
        seen.append((m.get_type(), m.get_srcComponent()))
    assert ("PARAM_REQUEST_LIST", 190) in seen and ("SET_ATTITUDE_TARGET", 190) in seen
    assert ("COMMAND_LONG", 191) in seen and ("PARAM_VALUE", 191) in seen and ("STATUSTEXT", 191) in seen
    assert seen.count(("HEARTBEAT", 191)) == 1                           # to both sides, recorded once


def test_tlog_records_the_clients_command_and_what_the_vehicle_was_sent(tmp_path: Path) -> None:
    """A rewritten command: the tlog holds the client's original (thrust 1.0) and the filtered one sent."""
    from pymavlink import mavutil
    gw, router, clock = make(tmp_path)
    telemetry(router, z=-8.9, vz=-2.0)
    router.gcs_frame(sat(1.0))                                           # recorded as the router forwards it
    gw.close()
    log = mavutil.mavlink_connection(str(next(tmp_path.glob("gateway-*.tlog"))))
    thrusts = []
    while (m := log.recv_match(type="SET_ATTITUDE_TARGET")) is not None:
        thrusts.append(m.thrust)
    assert len(thrusts) == 2 and thrusts[0] == 1.0 and thrusts[1] < 0.5


def test_no_tlog_keeps_the_flight_log_only(tmp_path: Path) -> None:
    router, clock = FakeRouter(), FakeClock(100.0)
    router.clock = clock
    gw = Gateway(paper_config(), router, [router.link], log_dir=tmp_path, clock=clock, tlog=False)  # type: ignore[arg-type]
    gw.close()
    assert gw.tlog is None and list(tmp_path.glob("*.tlog")) == [] and list(tmp_path.glob("gateway-flight-*.csv"))


# ------------------------------------------------------------------------------------ STATUSTEXT chunks
REASON_130 = ("MIS_TAKEOFF_ALT refused: not a finite REAL32 value; send a height above home in metres, "
              "between the floor and the ceiling band, ok")


def component_texts(*calls: tuple) -> tuple[Component, list[mavlink.MAVLink_message]]:
    """A Component's STATUSTEXTs for `calls` (statustext arguments), decoded by pymavlink."""
    sent: list[bytes] = []
    comp = Component(sent.append, lambda _f: None)
    for args in calls:
        comp.statustext(*args)
    dec = mavlink.MAVLink(None)
    return comp, [dec.decode(bytearray(f)) for f in sent]


def reassemble(msgs: list[mavlink.MAVLink_message]) -> list[str]:
    """Texts joined as MAVProxy does: per id, chunks in chunk_seq order; id 0 or a chunk shorter than 50
    (it holds a NUL) ends a text. Every text must be complete and its chunks in sequence."""
    out, pending = [], {}
    for m in msgs:
        chunks = pending.setdefault(m.id, [])
        assert m.chunk_seq == len(chunks) and len(m.text) <= 50
        chunks.append(m.text)
        if m.id == 0 or len(m.text) < 50:
            out.append("".join(pending.pop(m.id)))
    assert not pending
    return out


def test_long_statustext_is_sent_as_chunks_that_reassemble() -> None:
    assert len(REASON_130) == 130
    comp, msgs = component_texts((REASON_130,))
    assert len(msgs) == 3 and len({m.id for m in msgs}) == 1 and msgs[0].id != 0
    assert [m.chunk_seq for m in msgs] == [0, 1, 2] and all(m.severity == 4 for m in msgs)
    assert [len(m.text) for m in msgs] == [50, 50, 40]  # a chunk with a NUL ends the text: none ends early
    assert reassemble(msgs) == ["altguard: " + REASON_130]
    assert comp.statustexts_sent == 1


def test_statustext_of_exactly_50_characters_is_one_frame() -> None:
    text = "x" * (50 - len("altguard: "))
    _comp, msgs = component_texts((text,))
    assert [(m.text, m.id, m.chunk_seq) for m in msgs] == [("altguard: " + text, 0, 0)]


def test_statustext_chunk_edge_cases() -> None:
    full_last = "a" * 90                           # 100 with the prefix: an empty terminating chunk follows
    one_over = "b" * 91
    _comp, msgs = component_texts((full_last,), (one_over,), ("short",))
    assert [(m.id, m.chunk_seq, len(m.text)) for m in msgs] == [
        (1, 0, 50), (1, 1, 50), (1, 2, 0), (2, 0, 50), (2, 1, 50), (2, 2, 1), (0, 0, 15)]
    assert reassemble(msgs) == ["altguard: " + full_last, "altguard: " + one_over, "altguard: short"]


def test_statustext_ids_wrap_and_rate_limit_counts_whole_texts() -> None:
    sent: list[bytes] = []
    comp = Component(sent.append, lambda _f: None)
    comp._text_id = 0xFFFD                         # the last id used
    assert comp.statustext(REASON_130, key="k", now=0.0)
    assert not comp.statustext(REASON_130, key="k", now=0.5)             # suppressed: nothing sent
    assert comp.statustext(REASON_130, key="k", now=1.0)
    comp.statustext(REASON_130)
    dec = mavlink.MAVLink(None)
    ids = [dec.decode(bytearray(f)).id for f in sent]
    assert ids == [0xFFFE] * 3 + [0xFFFF] * 3 + [1] * 3
    assert (comp.statustexts_sent, comp.statustexts_suppressed) == (3, 1)


def test_keep_logs_keeps_the_new_run_when_the_clock_is_behind_the_stamps_of_older_runs(tmp_path: Path) -> None:
    for s in ("20300101-120000", "20300102-120000"):
        for name in (f"gateway-flight-{s}.csv", f"gateway-guards-{s}.csv", f"gateway-{s}.tlog"):
            (tmp_path / name).write_text("x")
    base = GatewayConfig()
    cfg = GatewayConfig(base.safety, base.gateway, logs=LogSettings(keep_logs=2))
    router, clock = FakeRouter(), FakeClock(100.0)
    router.clock = clock
    gw = Gateway(cfg, router, [router.link], log_dir=tmp_path, clock=clock)  # type: ignore[arg-type]
    try:
        mine = [gw.flightlog.path, gw.tlog.path, gw.reporter.path]  # type: ignore[union-attr]
        assert all(p is not None and p.exists() for p in mine)
        assert "log on" in gw.status_line()
        assert not (tmp_path / "gateway-flight-20300101-120000.csv").exists()
        assert (tmp_path / "gateway-flight-20300102-120000.csv").exists()
    finally:
        gw.close()
    assert all(p.exists() for p in mine)


def acks(router: FakeRouter) -> list[tuple[int, int, int, int]]:
    return [(m.command, m.result, m.target_system, m.target_component) for m in own(router, "COMMAND_ACK")]


def test_commands_for_the_gateway_are_answered_unsupported_and_neither_forwarded_nor_judged() -> None:
    gw, router, clock = make()
    telemetry(router)
    arm = gcs_msg(GCS.command_long_encode(1, 191, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    assert router.gcs_frame(arm) is None
    assert acks(router) == [(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_RESULT_UNSUPPORTED, 245, 190)]
    router.to_gcs.clear()
    takeoff = gcs_msg(GCS.command_long_encode(1, 191, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 500.0))
    assert router.gcs_frame(takeoff) is None
    assert acks(router) == [(mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_RESULT_UNSUPPORTED, 245, 190)]
    assert texts(router) == [] and gw.reporter.counts["clamp"] == 0 and gw.runner.verdicts == {}
    router.to_gcs.clear()
    cint = gcs_msg(GCS.command_int_encode(1, 191, 6, mavlink.MAV_CMD_DO_REPOSITION, 0, 0, 0, 0, 0, 0, 0, 0, 900.0))
    assert router.gcs_frame(cint) is None
    assert acks(router) == [(mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_RESULT_UNSUPPORTED, 245, 190)]
    assert [decode(f).get_srcSystem() for f in router.to_vehicle if decode(f).get_type().startswith("COMMAND")
            and decode(f).get_srcComponent() != 191] == []


def test_request_message_to_the_gateway_is_answered_and_commands_to_the_autopilot_still_judged() -> None:
    gw, router, clock = make()
    telemetry(router, autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA)      # takeoff heights above home
    req = gcs_msg(GCS.command_long_encode(1, 191, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 0, 0, 0, 0, 0, 0, 0))
    assert router.gcs_frame(req) is None
    assert acks(router) == [(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_RESULT_ACCEPTED, 245, 190)]
    assert len(own(router, "HEARTBEAT")) == 1
    router.to_gcs.clear()
    req = gcs_msg(GCS.command_long_encode(1, 191, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0))
    assert router.gcs_frame(req) is None                      # AUTOPILOT_VERSION: not the gateway's to give
    assert acks(router) == [(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_RESULT_DENIED, 245, 190)]
    router.to_gcs.clear()
    for target in (1, 0):                                     # the autopilot's, and a broadcast: judged as before
        takeoff = gcs_msg(GCS.command_long_encode(1, target, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 500.0))
        out = router.gcs_frame(takeoff)
        assert out is not None and decode(out).param7 < 500.0
    assert acks(router) == [] and gw.reporter.counts["clamp"] == 2


def _fly_ticks(router: FakeRouter, clock: FakeClock, seconds: float, lpn: bool, ack: bool = True) -> None:
    """`seconds` of housekeeping ticks with ArduPilot telemetry at 50 Hz (HEARTBEAT once a second),
    LOCAL_POSITION_NED only with `lpn`; every SET_MESSAGE_INTERVAL the gateway sent is acknowledged."""
    for i in range(int(round(seconds / HOUSEKEEPING_PERIOD_S))):
        for _ in range(5):
            clock.t += HOUSEKEEPING_PERIOD_S / 5
            router.vehicle_frame(VEH.attitude_encode(1, 0, 0, 0.3, 0, 0, 0))
            if lpn:
                router.vehicle_frame(VEH.local_position_ned_encode(1, 0, 0, -2.0, 0, 0, 0))
        if i % 10 == 0:
            router.vehicle_frame(VEH.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                      129, 0, 4))
        router.tick(HOUSEKEEPING_PERIOD_S)
        while ack and router.to_vehicle:
            m = decode(router.to_vehicle.pop(0))
            if m.get_type() == "COMMAND_LONG" and m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                router.vehicle_frame(VEH.command_ack_encode(m.command, 0, 0, 0, 1, 191))


def statustexts(router: FakeRouter) -> list[tuple[str, int]]:
    return [(m.text, m.severity) for m in map(decode, router.to_gcs) if m.get_type() == "STATUSTEXT"]


def test_a_stream_the_vehicle_has_not_sent_yet_is_asked_again_and_said_once_not_as_slow() -> None:
    """ArduPilot before its EKF has an origin accepts the rate of LOCAL_POSITION_NED and sends none: the
    gateway asks again (the request may have been lost) and says so once, at INFO; "slow telemetry" is
    for a stream that flowed and then slowed (a fault), said at NOTICE."""
    gw, router, clock = make()
    router.vehicle_frame(VEH.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                              129, 0, 4))
    sent: list[mavlink.MAVLink_message] = []
    router.send_to_vehicle = lambda frame: (sent.append(decode(frame)), router.to_vehicle.append(frame))  # type: ignore
    _fly_ticks(router, clock, 30.0, lpn=False)
    lpn_id = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    asked = [m for m in sent if m.get_type() == "COMMAND_LONG" and m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
             and int(m.param1) == lpn_id]
    assert len(asked) >= 3                                       # asked again, backing off
    said = statustexts(router)
    assert not [t for t in said if "slow telemetry" in t[0]]
    waiting = [t for t in said if t[0].startswith("altguard: no LOCAL_POSITION_NED")]
    assert waiting == [("altguard: no LOCAL_POSITION_NED yet (asked 50 Hz)", mavlink.MAV_SEVERITY_INFO)]
    _fly_ticks(router, clock, 5.0, lpn=True)                     # the EKF has its origin: it flows
    _fly_ticks(router, clock, 10.0, lpn=False)                   # and stops: a fault
    slowed = [t for t in statustexts(router) if "slow telemetry" in t[0] and "LOCAL_POSITION_NED" in t[0]]
    assert slowed and {s for _, s in slowed} == {mavlink.MAV_SEVERITY_NOTICE}
    assert sum(t.startswith("altguard: no LOCAL_POSITION_NED") for t, _ in statustexts(router)) == 1
