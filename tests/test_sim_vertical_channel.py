"""The simulator's vertical channel under external control, per flavour and setpoint latch (offline).

What a frame that leaves the vertical part unspecified does (PX4 1.12+ mavlink_receiver.cpp, ArduCopter 4.x
GCS_Mavlink.cpp / mode_guided.cpp, and the keep-last vehicle: see sim_vehicle.autopilot and
gateway.vehicle.vertical_channel), and the loss timers. Heights in metres above home, NED velocities.
"""

from __future__ import annotations

import pytest

from sim_vehicle.ardupilot import ArduPilotAutopilot, CopterMode
from sim_vehicle.autopilot import Autopilot, Mode, SetpointRejected
from sim_vehicle.model import load_sim_config

ATT = 7                                  # attitude + thrust
YAW_ONLY = 0xFFFF & ~1024 & ~512 & 0x0FFF   # every field ignored but the yaw
XY_ACCEL = 7 | 56 | 256 | 1024 | 2048     # ax, ay only
VZ_ONLY = 7 | 8 | 16 | 448 | 1024 | 2048  # vz only (vx, vy ignored)


@pytest.fixture(scope="module")
def config():
    return load_sim_config()


def run(ap: Autopilot, seconds: float, setpoint=None, period_s: float = 0.05) -> None:
    every = max(1, round(period_s / ap.dt))
    for i in range(round(seconds / ap.dt)):
        if setpoint is not None and i % every == 0:
            setpoint()
        ap.step()


def px4_offboard(config, latch: str = "autopilot", height: float = 3.0) -> Autopilot:
    ap = Autopilot(config)
    ap.setpoint_latch = latch
    run(ap, 0.5)
    assert ap.arm().accepted and ap.takeoff(ap.home.alt_amsl_m + height).accepted
    run(ap, 12.0)
    ap.set_attitude_target(ATT, (1, 0, 0, 0), (0, 0, 0), ap.hover_thrust)
    assert ap.set_mode(6, 0).accepted and ap.mode is Mode.OFFBOARD
    return ap


def copter_guided(config, latch: str = "autopilot", height: float = 3.0) -> ArduPilotAutopilot:
    ap = ArduPilotAutopilot(config)
    ap.setpoint_latch = latch
    run(ap, 0.5)
    assert ap.set_mode(CopterMode.GUIDED).accepted and ap.arm().accepted
    assert ap.takeoff(ap.home.alt_amsl_m + height).accepted
    run(ap, 8.0)
    assert abs(ap.height_m - height) < 0.2
    return ap


@pytest.mark.slow
def test_px4_thrust_ignored_is_zero_thrust_and_thrust_body_wins_over_the_ignore_bit(config):
    ap = px4_offboard(config)
    ap.set_attitude_target(ATT, (1, 0, 0, 0), (0, 0, 0), 1.0)
    assert ap.set_attitude_target(ATT | 64, (1, 0, 0, 0), (0, 0, 0), 1.0).thrust == 0.0
    assert ap.set_attitude_target(ATT | 64 | 32, (1, 0, 0, 0), (0, 0, 0), 0.0, -0.7).thrust == pytest.approx(0.7)
    with pytest.raises(SetpointRejected):                        # no attitude, no rates: nothing published
        ap.set_attitude_target(0x80 | 7, (1, 0, 0, 0), (0, 0, 0), 1.0)


@pytest.mark.slow
def test_px4_thrust_ignored_keepalive_falls_and_keep_last_climbs(config):
    ap = px4_offboard(config)
    ap.set_attitude_target(ATT, (1, 0, 0, 0), (0, 0, 0), 1.0)
    run(ap, 0.5, lambda: ap.set_attitude_target(ATT | 64, (1, 0, 0, 0), (0, 0, 0), 0.0))
    assert ap.mode is Mode.OFFBOARD and ap.state[5] > 1.0        # thrust 0: falling
    keep = px4_offboard(config, "keep-last")
    keep.set_attitude_target(ATT, (1, 0, 0, 0), (0, 0, 0), 1.0)
    run(keep, 1.0, lambda: keep.set_attitude_target(ATT | 64, (1, 0, 0, 0), (0, 0, 0), 0.0))
    assert keep.state[5] < -3.0                                  # thrust 1.0 kept: climbing


@pytest.mark.slow
def test_px4_position_target_without_vertical_part_brakes_and_yaw_only_is_no_keepalive(config):
    ap = px4_offboard(config)
    ap.set_attitude_target(ATT, (1, 0, 0, 0), (0, 0, 0), 1.0)
    run(ap, 0.4, lambda: ap.set_attitude_target(ATT, (1, 0, 0, 0), (0, 0, 0), 1.0))
    assert ap.state[5] < -1.0
    run(ap, 2.0, lambda: ap.set_position_target_local(1, XY_ACCEL, (0, 0, 0), (0, 0, 0), (0.5, 0, 0), 0, 0))
    # failsafe: zero velocity (the vertical integrator still unwinds what it took in the brake from the climb:
    # 0.39 m/s down at this point, 0.12 m/s before it had one)
    assert ap.mode is Mode.OFFBOARD and abs(ap.state[5]) < 0.5
    ap.params.set_value("COM_OF_LOSS_T", 1.0)
    run(ap, 1.5, lambda: ap.set_position_target_local(1, YAW_ONLY, (0, 0, 0), (0, 0, 0), (0, 0, 0), 0.5, 0))
    assert ap.mode is Mode.HOLD                                  # yaw only does not refresh COM_OF_LOSS_T


def test_keep_last_yaw_only_after_thrust_keeps_climbing_and_never_times_out(config):
    ap = px4_offboard(config, "keep-last")
    ap.params.set_value("COM_OF_LOSS_T", 0.5)
    ap.set_attitude_target(ATT, (1, 0, 0, 0), (0, 0, 0), 1.0)
    run(ap, 1.0, lambda: ap.set_position_target_local(1, YAW_ONLY, (0, 0, 0), (0, 0, 0), (0, 0, 0), 0.5, 0))
    assert ap.state[5] < -3.0
    run(ap, 1.0)                                                 # silence: no loss timer
    assert ap.mode is Mode.OFFBOARD and ap.state[5] < -5.0


def test_ardupilot_drops_thrust_ignored_frames_and_guid_timeout_levels(config):
    ap = copter_guided(config)                                   # GUID_TIMEOUT 3 s
    ap.set_attitude_target(ATT, (1, 0, 0, 0), (0, 0, 0), 1.0)     # climb-rate demand 1.0: 2.5 m/s
    for mask in (ATT | 64, ATT | 64 | 32, 1 | 2):
        with pytest.raises(SetpointRejected):
            ap.set_attitude_target(mask, (1, 0, 0, 0), (0, 0, 0), 0.5, -0.5)
    run(ap, 2.9)
    assert ap.state[5] == pytest.approx(-2.5, abs=0.2)           # the dropped frames changed nothing

    def keepalive() -> None:
        with pytest.raises(SetpointRejected):
            ap.set_attitude_target(ATT | 64, (1, 0, 0, 0), (0, 0, 0), 0.5)
    run(ap, 3.5, keepalive)
    assert abs(ap.state[5]) < 0.3                                # GUID_TIMEOUT: zero climb rate


def test_ardupilot_position_groups_any_bit_ignores_the_group_and_nothing_usable_stops(config):
    ap = copter_guided(config)
    ap.set_attitude_target(ATT, (1, 0, 0, 0), (0, 0, 0), 1.0)
    run(ap, 2.0)
    assert ap.state[5] < -1.5
    sp = ap.set_position_target_local(1, VZ_ONLY, (0, 0, 0), (0, 0, -3.0), (0, 0, 0), 0, 0)
    assert sp.velocity_mps != sp.velocity_mps or all(v != v for v in sp.velocity_mps)  # vel group ignored
    z_stop = sp.position_m[2]
    run(ap, 3.0, lambda: ap.set_position_target_local(1, YAW_ONLY, (0, 0, 0), (0, 0, 0), (0, 0, 0), 0.3, 0))
    assert abs(ap.state[5]) < 0.3 and ap.state[2] == pytest.approx(z_stop, abs=1.0)   # stopped there


def test_ardupilot_keep_last_keeps_the_climb_rate_for_ever(config):
    ap = copter_guided(config, "keep-last")
    ap.params.set_value("GUID_TIMEOUT", 0.5)
    ap.set_attitude_target(ATT, (1, 0, 0, 0), (0, 0, 0), 1.0)
    run(ap, 1.0, lambda: ap.set_attitude_target(ATT | 64, (1, 0, 0, 0), (0, 0, 0), 0.0))
    run(ap, 2.0)                                                 # silence far past GUID_TIMEOUT
    assert ap.state[5] == pytest.approx(-2.5, abs=0.2)
