"""MAV_CMD_GUIDED_CHANGE_ALTITUDE (43001, ArduPilot): judged by the command guard like DO_CHANGE_ALTITUDE.

ArduPilot reads it in GUIDED from a COMMAND_INT: z is the target altitude (m) in the COMMAND_INT's frame
(global: AMSL, relative: above home, terrain: above terrain; other frames, z 0 and z -1 are refused by the
autopilot) and param3 the climb rate toward it (0: the fastest). The gateway clamps z into the band
(ceiling, margin and position_margin: 8.5 m above home here, 8.75 m in the shipped default profile) and keeps every other byte, param3 and the frame
included; a terrain frame, a NaN altitude, and `commands: deny` are refused with COMMAND_ACK DENIED. A
COMMAND_LONG carries no frame: its param7 is kept safe both as AMSL and as a height above home. Judged at the
runner (the frame the gateway forwards, FakeRouter), and once by the simulator's truth in the lockstep world:
25 m asked in GUIDED stops at the clamp through the gateway and flies through the ceiling straight to the
simulated ArduPilot (which models ArduPlane's handler: ArduCopter 4.7 has none and answers UNSUPPORTED)."""

from __future__ import annotations

import math

import pytest

from altguard_tools.lockstep import World
from gateway.config import load_config
from gateway_guards_support import ARDUPILOT, GCS, HOME_AMSL, decode, gcs_frame, make_guards, make_state, mavlink, payload_of

GUIDED_CHANGE_ALTITUDE = mavlink.MAV_CMD_GUIDED_CHANGE_ALTITUDE
RELATIVE, AMSL, TERRAIN = (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_FRAME_GLOBAL_INT,
                           mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)
TOP = 8.5                                       # the band's top, m above home
GUIDED = 4


def guards(commands: str = "clamp"):
    return make_guards(make_state(autopilot=ARDUPILOT, custom_mode=GUIDED), commands=commands)


def change_altitude(frame: int, z: float, rate: float = 1.5):
    return gcs_frame(GCS.command_int_encode(1, 1, frame, GUIDED_CHANGE_ALTITUDE, 0, 0, 0.0, 0.0, rate, 0.0, 0, 0, z))


def forwarded(g, header_frame):
    header, frame = header_frame
    out = g.play(header, frame, 0.05)
    return out, frame


def test_a_relative_altitude_above_the_band_is_clamped_in_place_rate_and_frame_kept() -> None:
    g = guards()
    out, sent = forwarded(g, change_altitude(RELATIVE, 25.0))
    m = decode(out)
    assert m.command == GUIDED_CHANGE_ALTITUDE and m.z == pytest.approx(TOP, abs=1e-4)
    assert (m.frame, m.param3) == (RELATIVE, 1.5)
    assert payload_of(out)[:24] == payload_of(sent)[:24] and payload_of(out)[28:] == payload_of(sent)[28:]
    assert g.rec.texts[-1][0] == f"guided_change_altitude 25.0 -> {TOP} m" and g.reporter.counts["clamp"] == 1


def test_an_altitude_inside_the_band_goes_on_as_it_came() -> None:
    g = guards()
    out, sent = forwarded(g, change_altitude(RELATIVE, 5.0, rate=0.0))
    assert out == sent and g.reporter.counts["clamp"] == 0


def test_an_amsl_altitude_is_judged_against_home() -> None:
    g = guards()
    out, _ = forwarded(g, change_altitude(AMSL, HOME_AMSL + 30.0))
    assert decode(out).z == pytest.approx(HOME_AMSL + TOP, abs=1e-3)


@pytest.mark.parametrize("frame,z,why", [(TERRAIN, 5.0, "terrain frame, terrain unknown"),
                                         (RELATIVE, math.nan, "z not finite"),
                                         (RELATIVE, math.inf, "z not finite")])
def test_what_cannot_be_judged_is_denied_with_an_ack(frame: int, z: float, why: str) -> None:
    g = guards()
    out, _ = forwarded(g, change_altitude(frame, z))
    assert out is None
    ack, = [m for m in g.rec.gcs_messages() if m.get_type() == "COMMAND_ACK"]
    assert (ack.command, ack.result) == (GUIDED_CHANGE_ALTITUDE, mavlink.MAV_RESULT_DENIED)
    assert (ack.target_system, ack.target_component) == (245, 190)
    assert why in g.rec.texts[-1][0]


def test_deny_mode_refuses_an_altitude_above_the_band() -> None:
    g = guards(commands="deny")
    out, _ = forwarded(g, change_altitude(RELATIVE, 25.0))
    assert out is None and g.reporter.counts["deny"] == 1
    assert g.rec.texts[-1][0] == f"guided_change_altitude denied: 25.0 m > {TOP} m"


def test_a_command_long_is_kept_safe_as_amsl_and_as_height_above_home() -> None:
    g = guards()
    header, frame = gcs_frame(GCS.command_long_encode(1, 1, GUIDED_CHANGE_ALTITUDE, 0, 0, 0, 1.0, 0, 0, 0, 25.0))
    m = decode(g.play(header, frame, 0.05))
    assert m.param7 == pytest.approx(TOP, abs=1e-4) and m.param3 == 1.0


def _guided_climb_to_25_m(world: World) -> float:
    """GUIDED, armed, taken off to 3 m, then 43001 to 25 m above home at 3 m/s; the truth peak (m)."""
    c = world.client()
    c.wait_for_vehicle(10.0)
    assert c.set_mode(GUIDED) == mavlink.MAV_RESULT_ACCEPTED
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink.MAV_RESULT_ACCEPTED
    assert c.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0).result == mavlink.MAV_RESULT_ACCEPTED
    c.wait(lambda: abs(c.height() - 3.0) < 0.1 and abs(c.vz()) < 0.1, 30.0, "3 m above home")
    ack = c.command_int_ack(GUIDED_CHANGE_ALTITUDE, RELATIVE, (0, 0, 3.0), z=25.0)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    c.hold_for(12.0)
    return world.peak_m


@pytest.mark.world
def test_the_simulators_truth_stays_under_the_clamp_and_climbs_through_the_ceiling_without_the_gateway() -> None:
    config = load_config(None)
    top = -config.safety.z_boundary_ned - config.safety.position_margin_m    # the shipped (default profile) clamp
    with World(gateway=config, autopilot="ardupilot") as world:
        guarded = _guided_climb_to_25_m(world)
    with World(gateway=None, autopilot="ardupilot") as world:
        straight = _guided_climb_to_25_m(world)
    print(f"43001 to 25 m: {guarded:.3f} m through the gateway, {straight:.3f} m straight to the vehicle")
    assert guarded <= top + 0.15                    # the position controller's overshoot of the clamped target
    assert straight > 10.0
