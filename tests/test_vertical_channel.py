"""The vertical-channel model (gateway.vehicle.vertical_channel) and the gateway owning the vertical channel:
frames that leave the vertical part unspecified rewritten to carry the judged latched command, both thrust
fields, the held setpoint kept flowing at the filter rate, the silent client's neutral command and hold
request, thrust semantics under both readings. Heights NED (z down), thrust normalised 0..1."""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import pytest

from gateway_guards_support import (ARDUPILOT, GCS, PX4, VEH, FakeRouter, Recorder, decode, gcs_frame, guard_context, make_state,
                                    observe)
from gateway.guards.attitude import ThrustGuard
from gateway.guard_log import GuardReporter
from gateway.guards.position import PositionGuard
from gateway.guards.runner import GuardRunner, RunnerSettings
from gateway.mavlink import frames
from gateway.safety.altitude_filter import AltitudeFilter
from gateway.safety.config import SafetyConfig
from gateway.vehicle import vertical_channel as vc
from gateway.vehicle.state import VehicleState
from gateway.vehicle.vertical_channel import Effect, Flavour

HOVER = 0.4
ATT = 7                                   # attitude + thrust, body rates ignored
YAW_ONLY = 0b0000101111111111 & ~1024 | 2048   # position, velocity, acceleration, yaw rate ignored
XY_ACCEL = 7 | 56 | 256 | 1024 | 2048
VZ_ONLY = 7 | 8 | 16 | 448 | 1024 | 2048


# ------------------------------------------------------------------------------------------ the model

@pytest.mark.parametrize("mask, px4, legacy, ardupilot, keep_last", [
    (ATT, Effect.REPLACES, Effect.REPLACES, Effect.REPLACES, Effect.REPLACES),
    (ATT | 64, Effect.ZEROES, Effect.KEEPS, Effect.DROPPED, Effect.KEEPS),
    (ATT | 64 | 32, Effect.REPLACES, Effect.KEEPS, Effect.DROPPED, Effect.KEEPS),
    (ATT | 128, Effect.DROPPED, Effect.REPLACES, Effect.REPLACES, Effect.REPLACES),    # thrust only
    (128, Effect.REPLACES, Effect.REPLACES, Effect.REPLACES, Effect.REPLACES),          # rates + thrust
    (1, Effect.REPLACES, Effect.REPLACES, Effect.DROPPED, Effect.REPLACES),             # some rates ignored
])
def test_attitude_effects_per_flavour(mask, px4, legacy, ardupilot, keep_last) -> None:
    got = [vc.attitude_effect(f, mask) for f in (Flavour.PX4, Flavour.PX4_LEGACY, Flavour.ARDUPILOT,
                                                 Flavour.KEEP_LAST)]
    assert got == [px4, legacy, ardupilot, keep_last]


@pytest.mark.parametrize("mask, px4, legacy, ardupilot, keep_last", [
    (YAW_ONLY, Effect.DROPPED, Effect.KEEPS, Effect.BRAKES, Effect.KEEPS),
    (XY_ACCEL, Effect.BRAKES, Effect.BRAKES, Effect.BRAKES, Effect.KEEPS),
    (VZ_ONLY, Effect.REPLACES, Effect.REPLACES, Effect.BRAKES, Effect.REPLACES),
    (2552, Effect.REPLACES, Effect.REPLACES, Effect.REPLACES, Effect.REPLACES),          # position + yaw
])
def test_position_effects_per_flavour(mask, px4, legacy, ardupilot, keep_last) -> None:
    got = [vc.position_effect(f, mask) for f in (Flavour.PX4, Flavour.PX4_LEGACY, Flavour.ARDUPILOT,
                                                 Flavour.KEEP_LAST)]
    assert got == [px4, legacy, ardupilot, keep_last]


def test_flavours_fields_read_and_unspecified() -> None:
    assert vc.flavours_for(PX4) == (Flavour.PX4, Flavour.PX4_LEGACY, Flavour.KEEP_LAST)
    assert vc.flavours_for(ARDUPILOT) == (Flavour.ARDUPILOT, Flavour.KEEP_LAST)
    assert vc.flavours_for(None) == tuple(Flavour)
    assert vc.fields_read(vc.flavours_for(PX4), ATT | 32) == {vc.THRUST, vc.THRUST_BODY}
    assert vc.fields_read((Flavour.ARDUPILOT,), ATT | 32) == {vc.THRUST}
    assert vc.fields_read(vc.flavours_for(PX4), ATT | 64 | 32) == {vc.THRUST_BODY}
    assert vc.attitude_unspecified(vc.flavours_for(PX4), ATT | 64)
    assert not vc.attitude_unspecified(tuple(Flavour), ATT)
    assert vc.position_unspecified(vc.flavours_for(ARDUPILOT), XY_ACCEL)
    assert not vc.position_unspecified(vc.flavours_for(ARDUPILOT), VZ_ONLY)


# ------------------------------------------------------------------------------------------ the gateway

@dataclass
class Rig:
    state: VehicleState
    thrust: ThrustGuard
    position: PositionGuard
    runner: GuardRunner
    router: FakeRouter
    rec: Recorder
    holds: list[float]
    clock: list[float]
    raw: bytes | None = None

    def play(self, msg, now: float):
        self.clock[0] = now
        self.raw = out = self.router.gcs(gcs_frame(msg))
        return None if out is None else decode(out)

    def thrust_body_z(self) -> float:
        """thrust_body[2] of the last frame forwarded (pymavlink 2.4.50 does not decode the extension)."""
        assert self.raw is not None
        return struct.unpack_from("<f", frames.full_payload(self.raw, frames.parse_header(self.raw)), 47)[0]

    def tick(self, now: float) -> None:
        self.clock[0] = now
        self.runner.tick(now)

    def sent(self) -> list:
        return [decode_own(m, p) for m, p in self.rec.to_vehicle]


def decode_own(msgid: int, payload: bytes):
    return decode(frames.build_frame(msgid, payload, 1, 191, 0))


def rig(z: float = -2.0, vz: float = 0.0, autopilot: int = PX4, semantics: str = "thrust") -> Rig:
    custom = 6 << 16 if autopilot == PX4 else 4
    state = make_state(z=z, vz=vz, autopilot=autopilot, custom_mode=custom)
    flt = AltitudeFilter(SafetyConfig(), HOVER)
    rec, router, clock, holds = Recorder(), FakeRouter(), [0.0], []
    reporter = GuardReporter(rec.statustext, lambda: False, None)  # type: ignore[arg-type]
    runner = GuardRunner(router, state, reporter, lambda: RunnerSettings(True, False, "drop", "deny_while_armed"),
                         rec.to_gcs.append, lambda m, p: rec.to_vehicle.append((m, p)), lambda f: None,
                         lambda: 0.5, lambda: clock[0], ask=lambda request, now: holds.append(now))
    ctx = guard_context(state, flt, HOVER, semantics)
    thrust, position = ThrustGuard(ctx), PositionGuard(ctx)
    runner.install([thrust, position], [thrust, position])
    return Rig(state, thrust, position, runner, router, rec, holds, clock)


def sat(thrust: float, mask: int = ATT, thrust_body: tuple[float, float, float] | None = None,
        q=(1.0, 0.0, 0.0, 0.0)):
    msg = GCS.set_attitude_target_encode(5, 1, 1, mask, list(q), 0.0, 0.0, 0.0, thrust)
    if thrust_body is not None:
        msg.pack(GCS)
        payload = msg.get_payload().ljust(39, b"\0") + struct.pack("<3f", *thrust_body)

        class Raw:                                      # a pre-packed message gcs_frame can pack
            def pack(self, mav, force_mavlink1=False):
                return frames.build_frame(82, payload, 245, 190, 0)
        return Raw()
    return msg


def climbing(r: Rig, z: float, vz: float, now: float) -> None:
    observe(r.state, VEH.local_position_ned_encode(1, 0, 0, z, 0, 0, vz), now)
    observe(r.state, VEH.attitude_encode(1, 0, 0, 0, 0, 0, 0), now)


def test_thrust_ignored_keepalive_carries_the_latched_thrust_judged_against_fresh_state() -> None:
    r = rig(z=-2.0)
    assert r.play(sat(0.9), 0.0).thrust == pytest.approx(0.9)           # far from the ceiling: passes
    for mask in (ATT | 64, ATT | 64 | 32):
        out = r.play(sat(0.0, mask), 0.01)
        assert out.type_mask == mask & ~64 and out.thrust == pytest.approx(0.9)   # the latched 0.9, not 0
    climbing(r, -8.5, -1.0, 0.02)
    out = r.play(sat(0.0, ATT | 64), 0.02)                                  # near the ceiling: limited
    assert out.thrust == pytest.approx(35.93 / 73.575, abs=1e-3) and not out.type_mask & 64


def test_thrust_body_with_the_ignore_bit_is_read_as_px4_does_and_raises_the_nominal() -> None:
    r = rig(z=-8.5, vz=-1.0)
    r.play(sat(0.3), 0.0)
    out = r.play(sat(0.0, ATT | 64 | 32, thrust_body=(0.0, 0.0, -1.0)), 0.01)   # PX4 1.12+ reads 1.0
    assert out.thrust == pytest.approx(35.93 / 73.575, abs=1e-3)
    assert r.thrust_body_z() == pytest.approx(-out.thrust)


@pytest.mark.parametrize("scalar", [1.0, math.nan, 1e38])
def test_a_bad_scalar_next_to_a_safe_thrust_body_is_never_forwarded_as_is(scalar: float) -> None:
    r = rig(z=-8.5, vz=-1.0)
    out = r.play(sat(scalar, ATT | 32, thrust_body=(0.0, 0.0, -0.3)), 0.0)
    assert math.isfinite(out.thrust) and out.thrust <= 35.93 / 73.575 + 1e-3
    if out.type_mask & 32:                                  # rewritten in place: both fields the same
        assert r.thrust_body_z() == pytest.approx(-out.thrust)


def test_thrust_only_frame_gets_an_attitude_so_px4_takes_it() -> None:
    r = rig(z=-2.0)
    out = r.play(sat(0.6, ATT | 128), 0.0)
    assert not out.type_mask & 128 and list(out.q) == pytest.approx([1, 0, 0, 0])
    assert out.thrust == pytest.approx(0.6)


def test_held_setpoint_flows_at_the_filter_rate_then_neutral_and_hold_once_silent() -> None:
    r = rig(z=-2.0)
    r.play(sat(0.9), 0.0)
    r.tick(0.02)
    assert r.rec.to_vehicle == []                          # the client's own frame is still the newest
    r.tick(0.04)
    r.tick(0.06)
    assert [m.thrust for m in r.sent()] == pytest.approx([0.9, 0.9])   # the client quiet: kept flowing
    r.play(sat(0.9), 0.07)
    r.tick(0.08)
    assert len(r.rec.to_vehicle) == 2 and r.holds == []
    climbing(r, -8.9, -1.0, 0.6)
    r.tick(0.6)                                            # silent for command_timeout: neutral, hold asked
    last = r.sent()[-1]
    assert last.thrust < HOVER and list(last.q) == pytest.approx([1, 0, 0, 0]) and r.holds == [0.6]
    r.tick(0.62)
    assert r.holds == [0.6, 0.62] and r.runner.held.silenced == 1
    observe(r.state, VEH.heartbeat_encode(2, 12, 129, 4 << 16 | 3 << 24, 4), 0.63)   # AUTO.LOITER
    n = len(r.rec.to_vehicle)
    r.tick(0.64)
    assert len(r.rec.to_vehicle) == n and r.runner.held.kind == ""          # left OFFBOARD: done


def test_semantics_both_keeps_both_readings_safe_and_neutralize() -> None:
    r = rig(z=-8.5, vz=-1.0, autopilot=ARDUPILOT, semantics="both")
    out = r.play(sat(0.9), 0.0)
    for semantics in ("thrust", "climb_rate"):
        alone = rig(z=-8.5, vz=-1.0, autopilot=ARDUPILOT, semantics=semantics).play(sat(0.9), 0.0)
        assert out.thrust <= alone.thrust + 1e-6
    assert r.thrust.neutral == pytest.approx(min(0.5, HOVER))
    r.runner.held.neutralize(0.01)
    r.tick(0.02)
    assert r.sent()[-1].thrust <= HOVER + 1e-6 and r.runner.held.silenced == 1


def vel(vz: float, mask: int = 2503, ax: float = 0.0):
    return GCS.set_position_target_local_ned_encode(5, 1, 1, 1, mask, 0, 0, 0, 0, 0, vz, ax, 0, 0, 0.3, 0)


@pytest.mark.parametrize("autopilot", [PX4, ARDUPILOT])
def test_position_target_without_vertical_part_carries_the_latched_vz(autopilot: int) -> None:
    r = rig(z=-5.0, autopilot=autopilot)
    assert r.play(vel(-3.0), 0.0).vz == pytest.approx(-3.0)
    out = r.play(vel(0.0, YAW_ONLY), 0.01)
    assert not out.type_mask & 32 and out.vz == pytest.approx(-3.0)          # the latched climb, judged
    horizontal_used = not out.type_mask & (8 | 16)
    assert horizontal_used == (autopilot == ARDUPILOT) and out.vx == 0.0     # ArduPilot: whole group
    climbing(r, -8.3, -3.0, 0.02)
    out = r.play(vel(0.0, XY_ACCEL, ax=0.5), 0.02)
    assert -3.0 < out.vz <= 0.0 and out.afx == pytest.approx(0.5)            # limited near the ceiling


def test_position_target_without_vertical_part_and_nothing_latched_holds_altitude() -> None:
    r = rig(z=-5.0)
    r.play(sat(0.9), 0.0)                                  # an attitude setpoint is held, not a velocity
    out = r.play(vel(0.0, XY_ACCEL, ax=0.5), 0.01)
    assert out.vz == 0.0 and not out.type_mask & 32 and r.runner.held.kind == "position"
