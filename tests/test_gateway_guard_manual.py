"""The `manual` guard: MANUAL_CONTROL and RC_CHANNELS_OVERRIDE throttle, judged by how the vehicle's
autopilot and mode read it (one test per row of the table in gateway.guards.manual), through the real
runner (`make_guards` / `play`). Heights: z NED relative to home; the ceiling boundary is 9 m."""

from __future__ import annotations

import math

import pytest

from gateway.guards import manual
from gateway.guards.manual import (ardupilot_climb_stick, ardupilot_stick, ardupilot_thrust, px4_climb_rate,
                                   px4_climb_stick, px4_stick, px4_thrust)
from gateway.safety.altitude_filter import VerticalState
from gateway.vehicle.climb_rate import ClimbRateMap
from gateway_guards_support import (ARDUPILOT, GCS, PX4, VEH, decode, gcs_frame, make_guards, make_state,
                                    mavlink, observe)

NEAR = dict(z=-8.5, vz=-1.0)          # 0.5 m below the boundary, climbing at 1 m/s
FAR = dict(z=-1.0, vz=0.0)            # 8 m below it, level
FOLLOWING = dict(z=-8.5, vz=-0.3)     # 0.5 m below, climbing slower than the barrier allows (0.41 m/s)

PX4_THRUST_MODES = {"MANUAL": 1 << 16, "STABILIZED": 7 << 16}
PX4_ACRO = 5 << 16
PX4_CLIMB_MODES = {"ALTCTL": 2 << 16, "POSCTL": 3 << 16, "POSCTL.ORBIT": 3 << 16 | 1 << 24,
                   "AUTO.LOITER": 4 << 16 | 3 << 24, "OFFBOARD": 6 << 16}
AP_CLIMB_MODES = {"ALT_HOLD": 2, "LOITER": 5, "CIRCLE": 7, "SPORT": 13, "POSHOLD": 16}
AP_NOT_READ_MODES = {"AUTO": 3, "GUIDED": 4, "RTL": 6, "LAND": 9, "BRAKE": 17, "GUIDED_NOGPS": 20,
                     "SMART_RTL": 21, "AUTO_RTL": 27}


def sticks(z: int, x: int = 111, y: int = -222, r: int = 333, buttons: int = 0x5A5A, target: int = 1):
    return gcs_frame(GCS.manual_control_encode(target, x, y, z, r, buttons))


def override(ch3: int, others: int = 1500, high: int = 0):
    """RC_CHANNELS_OVERRIDE with channel 3 = ch3, channels 1, 2, 4..8 = others + channel index, 9..18 = high."""
    ch = [others + i for i in range(8)]
    ch[2] = ch3
    return gcs_frame(GCS.rc_channels_override_encode(1, 1, *ch, *([high] * 10)))


def guards(autopilot: int, custom_mode: int, **state):
    return make_guards(make_state(autopilot=autopilot, custom_mode=custom_mode, **state))


def dropped(g, out) -> bool:
    return out is None and any("dropped" in t for t, _ in g.rec.texts)


def vs(z: float, vz: float) -> VerticalState:
    return VerticalState(z_m=z, vz_mps=vz)


# ------------------------------------------------------------------------------- PX4 thrust modes

@pytest.mark.parametrize("mode", PX4_THRUST_MODES.values(), ids=PX4_THRUST_MODES.keys())
def test_px4_thrust_modes_full_throttle_near_the_ceiling_is_lowered_to_the_filtered_thrust(mode):
    g = guards(PX4, mode, **NEAR)
    out = g.play(*sticks(1000))
    m = decode(out)
    expected = g.filter.filter(vs(**NEAR), 1.0).value
    assert m.z < 1000
    thrust = px4_thrust(m.z / 1000, g.filter.hover_thrust, 0.08, 1.0, 0)
    assert thrust <= expected + 1e-9                                   # rounded down: never above the filter
    assert px4_thrust((m.z + 1) / 1000, g.filter.hover_thrust, 0.08, 1.0, 0) > expected
    assert (m.x, m.y, m.r, m.buttons, m.target) == (111, -222, 333, 0x5A5A, 1)
    assert any("limited" in t for t, _ in g.rec.texts)


@pytest.mark.parametrize("curve, param, centre", [(0, 0.6, 0.6), (2, 0.6, 0.6), (0, 0.3, None), (2, 0.3, 0.3)],
                         ids=["curve0-param-above", "curve2-param-above", "curve0-param-below", "curve2-param-below"])
def test_px4_stick_curve_is_centred_on_the_vehicles_hover_thrust(curve, param, centre):
    """The vehicle maps the stick through its curve centred on its MPC_THR_HOVER (MPC_THR_CURVE 2; 0 before
    PX4 1.15), or on its hover estimator's (0 after): the guard centres on the parameter, or on the larger of
    it and its own hover thrust where the vehicle may centre on its estimate (None: the filter's). The
    thrust is judged against the filter's hover thrust, and the stick written back flies at most the
    filter's thrust through the vehicle's curve."""
    g = guards(PX4, PX4_THRUST_MODES["STABILIZED"], **NEAR)
    g.model.on_param_value("MPC_THR_CURVE", float(curve))
    g.model.on_param_value("MPC_THR_HOVER", param)
    centre = g.filter.hover_thrust if centre is None else centre
    assert g.filter.hover_thrust == pytest.approx(0.4)
    m = decode(g.play(*sticks(1000)))
    expected = g.filter.filter(vs(**NEAR), 1.0).value
    assert m.z < 1000
    assert px4_thrust(m.z / 1000, centre, 0.08, 1.0, 0) <= expected + 1e-9
    assert px4_thrust((m.z + 1) / 1000, centre, 0.08, 1.0, 0) > expected


def test_px4_acro_thrust_is_the_stick_itself():
    g = guards(PX4, PX4_ACRO, **NEAR)
    m = decode(g.play(*sticks(1000)))
    expected = g.filter.filter(vs(**NEAR), 1.0).value
    assert m.z == math.floor(expected * 1000 + 1e-9)
    assert (m.x, m.y, m.r) == (111, -222, 333)


@pytest.mark.parametrize("mode", [*PX4_THRUST_MODES.values(), PX4_ACRO], ids=[*PX4_THRUST_MODES, "ACRO"])
def test_px4_thrust_modes_far_below_pass_the_frame_unchanged(mode):
    g = guards(PX4, mode, **FAR)
    header, frame = sticks(1000)
    assert g.play(header, frame) == frame


def test_px4_linear_throttle_curve_is_read_from_the_profile():
    g = guards(PX4, PX4_THRUST_MODES["STABILIZED"], **NEAR)
    g.model.on_param_value("MPC_THR_CURVE", 1.0)
    m = decode(g.play(*sticks(1000)))
    expected = g.filter.filter(vs(**NEAR), 1.0).value
    assert px4_thrust(m.z / 1000, g.filter.hover_thrust, 0.08, 1.0, 1) <= expected + 1e-9
    assert px4_thrust((m.z + 1) / 1000, g.filter.hover_thrust, 0.08, 1.0, 1) > expected


# ------------------------------------------------------------------------------- PX4 climb-rate modes

@pytest.mark.parametrize("mode", PX4_CLIMB_MODES.values(), ids=PX4_CLIMB_MODES.keys())
def test_px4_climb_rate_modes_limit_the_stick_by_the_first_order_barrier(mode):
    g = guards(PX4, mode, **FOLLOWING)
    m = decode(g.play(*sticks(1000)))
    limit = ClimbRateMap(up_mps=3.0, down_mps=1.5).limit(g.filter, vs(**FOLLOWING), 1.0)
    assert limit.active
    assert m.z == math.floor(limit.value * 1000 + 1e-9)
    assert (m.x, m.y, m.r, m.buttons) == (111, -222, 333, 0x5A5A)


def test_px4_climb_rate_uses_the_vehicles_mpc_z_vel_max_up():
    g = guards(PX4, PX4_CLIMB_MODES["ALTCTL"], **FOLLOWING)
    g.model.on_param_value("MPC_Z_VEL_MAX_UP", 8.0)
    m = decode(g.play(*sticks(1000)))
    limit = ClimbRateMap(up_mps=8.0, down_mps=1.5).limit(g.filter, vs(**FOLLOWING), 1.0)
    assert m.z == math.floor(limit.value * 1000 + 1e-9)
    assert (m.z / 1000 - 0.5) * 2 * 8.0 <= limit.climb_limited_mps + 1e-9


def test_px4_centre_stick_holds_and_passes_at_the_boundary():
    g = guards(PX4, PX4_CLIMB_MODES["POSCTL"], z=-9.0, vz=0.0)
    header, frame = sticks(500)
    assert g.play(header, frame) == frame


def test_px4_above_the_boundary_the_climb_rate_stick_is_sent_down():
    g = guards(PX4, PX4_CLIMB_MODES["ALTCTL"], z=-9.5, vz=0.0)
    m = decode(g.play(*sticks(500)))
    assert m.z < 500                                                   # a descent demand
    # past the deadzone and through the expo (PX4's defaults MPC_HOLD_DZ 0.1, MPC_Z_MAN_EXPO 0.6): the
    # vehicle flies the barrier's recovery rate, not a hold
    lo, hi, _ = ClimbRateMap(up_mps=3.0, down_mps=1.5).climb_limits(g.filter, vs(-9.5, 0.0))
    assert hi < 0.0
    assert px4_climb_rate(m.z / 1000, 3.0, 1.5, 0.1, 0.6) <= hi
    assert px4_climb_rate((m.z + 1) / 1000, 3.0, 1.5, 0.1, 0.6) > hi


def test_px4_a_vehicle_climbing_past_the_allowed_rate_is_sent_down_through_the_deadzone():
    """0.5 m below the boundary climbing at 1 m/s (the barrier allows 0.41): the allowed rate less the
    excess, -0.17 m/s, is flown past the deadzone (a hold would leave a drifting vehicle drifting)."""
    g = guards(PX4, PX4_CLIMB_MODES["ALTCTL"], **NEAR)
    g.model.on_param_value("MPC_HOLD_DZ", 0.2)
    g.model.on_param_value("MPC_Z_MAN_EXPO", 0.3)
    m = decode(g.play(*sticks(1000)))
    _, hi, _ = ClimbRateMap(up_mps=3.0, down_mps=1.5).climb_limits(g.filter, vs(**NEAR))
    rate = hi - (1.0 - hi)
    assert rate < 0.0
    assert math.isclose(px4_climb_rate(m.z / 1000, 3.0, 1.5, 0.2, 0.3), rate, abs_tol=0.01)
    assert px4_climb_rate(m.z / 1000, 3.0, 1.5, 0.2, 0.3) <= rate
    assert (m.x, m.y, m.r, m.buttons) == (111, -222, 333, 0x5A5A)
    header, frame = sticks(0)                                          # already further down: untouched
    assert g.play(header, frame) == frame


# ------------------------------------------------------------------------------- ArduPilot thrust modes

@pytest.mark.parametrize("mode,level", [(0, True), (1, False)], ids=["STABILIZE level", "ACRO tilted"])
def test_ardupilot_thrust_modes_are_lowered_level_in_stabilize_tilted_in_acro(mode, level):
    g = guards(ARDUPILOT, mode, roll=0.5, pitch=0.3, **NEAR)
    m = decode(g.play(*sticks(1000)))
    tilt = VerticalState(z_m=NEAR["z"], vz_mps=NEAR["vz"], roll_rad=0.0 if level else 0.5,
                         pitch_rad=0.0 if level else 0.3)
    expected = g.filter.filter(tilt, 1.0).value                        # STABILIZE: angle boost keeps T vertical
    hover = g.filter.hover_thrust
    assert ardupilot_thrust(m.z / 1000, hover) <= expected + 1e-9
    assert ardupilot_thrust((m.z + 1) / 1000, hover) > expected
    assert (m.x, m.y, m.r) == (111, -222, 333)


def test_ardupilot_acro_mid_stick_throttle_comes_from_acro_thr_mid_when_set():
    g = guards(ARDUPILOT, 1, **NEAR)                                  # ACRO
    g.model.on_param_value("ACRO_THR_MID", 0.6)
    m = decode(g.play(*sticks(1000)))
    expected = g.filter.filter(vs(**NEAR), 1.0).value
    assert ardupilot_thrust(m.z / 1000, 0.6) <= expected + 1e-9
    assert ardupilot_thrust((m.z + 1) / 1000, 0.6) > expected


@pytest.mark.parametrize("param", [0.55, 0.3])
def test_ardupilot_stabilize_mid_stick_is_the_larger_of_mot_thst_hover_and_the_filters_hover(param):
    """ArduCopter centres the stick on its MOT_THST_HOVER, learnt in flight: the parameter as read, or the
    gateway's hover thrust where that is larger (more thrust for every stick: the conservative side)."""
    g = guards(ARDUPILOT, 0, **NEAR)                                  # STABILIZE
    g.model.on_param_value("MOT_THST_HOVER", param)
    mid = max(param, g.filter.hover_thrust)
    m = decode(g.play(*sticks(1000)))
    expected = g.filter.filter(vs(**NEAR), 1.0).value
    assert ardupilot_thrust(m.z / 1000, mid) <= expected + 1e-9
    assert ardupilot_thrust((m.z + 1) / 1000, mid) > expected


# ------------------------------------------------------------------------------- ArduPilot climb-rate modes

@pytest.mark.parametrize("mode", AP_CLIMB_MODES.values(), ids=AP_CLIMB_MODES.keys())
def test_ardupilot_climb_rate_modes_limit_the_stick(mode):
    g = guards(ARDUPILOT, mode, **FOLLOWING)
    m = decode(g.play(*sticks(1000)))
    limit = ClimbRateMap(up_mps=2.5, down_mps=2.5).limit(g.filter, vs(**FOLLOWING), 1.0)   # PILOT_SPEED_DN 0
    assert m.z == math.floor(limit.value * 1000 + 1e-9)


def test_ardupilot_above_the_boundary_the_stick_is_sent_down_past_thr_dz():
    g = guards(ARDUPILOT, AP_CLIMB_MODES["ALT_HOLD"], z=-9.3, vz=0.0)
    m = decode(g.play(*sticks(500)))
    _, hi, _ = ClimbRateMap(up_mps=2.5, down_mps=2.5).climb_limits(g.filter, vs(-9.3, 0.0))
    # get_pilot_desired_climb_rate below the THR_DZ 100 deadband: 2.5 m/s * (z - 400) / 400
    assert 2.5 * (m.z - 400) / 400 <= hi < 2.5 * (m.z + 1 - 400) / 400


def test_ardupilot_rc_override_throttle_2000_in_alt_hold_is_limited_on_channel_3_only():
    g = guards(ARDUPILOT, AP_CLIMB_MODES["ALT_HOLD"], **FOLLOWING)
    g.model.on_param_value("PILOT_SPEED_UP", 500.0)
    m = decode(g.play(*override(2000, high=1700)))
    limit = ClimbRateMap(up_mps=5.0, down_mps=5.0).limit(g.filter, vs(**FOLLOWING), 1.0)    # 2000 clipped to RC3_MAX
    assert m.chan3_raw == math.floor(1100 + limit.value * 800 + 1e-9)
    assert [m.chan1_raw, m.chan2_raw, m.chan4_raw, m.chan5_raw, m.chan6_raw, m.chan7_raw, m.chan8_raw] == \
        [1500, 1501, 1503, 1504, 1505, 1506, 1507]
    assert [getattr(m, f"chan{i}_raw") for i in range(9, 19)] == [1700] * 10


def test_ardupilot_rc_range_comes_from_the_profile():
    g = guards(ARDUPILOT, AP_CLIMB_MODES["LOITER"], **FOLLOWING)
    g.model.on_param_value("RC3_MIN", 1000.0)
    g.model.on_param_value("RC3_MAX", 2000.0)
    m = decode(g.play(*override(2000)))
    limit = ClimbRateMap(up_mps=2.5, down_mps=2.5).limit(g.filter, vs(**FOLLOWING), 1.0)
    assert m.chan3_raw == math.floor(1000 + limit.value * 1000 + 1e-9)


@pytest.mark.parametrize("mode", AP_NOT_READ_MODES.values(), ids=AP_NOT_READ_MODES.keys())
def test_ardupilot_modes_that_do_not_read_the_throttle_pass(mode):
    g = guards(ARDUPILOT, mode, **NEAR)
    header, frame = sticks(1000)
    assert g.play(header, frame) == frame


# ------------------------------------------------------------------------------- release / ignore values

@pytest.mark.parametrize("z", [manual.INT16_MAX, -1, -1000], ids=["INT16_MAX release", "negative", "-1000"])
def test_ardupilot_manual_control_release_or_dropped_z_passes(z):
    g = guards(ARDUPILOT, AP_CLIMB_MODES["ALT_HOLD"], **NEAR)
    header, frame = sticks(z)
    assert g.play(header, frame) == frame


@pytest.mark.parametrize("pwm", [0, 0xFFFF], ids=["0 release", "UINT16_MAX ignore"])
@pytest.mark.parametrize("autopilot,mode", [(ARDUPILOT, 2), (PX4, 2 << 16), (PX4, 7 << 16)],
                         ids=["ardupilot ALT_HOLD", "px4 ALTCTL", "px4 STABILIZED"])
def test_rc_override_throttle_release_or_ignore_passes(autopilot, mode, pwm):
    g = guards(autopilot, mode, **NEAR)
    header, frame = override(pwm)
    assert g.play(header, frame) == frame


def test_rc_override_on_another_throttle_channel_judges_that_channel():
    g = guards(PX4, PX4_CLIMB_MODES["ALTCTL"], **NEAR)
    g.model.on_param_value("RC_MAP_THROTTLE", 4.0)                 # RC4 range is not read: cannot map
    out = g.play(*override(1500))
    assert dropped(g, out)


def test_px4_throttle_channel_unassigned_is_denied_in_the_air():
    g = guards(PX4, PX4_CLIMB_MODES["ALTCTL"], **FAR)
    g.model.on_param_value("RC_MAP_THROTTLE", 0.0)
    assert dropped(g, g.play(*override(1500)))


# ------------------------------------------------------------------------------- cannot judge: deny

@pytest.mark.parametrize("z", [1001, -1, manual.INT16_MAX], ids=["1001", "-1", "INT16_MAX"])
def test_px4_manual_control_z_out_of_range_is_denied(z):
    g = guards(PX4, PX4_THRUST_MODES["STABILIZED"], **FAR)
    assert dropped(g, g.play(*sticks(z)))
    assert g.runner.denied["MANUAL_CONTROL"] == 1


def test_ardupilot_manual_control_z_above_1000_is_denied():
    g = guards(ARDUPILOT, 0, **FAR)                                   # STABILIZE
    assert dropped(g, g.play(*sticks(1500)))


@pytest.mark.parametrize("pwm", [799, 2201, 0xFFFE])
def test_rc_override_pwm_out_of_range_is_denied(pwm):
    g = guards(PX4, PX4_CLIMB_MODES["POSCTL"], **FAR)
    assert dropped(g, g.play(*override(pwm)))
    assert g.runner.denied["RC_OVERRIDE"] == 1


def test_stale_state_is_denied_in_the_air():
    g = guards(PX4, PX4_THRUST_MODES["STABILIZED"], **FAR)
    out = g.play(*sticks(500), now=1.0)                               # telemetry from t = 0, timeout 0.2 s
    assert dropped(g, out)
    assert any("stale" in t for t, _ in g.rec.texts)


def test_nan_state_is_denied_in_the_air():
    g = guards(PX4, PX4_CLIMB_MODES["ALTCTL"], **FAR)
    observe(g.state, VEH.local_position_ned_encode(1, 0, 0, math.nan, 0, 0, math.nan), 0.0)
    assert dropped(g, g.play(*sticks(500), now=0.05))


@pytest.mark.parametrize("autopilot,mode", [(PX4, 8 << 16), (PX4, 10 << 16), (ARDUPILOT, 11), (ARDUPILOT, 22)],
                         ids=["px4 main 8", "px4 TERMINATION", "ardupilot DRIFT", "ardupilot FLOWHOLD"])
def test_unknown_mode_while_armed_is_denied(autopilot, mode):
    g = guards(autopilot, mode, **FAR)
    assert dropped(g, g.play(*sticks(500)))
    assert dropped(g, g.play(*override(1500)))


def test_unknown_autopilot_while_armed_is_denied():
    g = guards(mavlink.MAV_AUTOPILOT_GENERIC, 0, **FAR)
    assert dropped(g, g.play(*sticks(500)))


def test_no_custom_mode_flag_while_armed_is_denied():
    g = guards(PX4, PX4_THRUST_MODES["STABILIZED"], **FAR)
    observe(g.state, VEH.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, PX4, 128, 7 << 16, 4), 0.0)
    assert dropped(g, g.play(*sticks(500)))


# ------------------------------------------------------------------------------- disarmed: pass

@pytest.mark.parametrize("autopilot,mode", [(PX4, 7 << 16), (ARDUPILOT, 11), (mavlink.MAV_AUTOPILOT_GENERIC, 0)])
def test_disarmed_passes_anything(autopilot, mode):
    s = make_state(z=None, autopilot=autopilot, custom_mode=mode)        # no position: no state at all
    observe(s, VEH.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, autopilot, 1, mode, 3), 0.0)
    g = make_guards(s)
    for header, frame in (sticks(manual.INT16_MAX), override(2500)):
        assert g.play(header, frame, now=5.0) == frame
    assert g.rec.texts == []


# ------------------------------------------------------------------------------- the autopilots' maps

@pytest.mark.parametrize("curve", [0, 1])
@pytest.mark.parametrize("hover", [0.3, 0.5, 0.7])
def test_px4_throttle_curve_inverse(hover, curve):
    assert px4_thrust(0.5, hover, 0.08, 1.0, 0) == hover
    for n in (0.0, 0.1, 0.37, 0.5, 0.62, 0.9, 1.0):
        assert math.isclose(px4_stick(px4_thrust(n, hover, 0.08, 1.0, curve), hover, 0.08, 1.0, curve), n,
                            abs_tol=1e-9)


@pytest.mark.parametrize("mid", [0.2, 0.3125, 0.5, 0.7, 0.9])
def test_ardupilot_pilot_throttle_puts_the_hover_at_mid_stick_and_inverts(mid):
    if 0.3125 <= mid <= 0.6875:                         # expo not clipped: the hover is exactly at mid stick
        assert math.isclose(ardupilot_thrust(0.5, mid), mid, abs_tol=1e-9)
    previous = -1.0
    for n in (0.0, 0.1, 0.37, 0.5, 0.62, 0.9, 1.0):
        t = ardupilot_thrust(n, mid)
        assert t >= previous
        previous = t
        assert math.isclose(ardupilot_stick(t, mid), n, abs_tol=1e-6)
        assert ardupilot_thrust(ardupilot_stick(t, mid), mid) <= t + 1e-12


@pytest.mark.parametrize("dz,expo", [(0.0, 0.0), (0.1, 0.6), (0.2, 1.0), (0.05, 0.3)])
def test_px4_climb_stick_inverts_the_deadzone_and_expo(dz, expo):
    for rate in (-1.5, -0.7, -0.05, -0.001, 0.002, 0.3, 2.9):
        n = px4_climb_stick(rate, 3.0, 1.5, dz, expo)
        assert math.isclose(px4_climb_rate(n, 3.0, 1.5, dz, expo), rate, abs_tol=1e-6)


@pytest.mark.parametrize("dz", [0.0, 0.1, 0.3])
def test_ardupilot_climb_stick_inverts_the_deadband(dz):
    for rate in (-1.5, -0.4, -0.01, 0.01, 1.0, 2.5):
        n = ardupilot_climb_stick(rate, 2.5, 1.5 if rate < 0 else 2.5, dz)
        c, top, bottom = n * 1000, 500 + dz * 1000, 500 - dz * 1000
        got = 2.5 * (c - top) / (1000 - top) if c > top else (1.5 if rate < 0 else 2.5) * (c - bottom) / bottom
        assert math.isclose(got, rate, abs_tol=1e-9)
