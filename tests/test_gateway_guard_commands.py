"""gateway.guards.commands: NAV_TAKEOFF / DO_REPOSITION / DO_CHANGE_ALTITUDE in COMMAND_LONG and COMMAND_INT,
AUTO.TAKEOFF mode changes, takeoff-height PARAM_SETs; clamp and deny modes, COMMAND_ACK DENIED with the
right identities, NAV_LAND and disarm always pass; config validation of `commands` and `mission`.

Home is 488 m AMSL; the band top is 8.5 m above home (ceiling 10, margin 1, position_margin 0.5)."""

from __future__ import annotations

import math
import struct

import pytest

from gateway_guards_support import (ARDUPILOT, PX4, GCS, HOME_AMSL, VEH, FakeRouter, decode, gcs_frame, make_guards,
                                    make_state, mavlink, payload_of, vehicle_frame)
from gateway.app import Gateway
from gateway.vehicle.profile import vehicle_param_names
from gateway.config import GatewayConfig, GatewaySettings
from gateway.mavlink.messages import PARAM_REQUEST_READ as MSG_PARAM_REQUEST_READ
from gateway.safety.config import ConfigError, SafetyConfig

NAN = math.nan
TOP_AMSL = HOME_AMSL + 8.5


def long(command: int, *params: float, target=(1, 1)):
    p = list(params) + [0.0] * (7 - len(params))
    return gcs_frame(GCS.command_long_encode(*target, command, 0, *p))


def cmd_int(command: int, frame: int, z: float, p1: float = 0.0, p2: float = 0.0):
    return gcs_frame(GCS.command_int_encode(1, 1, frame, command, 0, 0, p1, p2, 0.0, 0.0, 473977420, 85455940, z))


def run(g, header_frame, now=0.05):
    header, frame = header_frame
    out = g.play(header, frame, now)
    return None if out is None else decode(out)


def the_ack(g):
    acks = [(f, m) for f, m in zip(g.rec.to_gcs, g.rec.gcs_messages()) if m.get_type() == "COMMAND_ACK"]
    assert len(acks) == 1
    return acks[0]


def learn_takeoff_height(g, value: float, name: str = "MIS_TAKEOFF_ALT") -> None:
    g.observe_param(*vehicle_frame(GCS.param_value_encode(name.encode(), value, 9, 14, 1)))


def test_takeoff_amsl_clamped_in_place() -> None:
    g = make_guards(make_state())
    header, frame = long(22, 0, 0, 0, NAN, NAN, NAN, HOME_AMSL + 20.0)
    out = g.play(header, frame, 0.05)
    assert decode(out).param7 == pytest.approx(TOP_AMSL, abs=1e-3)
    assert payload_of(out)[:24] == payload_of(frame)[:24] and payload_of(out)[28:] == payload_of(frame)[28:]
    assert g.rec.texts[-1][0] == "takeoff 20.0 -> 8.5 m" and g.reporter.counts["clamp"] == 1
    assert run(g, long(22, 0, 0, 0, NAN, NAN, NAN, HOME_AMSL + 5.0)).param7 == HOME_AMSL + 5.0


def test_deny_mode_acks_denied_to_the_requester_in_the_targets_name() -> None:
    g = make_guards(make_state(), commands="deny")
    assert run(g, long(22, 0, 0, 0, NAN, NAN, NAN, HOME_AMSL + 20.0)) is None
    frame, ack = the_ack(g)
    assert (ack.command, ack.result) == (22, 2)                                   # MAV_RESULT_DENIED
    assert (ack.target_system, ack.target_component) == (245, 190)                 # the requesting GCS
    assert (ack.get_srcSystem(), ack.get_srcComponent()) == (1, 1)                 # as the command's target
    assert g.rec.texts[-1] == ("takeoff denied: 20.0 m > 8.5 m", 4) and g.reporter.counts["deny"] == 1


def test_takeoff_with_nan_altitude_uses_the_vehicles_takeoff_height() -> None:
    g = make_guards(make_state())
    assert run(g, long(22, 0, 0, 0, NAN, NAN, NAN, NAN)) is None                  # unknown: denied
    assert "height unknown" in g.rec.texts[-1][0]
    learn_takeoff_height(g, 2.5)
    assert math.isnan(run(g, long(22, 0, 0, 0, NAN, NAN, NAN, NAN)).param7)        # in the band: unchanged
    learn_takeoff_height(g, 20.0)
    assert run(g, long(22, 0, 0, 0, NAN, NAN, NAN, NAN)).param7 == pytest.approx(TOP_AMSL, abs=1e-3)
    g.set(commands="deny")
    assert run(g, long(22, 0, 0, 0, NAN, NAN, NAN, NAN)) is None


def test_takeoff_height_only_learnt_from_the_vehicle_autopilot() -> None:
    g = make_guards(make_state())
    header, frame = gcs_frame(GCS.param_value_encode(b"MIS_TAKEOFF_ALT", 20.0, 9, 14, 1))   # from 245/190
    g.observe_param(header, frame)
    assert g.model.takeoff_height_m() is None


def test_ardupilot_takeoff_param7_is_relative_and_pilot_tkoff_alt_in_cm() -> None:
    g = make_guards(make_state(autopilot=ARDUPILOT))
    assert run(g, long(22, 0, 0, 0, 0, 0, 0, 20.0)).param7 == pytest.approx(8.5)
    learn_takeoff_height(g, 2000.0, "PILOT_TKOFF_ALT")
    assert g.model.takeoff_height_m() == pytest.approx(20.0)
    assert run(g, long(22, 0, 0, 0, 0, 0, 0, NAN)).param7 == pytest.approx(8.5)


@pytest.mark.parametrize("frame_id, z, z_out", [(5, HOME_AMSL + 20.0, TOP_AMSL), (0, HOME_AMSL + 20.0, TOP_AMSL),
                                               (6, 20.0, 8.5), (3, 20.0, 8.5), (6, 3.0, 3.0)])
def test_command_int_follows_its_frame(frame_id, z, z_out) -> None:
    g = make_guards(make_state())
    for command in (22, 192):
        out = run(g, cmd_int(command, frame_id, z))
        assert out.z == pytest.approx(z_out, abs=1e-3) and out.frame == frame_id


@pytest.mark.parametrize("frame_id, words", [(10, "terrain"), (11, "terrain"), (2, "frame 2 unsupported")])
def test_terrain_and_unknown_frames_denied_in_both_modes(frame_id, words) -> None:
    for mode in ("clamp", "deny"):
        g = make_guards(make_state(), commands=mode)
        assert run(g, cmd_int(192, frame_id, 5.0)) is None
        assert the_ack(g)[1].result == 2 and words in g.rec.texts[-1][0]


def test_reposition() -> None:
    g = make_guards(make_state())
    assert math.isnan(run(g, long(192, -1, 1, 0, NAN, NAN, NAN, NAN)).param7)       # NaN: keeps the altitude
    assert run(g, long(192, -1, 1, 0, NAN, 47.4, 8.5, HOME_AMSL + 30.0)).param7 == pytest.approx(TOP_AMSL, abs=1e-3)
    # ArduPilot's COMMAND_LONG reposition: kept safe as AMSL and as a height above home
    g = make_guards(make_state(autopilot=ARDUPILOT))
    assert run(g, long(192, -1, 1, 0, NAN, 47.4, 8.5, 30.0)).param7 == pytest.approx(8.5)


def test_change_altitude_with_its_frame() -> None:
    g = make_guards(make_state())
    assert run(g, long(186, HOME_AMSL + 20.0, 0)).param1 == pytest.approx(TOP_AMSL, abs=1e-3)   # AMSL
    assert run(g, long(186, 20.0, 6)).param1 == pytest.approx(8.5)                               # relative
    assert run(g, long(186, 5.0, 3)).param1 == pytest.approx(5.0)
    assert run(g, long(186, 20.0, 1)).param1 == pytest.approx(8.5)                               # as the sim
    assert math.isnan(run(g, long(186, NAN, 6)).param1)
    assert run(g, long(186, 5.0, 11)) is None and "terrain" in g.rec.texts[-1][0]
    assert run(g, long(186, 5.0, NAN)) is None


def test_change_altitude_relative_frame_for_px4_also_safe_as_amsl() -> None:
    """PX4 reads param1 as AMSL whatever param2 says: at a home below sea level, 5 m 'relative' is above the
    band when read as AMSL (home -10 m: 5 m AMSL is 15 m above home)."""
    g = make_guards(make_state(home_amsl=-10.0))
    assert run(g, long(186, 5.0, 6)).param1 == pytest.approx(-1.5)                   # -10 + 8.5
    g = make_guards(make_state(home_amsl=-10.0, autopilot=ARDUPILOT))
    assert run(g, long(186, 5.0, 6)).param1 == pytest.approx(5.0)


def test_land_and_disarm_always_pass_even_in_deny_mode() -> None:
    g = make_guards(make_state(), commands="deny")
    for header_frame in (long(21, 0, 0, 0, NAN, NAN, NAN, HOME_AMSL + 50.0), long(400, 0.0, 21196.0),
                         cmd_int(21, 11, 50.0), long(400, 0.0)):
        header, frame = header_frame
        assert g.play(header, frame, 0.05) is frame
    assert g.rec.to_gcs == [] and g.reporter.counts["deny"] == 0


def test_auto_takeoff_mode_change_needs_a_safe_takeoff_height() -> None:
    g = make_guards(make_state())
    auto_takeoff = long(176, 1, 4, 2)
    assert run(g, auto_takeoff) is None                                             # height unknown
    learn_takeoff_height(g, 20.0)
    g.rec.to_gcs.clear()
    assert run(g, long(176, 1, 4, 2)) is None and the_ack(g)[1].command == 176
    learn_takeoff_height(g, 2.5)
    assert run(g, long(176, 1, 4, 2)) is not None
    assert run(make_guards(make_state()), long(176, 1, 6, 0)) is not None             # OFFBOARD: not judged


def test_unjudgeable_commands_denied_in_clamp_mode_too() -> None:
    g = make_guards(make_state(home_amsl=None))
    assert run(g, long(22, 0, 0, 0, NAN, NAN, NAN, HOME_AMSL + 5.0)) is None
    assert "home altitude unknown" in g.rec.texts[-1][0]
    g = make_guards(make_state())
    assert run(g, long(22, 0, 0, 0, NAN, NAN, NAN, math.inf)) is None
    assert "not finite" in g.rec.texts[-1][0]


def test_other_targets_and_other_commands_pass_untouched() -> None:
    g = make_guards(make_state(), commands="deny")
    for header_frame in (long(22, 0, 0, 0, 0, 0, 0, HOME_AMSL + 20.0, target=(7, 1)),
                         long(520), long(400, 1.0)):
        header, frame = header_frame
        assert g.play(header, frame, 0.05) is frame
    assert g.rec.to_gcs == []


def test_any_component_of_the_vehicles_system_is_judged() -> None:
    g = make_guards(make_state(), commands="deny")
    for target in ((1, 191), (1, 0), (0, 0), (1, 25)):
        assert g.play(*long(22, 0, 0, 0, 0, 0, 0, HOME_AMSL + 20.0, target=target), 0.05) is None
    assert len(g.rec.to_gcs) == 4


def test_forced_arming_refused_forced_disarm_passes() -> None:
    g = make_guards(make_state())
    assert g.play(*long(400, 1.0, 21196.0), 0.05) is None
    assert the_ack(g)[1].result == 2
    assert g.play(*long(400, 0.0, 21196.0), 0.05) is not None                    # emergency stop: downward only


def test_monitor_only_never_denies() -> None:
    g = make_guards(make_state(), commands="deny")
    g.set(monitor=True)
    header, frame = long(22, 0, 0, 0, NAN, NAN, NAN, HOME_AMSL + 20.0)
    assert g.play(header, frame, 0.05) is frame
    assert g.rec.to_gcs == [] and g.rec.texts[-1][0].startswith("monitor: takeoff denied")


def param_set(name: str, value: float, target=(1, 1), ptype: int = 9):
    return gcs_frame(GCS.param_set_encode(*target, name.encode(), value, ptype))


def test_param_set_of_the_takeoff_height_clamped() -> None:
    g = make_guards(make_state())
    header, frame = param_set("MIS_TAKEOFF_ALT", 20.0)
    out = g.play(header, frame, 0.05)
    assert decode(out).param_value == pytest.approx(8.5) and payload_of(out)[4:] == payload_of(frame)[4:]
    assert g.rec.texts[-1][0] == "MIS_TAKEOFF_ALT 20 -> 8.5"
    header, frame = param_set("MIS_TAKEOFF_ALT", 5.0)
    assert g.play(header, frame, 0.05) is frame
    header, frame = param_set("PILOT_TKOFF_ALT", 2000.0)                            # centimetres
    assert decode(g.play(header, frame, 0.05)).param_value == pytest.approx(850.0)


def test_param_set_refused_in_deny_mode_and_the_value_reread() -> None:
    g = make_guards(make_state(), commands="deny")
    header, frame = param_set("MIS_TAKEOFF_ALT", 20.0)
    assert g.play(header, frame, 0.05) is None
    (msgid, payload), = g.rec.to_vehicle
    index, tsys, tcomp, name = struct.unpack("<hBB16s", payload)
    assert (msgid, index, tsys, tcomp) == (MSG_PARAM_REQUEST_READ, -1, 1, 1)
    assert name.rstrip(b"\0") == b"MIS_TAKEOFF_ALT"
    assert g.rec.texts[-1][0] == "MIS_TAKEOFF_ALT refused: 20.0 m > 8.5 m"
    header, frame = param_set("MIS_TAKEOFF_ALT", NAN)
    assert make_guards(make_state()).play(header, frame, 0.05) is None   # not finite


def test_param_set_for_other_components_or_params_passes() -> None:
    g = make_guards(make_state(), commands="deny")
    for args in (("MIS_TAKEOFF_ALT", 20.0, (1, 191)), ("MIS_TAKEOFF_ALT", 20.0, (3, 1)), ("MPC_XY_CRUISE", 20.0)):
        header, frame = param_set(*args)
        assert g.play(header, frame, 0.05) is frame


def test_the_profile_reads_each_flavours_takeoff_height() -> None:
    assert "PILOT_TKOFF_ALT" in vehicle_param_names(ARDUPILOT) and "MIS_TAKEOFF_ALT" not in vehicle_param_names(ARDUPILOT)
    assert "MIS_TAKEOFF_ALT" in vehicle_param_names(PX4)
    g = make_guards(make_state())
    learn_takeoff_height(g, 2.5)
    assert g.model.takeoff_height_m() == pytest.approx(2.5)


@pytest.mark.parametrize("key, value", [("commands", "refuse"), ("mission", "deny"), ("commands", 1)])
def test_config_modes_validated(key, value) -> None:
    with pytest.raises(ConfigError, match=f"gateway.{key}"):
        GatewaySettings(**{key: value})
    assert GatewaySettings(commands="deny", mission="reject").mission == "reject"


def test_floor_band_for_takeoff_heights() -> None:
    g = make_guards(make_state(), config=SafetyConfig(floor_height_m=2.0))           # band 3.0 .. 8.5 m
    header, frame = param_set("MIS_TAKEOFF_ALT", 1.0)
    assert decode(g.play(header, frame, 0.05)).param_value == pytest.approx(3.0)


def test_the_gateway_wires_the_guards_live_modes_and_status() -> None:
    router, now = FakeRouter(), [100.0]
    router.clock = lambda: now[0]
    gw = Gateway(GatewayConfig(), router, [router.link], clock=lambda: now[0])  # type: ignore[arg-type]
    top = -gw.config.safety.z_boundary_ned - gw.config.safety.position_margin_m   # the default profile's band top
    router.vehicle_frame(VEH.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, 12, 129, 6 << 16, 4))
    router.vehicle_frame(VEH.home_position_encode(0, 0, int(HOME_AMSL * 1000), 0, 0, 0, [1, 0, 0, 0], 0, 0, 0))
    router.vehicle_frame(VEH.local_position_ned_encode(1, 0, 0, -2.0, 0, 0, 0))
    router.vehicle_frame(VEH.attitude_encode(1, 0, 0, 0, 0, 0, 0))
    out = router.gcs(long(22, 0, 0, 0, NAN, NAN, NAN, HOME_AMSL + 20.0))
    assert decode(out).param7 == pytest.approx(HOME_AMSL + top, abs=1e-3)
    gw.apply_config(GatewayConfig(gw.config.safety, gw.config.gateway.replace(commands="deny")))
    assert router.gcs(long(22, 0, 0, 0, NAN, NAN, NAN, HOME_AMSL + 20.0)) is None
    acks = [decode(f) for f in router.to_gcs if decode(f).get_type() == "COMMAND_ACK"]
    assert [(a.command, a.result, a.get_srcComponent()) for a in acks] == [(22, 2, 1)]
    out = router.gcs(gcs_frame(GCS.set_position_target_local_ned_encode(0, 1, 1, 1, 2552, 0, 0, -12.0,
                                                                          0, 0, 0, 0, 0, 0, 0, 0)))
    assert decode(out).z == pytest.approx(-top)
    header, frame = gcs_frame(GCS.mission_item_int_encode(1, 1, 0, 6, 16, 0, 1, 0, 0, 0, 0, 0, 0, 30.0, 0))
    assert decode(router.gcs((header, frame))).z == pytest.approx(top)
    assert "guards clamp 3 limit 0 deny 1 drop 0" in gw.status_line()
