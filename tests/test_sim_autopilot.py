"""Unit tests of the simulated autopilot (mode machine, setpoints, params; PX4 and ArduCopter flavours) and the
--connect URL parser.

Offline: the autopilot is stepped directly on the simulation clock, no sockets.
"""

from __future__ import annotations

import math
import struct

import pytest

from sim_vehicle.ardupilot import ArduPilotAutopilot, CopterMode
from sim_vehicle.autopilot import (
    LANDED_ON_GROUND, Autopilot, Home, Mode, SetpointRejected, euler_from_quaternion, quaternion_from_euler,
)
from sim_vehicle.mavlink_io import parse_connect_url
from sim_vehicle.model import load_sim_config

POSITION_MASK = 2552      # position + yaw (MAVSDK)
VELOCITY_MASK = 7 | 448 | 1024 | 2048
ACCEL_MASK = 7 | 56 | 1024 | 2048


@pytest.fixture(scope="module")
def config():
    return load_sim_config()


@pytest.fixture
def ap(config):
    return Autopilot(config)


def run(ap: Autopilot, seconds: float, setpoint=None, period_s: float = 0.05) -> None:
    """Step `seconds` of simulated time, calling `setpoint()` every `period_s` (a 20 Hz stream)."""
    every = max(1, round(period_s / ap.dt))
    for i in range(round(seconds / ap.dt)):
        if setpoint is not None and i % every == 0:
            setpoint()
        ap.step()


def fly_to_hold(ap: Autopilot, height: float = 3.0) -> None:
    run(ap, 0.5)
    assert ap.arm().accepted
    assert ap.takeoff(ap.home.alt_amsl_m + height).accepted
    run(ap, 15.0)
    assert ap.mode is Mode.HOLD and abs(ap.height_m - height) < 0.1


def hold_at(ap: Autopilot, x: float, y: float, z: float):
    return lambda: ap.set_position_target_local(1, POSITION_MASK, (x, y, z), (0, 0, 0), (0, 0, 0), 0.0, 0.0)


# ------------------------------------------------------------------------------------ modes, commands

def test_px4_custom_modes():
    assert Mode.OFFBOARD.custom_mode == 6 << 16
    assert Mode.HOLD.custom_mode == (4 << 16) | (3 << 24)
    assert Mode.TAKEOFF.custom_mode == (4 << 16) | (2 << 24)
    assert Mode.LAND.custom_mode == (4 << 16) | (6 << 24)
    assert Mode.RTL.custom_mode == (4 << 16) | (5 << 24)
    assert Mode.POSCTL.custom_mode == 3 << 16
    assert Mode.from_px4(6, 0) is Mode.OFFBOARD and Mode.from_px4(4, 3) is Mode.HOLD
    assert Mode.from_px4(4, 4) is Mode.MISSION and Mode.from_px4(1, 0) is Mode.MANUAL
    assert Mode.from_px4(4, 7) is None


def test_arm_refused_when_not_landed_unless_forced(ap):
    ap.model.state = [0, 0, -5.0, 0, 0, 0, 0, 0, 0, 0, 0, 0]
    result = ap.arm()
    assert not result.accepted and "not landed" in result.reason
    assert ap.statustexts[-1] == (4, "Arming denied: vehicle not landed")
    assert not ap.armed
    assert ap.arm(force=True).accepted and ap.armed


@pytest.mark.slow
def test_disarm_refused_in_air_takeoff_refused_disarmed(ap):
    assert not ap.takeoff(float("nan")).accepted
    fly_to_hold(ap)
    assert not ap.disarm().accepted and ap.armed
    assert ap.disarm(force=True).accepted and not ap.armed


@pytest.mark.slow
def test_takeoff_nan_uses_mis_takeoff_alt_then_hold(ap):
    ap.params.set_from_wire("MIS_TAKEOFF_ALT", struct.pack("<f", 4.0))
    run(ap, 0.5)
    ap.arm()
    assert ap.takeoff(float("nan")).accepted and ap.mode is Mode.TAKEOFF
    run(ap, 15.0)
    assert ap.mode is Mode.HOLD and abs(ap.height_m - 4.0) < 0.1
    assert not ap.takeoff(float("inf")).accepted
    assert not ap.takeoff(ap.home.alt_amsl_m - 1.0).accepted     # below home


def takeoff_profile(ap: Autopilot, height: float, seconds: float = 14.0) -> tuple[float, float, float | None]:
    """Take off to `height` m from the ground; (peak height, peak climb rate, time to HOLD or None)."""
    assert ap.takeoff(ap.home.alt_amsl_m + height).accepted
    t0, peak, climb, hold_after = ap.time_s, 0.0, 0.0, None
    for _ in range(round(seconds / ap.dt)):
        ap.step()
        peak, climb = max(peak, ap.height_m), max(climb, -ap.state[5])
        if hold_after is None and ap.mode is Mode.HOLD:
            hold_after = ap.time_s - t0
    return peak, climb, hold_after


@pytest.mark.slow
@pytest.mark.parametrize("height, speed", [(2.5, 1.5), (8.5, 1.5), (8.5, 3.0)])
def test_takeoff_decelerates_into_the_target_without_overshoot(ap, height, speed):
    """The height reference brakes smoothly into the target (trapezoidal velocity, acceleration
    feed-forward): the truth height overshoots by < 0.1 m (it was 0.63 m at 8.5 m, 1.5 m/s)."""
    ap.params.set_value("MPC_TKO_SPEED", speed)
    run(ap, 0.5)
    assert ap.arm().accepted
    peak, climb, hold_after = takeoff_profile(ap, height)
    assert peak - height < 0.1, peak
    assert climb == pytest.approx(min(speed, math.sqrt(height * 1.0)), abs=0.15)   # MPC_TKO_SPEED if reached
    assert hold_after is not None and ap.mode is Mode.HOLD and abs(ap.height_m - height) < 0.02
    assert "Takeoff complete" in ap.statustexts[-1][1]


@pytest.mark.slow
def test_land_disarms_on_touchdown(ap):
    fly_to_hold(ap, 2.0)
    assert ap.land().accepted and ap.mode is Mode.LAND
    run(ap, 2.5)
    assert ap.armed and ap.height_m > 0.0                         # descending at MPC_LAND_SPEED (0.7 m/s)
    run(ap, 4.5)
    assert not ap.armed and ap.model.on_ground and ap.landed_state == LANDED_ON_GROUND
    assert ap.mode is Mode.HOLD                                   # ready to arm again


@pytest.mark.slow
def test_offboard_needs_a_live_stream_and_falls_back_to_hold(ap):
    fly_to_hold(ap)
    assert not ap.set_mode(6, 0).accepted                         # no setpoints yet
    hold_at(ap, 0, 0, -3)()
    run(ap, 0.6)
    assert not ap.set_mode(6, 0).accepted                         # stream stale (> 0.5 s)
    run(ap, 0.5, hold_at(ap, 1.0, 0.0, -3.0))
    assert ap.set_mode(6, 0).accepted and ap.mode is Mode.OFFBOARD
    run(ap, 8.0, hold_at(ap, 1.0, 0.0, -3.0))
    assert math.dist(ap.state[0:3], (1.0, 0.0, -3.0)) < 0.05
    hold_at(ap, 1.0, 0.0, -3.0)()
    last = ap.time_s
    while ap.mode is Mode.OFFBOARD:
        ap.step()
    assert 0.5 <= ap.time_s - last <= 0.5 + 2 * ap.dt             # COM_OF_LOSS_T
    assert ap.mode is Mode.HOLD and "lost" in ap.statustexts[-1][1]
    run(ap, 5.0)
    assert math.dist(ap.state[0:3], (1.0, 0.0, -3.0)) < 0.1       # holds where it was


@pytest.mark.slow
def test_com_of_loss_t_is_honoured(ap):
    ap.params.set_from_wire("COM_OF_LOSS_T", struct.pack("<f", 1.5))
    fly_to_hold(ap)
    run(ap, 0.2, hold_at(ap, 0, 0, -3))
    assert ap.set_mode(6, 0).accepted
    run(ap, 1.4)
    assert ap.mode is Mode.OFFBOARD
    run(ap, 0.2)
    assert ap.mode is Mode.HOLD


# ------------------------------------------------------------------------------------------ setpoints

@pytest.mark.parametrize("kwargs", [
    dict(thrust=float("nan")), dict(thrust=float("inf")), dict(thrust=1.2), dict(thrust=-0.1),
    dict(q=(0.5, 0.0, 0.0, 0.0)), dict(q=(float("nan"), 0.0, 0.0, 0.0)),
    dict(type_mask=7 | 32, thrust_body_z=0.3), dict(type_mask=7 | 32, thrust_body_z=float("nan")),
    dict(type_mask=128, rates=(float("inf"), 0.0, 0.0)), dict(type_mask=128, rates=(100.0, 0.0, 0.0)),
])
def test_bad_attitude_setpoints_counted_never_used(ap, kwargs):
    args = dict(type_mask=7, q=(1.0, 0.0, 0.0, 0.0), rates=(0.0, 0.0, 0.0), thrust=0.5, thrust_body_z=None)
    args.update(kwargs)
    with pytest.raises(SetpointRejected):
        ap.set_attitude_target(args["type_mask"], args["q"], args["rates"], args["thrust"], args["thrust_body_z"])
    assert ap.setpoints_rejected == 1 and ap.setpoints_accepted == 0
    assert not ap.offboard_stream_live() and not ap.set_mode(6, 0).accepted


@pytest.mark.parametrize("frame, mask, pos, vel, acc", [
    (1, POSITION_MASK, (float("nan"), 0, -3), (0, 0, 0), (0, 0, 0)),
    (1, POSITION_MASK, (0, 0, -1e9), (0, 0, 0), (0, 0, 0)),
    (1, VELOCITY_MASK, (0, 0, 0), (0, 0, float("inf")), (0, 0, 0)),
    (1, VELOCITY_MASK, (0, 0, 0), (0, 0, 500.0), (0, 0, 0)),
    (1, ACCEL_MASK, (0, 0, 0), (0, 0, 0), (0, 0, 1e6)),
    (1, ACCEL_MASK & ~512 | 512, (0, 0, 0), (0, 0, 0), (0, 0, 1.0)),    # force, not acceleration
    (11, POSITION_MASK, (0, 0, -3), (0, 0, 0), (0, 0, 0)),              # terrain frame
    (1, 0xFFFF, (0, 0, -3), (0, 0, 0), (0, 0, 0)),                      # every field ignored
])
def test_bad_position_setpoints_counted_never_used(ap, frame, mask, pos, vel, acc):
    with pytest.raises(SetpointRejected):
        ap.set_position_target_local(frame, mask, pos, vel, acc, 0.0, 0.0)
    assert ap.setpoints_rejected == 1 and not ap.offboard_stream_live()


def test_attitude_thrust_and_thrust_body(ap):
    sp = ap.set_attitude_target(7, (1, 0, 0, 0), (0, 0, 0), 0.6)
    assert sp.thrust == pytest.approx(0.6)
    sp = ap.set_attitude_target(7 | 64, (1, 0, 0, 0), (0, 0, 0), 0.9)          # thrust ignored: PX4 1.12+ zero
    assert sp.thrust == 0.0
    sp = ap.set_attitude_target(7 | 32, (1, 0, 0, 0), (0, 0, 0), 0.9, -0.3)    # thrust_body[2] wins
    assert sp.thrust == pytest.approx(0.3)
    roll = math.radians(10.0)
    sp = ap.set_attitude_target(7, (math.cos(roll / 2), math.sin(roll / 2), 0, 0), (0, 0, 0), 0.5)
    assert sp.roll_rad == pytest.approx(roll) and sp.rates_rad_s is None


@pytest.mark.slow
def test_offboard_thrust_above_hover_climbs_below_descends(ap):
    fly_to_hold(ap, 5.0)
    up = lambda: ap.set_attitude_target(7, (1, 0, 0, 0), (0, 0, 0), ap.hover_thrust + 0.05)  # noqa: E731
    up()
    assert ap.set_mode(6, 0).accepted
    run(ap, 1.0, up)
    assert ap.state[5] < -0.5
    down = lambda: ap.set_attitude_target(7, (1, 0, 0, 0), (0, 0, 0), ap.hover_thrust - 0.05)  # noqa: E731
    run(ap, 2.0, down)
    assert ap.state[5] > 0.3
    assert ap.model.applied_u_virtual[0] == pytest.approx((ap.hover_thrust - 0.05) * ap.params_model.u_z_max,
                                                          rel=1e-6)


@pytest.mark.slow
def test_velocity_and_acceleration_setpoints(ap):
    fly_to_hold(ap)
    vel = lambda: ap.set_position_target_local(1, VELOCITY_MASK, (0, 0, 0), (1.0, 0.0, -0.5), (0, 0, 0), 0, 0)  # noqa
    vel()
    assert ap.set_mode(6, 0).accepted
    run(ap, 8.0, vel)                  # the paper's LQR is slow laterally: ~15 % overshoot, then settles
    assert ap.state[3] == pytest.approx(1.0, abs=0.1) and ap.state[5] == pytest.approx(-0.5, abs=0.05)
    h = ap.height_m
    acc = lambda: ap.set_position_target_local(1, ACCEL_MASK, (0, 0, 0), (0, 0, 0), (0.0, 0.0, 1.0), 0, 0)  # noqa
    run(ap, 1.0, acc)                  # 1 m/s^2 down: the climb slows, then turns into a descent
    vz0 = ap.state[5]
    run(ap, 1.0, acc)
    assert (ap.state[5] - vz0) == pytest.approx(1.0, abs=0.25)
    assert ap.height_m == pytest.approx(h - 1.0, abs=0.4)   # -0.5 m/s * 2 s + 0.5 * 1 m/s^2 * (2 s)^2 down


@pytest.mark.slow
def test_frames_offset_body_and_global(ap):
    fly_to_hold(ap)
    ap.model.state = [*ap.state[0:8], math.pi / 2, 0, 0, 0]             # heading east
    x, y, z = ap.state[0:3]
    sp = ap.set_position_target_local(7, POSITION_MASK, (1.0, 2.0, -1.0), (0, 0, 0), (0, 0, 0), 0, 0)
    assert sp.position_m == pytest.approx((x + 1.0, y + 2.0, z - 1.0))
    sp = ap.set_position_target_local(9, POSITION_MASK, (1.0, 0.0, 0.0), (0, 0, 0), (0, 0, 0), 0, 0)
    assert sp.position_m == pytest.approx((x, y + 1.0, z), abs=1e-9)   # 1 m forward = 1 m east
    sp = ap.set_position_target_local(8, VELOCITY_MASK, (0, 0, 0), (2.0, 0.0, 0.5), (0, 0, 0), 0, 0)
    assert sp.velocity_mps == pytest.approx((0.0, 2.0, 0.5), abs=1e-9)
    lat, lon, _ = ap.home.to_global(10.0, -5.0, 0.0)
    sp = ap.set_position_target_global(6, POSITION_MASK, round(lat * 1e7), round(lon * 1e7), 7.0,
                                       (0, 0, 0), (0, 0, 0), 0, 0)
    assert sp.position_m == pytest.approx((10.0, -5.0, -7.0), abs=0.02)
    sp = ap.set_position_target_global(5, POSITION_MASK, round(lat * 1e7), round(lon * 1e7),
                                       ap.home.alt_amsl_m + 7.0, (0, 0, 0), (0, 0, 0), 0, 0)
    assert sp.position_m[2] == pytest.approx(-7.0)
    with pytest.raises(SetpointRejected):
        ap.set_position_target_global(10, POSITION_MASK, 0, 0, 5.0, (0, 0, 0), (0, 0, 0), 0, 0)


@pytest.mark.slow
def test_reposition_and_change_altitude(ap):
    fly_to_hold(ap)
    lat, lon, _ = ap.home.to_global(2.0, 1.0, 0.0)
    assert ap.reposition(lat, lon, ap.home.alt_amsl_m + 4.0, float("nan")).accepted
    run(ap, 12.0)
    assert math.dist(ap.state[0:3], (2.0, 1.0, -4.0)) < 0.1
    assert ap.change_altitude(3.0, 6).accepted
    run(ap, 8.0)
    assert ap.height_m == pytest.approx(3.0, abs=0.05)
    assert not ap.change_altitude(3.0, 10).accepted


# --------------------------------------------------------------------------------------------- params

def test_params_int32_bytewise_float_read_only_and_ranges(ap):
    store = ap.params
    p = store.get("MPC_THR_HOVER")
    assert p.value == pytest.approx(ap.params_model.u_hover / ap.params_model.u_z_max)
    _, error = store.set_from_wire("MPC_THR_HOVER", struct.pack("<f", 0.5))
    assert "read-only" in error and p.value != 0.5
    param, error = store.set_from_wire("COM_RC_IN_MODE", struct.pack("<i", 2))
    assert error == "" and param.value == 2 and store.wire_bytes(param) == struct.pack("<i", 2)
    _, error = store.set_from_wire("COM_RC_IN_MODE", struct.pack("<i", 99))
    assert "outside" in error and param.value == 2
    _, error = store.set_from_wire("MIS_TAKEOFF_ALT", struct.pack("<f", float("nan")))
    assert "finite" in error
    assert store.set_from_wire("NO_SUCH_PARAM", bytes(4))[0] is None
    assert store.by_index(store.index_of("MAV_SYS_ID")).is_int


# ------------------------------------------------------------------------------ ArduCopter flavour

@pytest.fixture
def copter(config):
    return ArduPilotAutopilot(config)


def fly_guided(ap: ArduPilotAutopilot, height: float = 3.0) -> None:
    run(ap, 0.5)
    assert ap.set_mode(CopterMode.GUIDED).accepted and ap.arm().accepted
    assert ap.takeoff(ap.home.alt_amsl_m + height).accepted
    run(ap, 8.0)
    assert ap.copter_mode is CopterMode.GUIDED and abs(ap.height_m - height) < 0.1


@pytest.mark.slow
def test_ardupilot_takeoff_decelerates_into_the_target_without_overshoot(copter):
    run(copter, 0.5)
    assert copter.set_mode(CopterMode.GUIDED).accepted and copter.arm().accepted
    peak, climb, _ = takeoff_profile(copter, 8.5)
    assert peak - 8.5 < 0.1, peak                                       # was 0.87 m at WPNAV_SPEED_UP 2.5 m/s
    assert climb == pytest.approx(2.5, abs=0.15)                        # WPNAV_SPEED_UP, WPNAV_ACCEL_Z 1 m/s/s
    assert copter.copter_mode is CopterMode.GUIDED and abs(copter.height_m - 8.5) < 0.02


def test_ardupilot_params_c_cast_rounding_and_types(copter):
    store = copter.params
    p, error = store.set_from_wire("DISARM_DELAY", struct.pack("<f", 4.996))     # INT8: +0.01, truncated
    assert error == "" and p.value == 5 and store.wire_bytes(p) == struct.pack("<f", 5.0)
    _, error = store.set_from_wire("DISARM_DELAY", struct.pack("<f", 300.0))     # constrained to 127, then in range
    assert error == "" and p.value == 127
    p, error = store.set_from_wire("GUID_OPTIONS", struct.pack("<f", 8.0))
    assert error == "" and p.value == 8 and p.mav_type == 6
    assert store.get("SYSID_THISMAV").mav_type == 4 and store.get("WPNAV_SPEED_UP").mav_type == 9
    assert "read-only" in store.set_from_wire("MOT_THST_HOVER", struct.pack("<f", 0.5))[1]
    assert store.value("MOT_THST_HOVER") == pytest.approx(copter.hover_thrust)


def test_ardupilot_climb_rate_map_and_thrust_constrained(copter):
    assert [copter.climb_rate(t) for t in (0.0, 0.25, 0.5, 0.75, 1.0)] == pytest.approx([-1.5, -0.75, 0, 1.25, 2.5])
    copter.params.set_value("WPNAV_SPEED_UP", 500.0)
    assert copter.climb_rate(1.0) == pytest.approx(5.0)
    assert copter.set_mode(CopterMode.GUIDED).accepted
    sp = copter.set_attitude_target(7, (1, 0, 0, 0), (0, 0, 0), 1.7)               # constrained, not refused
    assert sp.climb_rate_mps == pytest.approx(5.0)
    for bad in (dict(thrust=float("nan"), type_mask=7), dict(thrust=0.5, type_mask=7 | 64)):
        with pytest.raises(SetpointRejected):
            copter.set_attitude_target(bad["type_mask"], (1, 0, 0, 0), (0, 0, 0), bad["thrust"])
    copter.params.set_value("GUID_OPTIONS", 8)
    sp = copter.set_attitude_target(7, (1, 0, 0, 0), (0, 0, 0), 0.45)
    assert sp.thrust == pytest.approx(0.45) and not hasattr(sp, "climb_rate_mps")


@pytest.mark.slow
def test_ardupilot_setpoints_only_in_guided_with_arducopter_frames(copter):
    with pytest.raises(SetpointRejected, match="GUIDED"):
        copter.set_position_target_local(1, POSITION_MASK, (0, 0, -3), (0, 0, 0), (0, 0, 0), 0.0, 0.0)
    fly_guided(copter)
    copter.model.state = [*copter.state[0:8], math.pi / 2, 0, 0, 0]              # heading east
    x, y, z = copter.state[0:3]
    sp = copter.set_position_target_local(8, POSITION_MASK, (1.0, 0.0, 2.0), (0, 0, 0), (0, 0, 0), 0.5, 0)
    assert sp.position_m == pytest.approx((x, y + 1.0, z + 2.0), abs=1e-9)       # BODY_NED: a rotated offset
    assert sp.yaw_rad == pytest.approx(math.pi / 2 + 0.5)                        # and a relative yaw
    sp = copter.set_position_target_local(7, POSITION_MASK, (1.0, 0.0, 0.0), (0, 0, 0), (0, 0, 0), 0.5, 0)
    assert sp.position_m == pytest.approx((x + 1.0, y, z)) and sp.yaw_rad == pytest.approx(0.5)


@pytest.mark.slow
def test_ardupilot_velocity_target_stops_after_guid_timeout(copter):
    fly_guided(copter)
    up = lambda: copter.set_position_target_local(1, VELOCITY_MASK, (0, 0, 0), (0, 0, -1.0), (0, 0, 0), 0, 0)  # noqa
    run(copter, 3.0, up)
    run(copter, 2.5)                                                             # no update: still climbing
    assert copter.state[5] == pytest.approx(-1.0, abs=0.1)
    run(copter, 8.0)                                                             # zero velocity: stops, holds
    assert abs(copter.state[5]) < 0.02 and copter.copter_mode is CopterMode.GUIDED


@pytest.mark.slow
def test_ardupilot_commands(copter):
    assert copter.arm().failed                                                   # STABILIZE: not armable
    assert copter.set_mode(CopterMode.AUTO).failed and copter.set_mode(99).failed
    assert copter.change_altitude(5.0, 6).unsupported
    fly_guided(copter)
    assert copter.takeoff(copter.home.alt_amsl_m + 5.0).failed                   # already flying
    assert copter.set_mode(CopterMode.LOITER).accepted
    lat, lon, _ = copter.home.to_global(2.0, 0.0, 0.0)
    result = copter.reposition(lat, lon, copter.home.alt_amsl_m + 4.0, float("nan"))
    assert not result.accepted and not result.failed                             # DENIED: not in GUIDED
    assert copter.reposition(lat, lon, copter.home.alt_amsl_m + 4.0, float("nan"), flags=1).accepted
    assert copter.copter_mode is CopterMode.GUIDED
    run(copter, 10.0)
    assert math.dist(copter.state[0:3], (2.0, 0.0, -4.0)) < 0.1


# ------------------------------------------------------------------------------------------- helpers

def test_quaternion_euler_round_trip():
    for angles in [(0.1, -0.2, 0.3), (-0.5, 0.4, 3.0), (0.0, 0.0, -2.5)]:
        assert euler_from_quaternion(*quaternion_from_euler(*angles)) == pytest.approx(angles, abs=1e-12)


def test_home_conversion_round_trip():
    home = Home(47.397742, 8.545594, 488.0)
    lat, lon, alt = home.to_global(120.0, -80.0, -10.0)
    assert alt == pytest.approx(498.0)
    assert home.to_local_xy(lat, lon) == pytest.approx((120.0, -80.0), abs=1e-6)


@pytest.mark.parametrize("url, mode, port", [
    ("udpout:127.0.0.1:14540", "udpout", 14540), ("udpin:0.0.0.0:14550", "udpin", 14550),
    ("udpin://127.0.0.1:5000", "udpin", 5000), ("udpout:localhost:14540", "udpout", 14540),
])
def test_parse_connect_url(url, mode, port):
    spec = parse_connect_url(url)
    assert (spec.mode, spec.port) == (mode, port)


@pytest.mark.parametrize("url", ["", "udp:127.0.0.1:1", "tcp:127.0.0.1:5760", "udpin:127.0.0.1",
                                 "udpin::14550", "udpout:127.0.0.1:0", "udpout:127.0.0.1:70000", "/dev/ttyUSB0"])
def test_parse_connect_url_rejects(url):
    with pytest.raises(ValueError, match="--connect"):
        parse_connect_url(url)
