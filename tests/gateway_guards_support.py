"""Helpers for the unit tests of the guards: a vehicle state fed with pymavlink-built telemetry, frames
from a GCS (245/190), a recorder for what the guards send, and the app's guard set
(`gateway.guards.registry.build_guards`) on a runner and a fake router."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from gateway.config import DEFAULT_MESSAGE_RATES_HZ  # noqa: E402
from gateway.guards.attitude import ThrustGuard  # noqa: E402
from gateway.guards.base import Request, RequestKind  # noqa: E402
from gateway.guards.commands import CommandGuard  # noqa: E402
from gateway.guards.context import GuardContext, GuardSettings  # noqa: E402
from gateway.guard_log import GuardReporter  # noqa: E402
from gateway.guards.intervals import IntervalGuard  # noqa: E402
from gateway.guards.mission import MissionGuard  # noqa: E402
from gateway.guards.mode import ModeGuard  # noqa: E402
from gateway.guards.position import PositionGuard  # noqa: E402
from gateway.guards.registry import GuardSet, build_guards  # noqa: E402
from gateway.guards.runner import GuardRunner, RunnerSettings  # noqa: E402
from gateway.guards.vehicle_params import VehicleParamGuard  # noqa: E402
from gateway.mavlink import frames  # noqa: E402
from gateway.safety.altitude_filter import AltitudeFilter  # noqa: E402
from gateway.safety.config import SafetyConfig  # noqa: E402
from gateway.vehicle.model import VehicleModel  # noqa: E402
from gateway.vehicle.state import VehicleState  # noqa: E402
from fakes import FakeRouter  # noqa: E402

VEH = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
GCS = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
HOME_AMSL = 488.0
PX4, ARDUPILOT = mavlink.MAV_AUTOPILOT_PX4, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
PX4_OFFBOARD = 6 << 16


def guard_context(state: VehicleState, flt: AltitudeFilter | None = None, hover: float = 0.4,
                  semantics: str = "thrust", **settings: object) -> GuardContext:
    """A guard context as the app builds it: `flt` (default: the default SafetyConfig's at `hover`), a
    vehicle model with `hover` and `semantics` (its autopilot from the state's HEARTBEAT), `settings`."""
    flt = flt or AltitudeFilter(SafetyConfig(), hover)
    model = VehicleModel(semantics, hover)
    if state.heartbeat is not None:
        model.appeared(state.heartbeat.autopilot)
    return GuardContext(flt, state, model, GuardSettings(**settings))  # type: ignore[arg-type]


def thrust_guard(state: VehicleState, flt: AltitudeFilter | None = None, hover: float = 0.4,
                 semantics: str = "thrust", **settings: object) -> ThrustGuard:
    """The attitude guard alone on `guard_context(...)` (its model: `guard.model`)."""
    return ThrustGuard(guard_context(state, flt, hover, semantics, **settings))


def observe(state: VehicleState, msg: mavlink.MAVLink_message, now: float) -> None:
    msg.pack(VEH)
    raw = msg.get_payload()
    state.observe(msg.get_msgId(), 1, 1, raw + bytes(msg.unpacker.size - len(raw)), now)
    state.update()


def make_state(z: float | None = -2.0, vz: float = 0.0, roll: float = 0.0, pitch: float = 0.0, yaw: float = 0.0,
               home_amsl: float | None = HOME_AMSL, home_z: float = 0.0, autopilot: int = PX4,
               custom_mode: int = PX4_OFFBOARD, now: float = 0.0) -> VehicleState:
    """A vehicle state as the app builds it: HEARTBEAT, and (unless z is None) LOCAL_POSITION_NED, ATTITUDE,
    HOME_POSITION (home_amsl None: no home) at time `now`. z, vz NED in the local frame."""
    s = VehicleState(state_timeout=0.2)
    observe(s, VEH.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, autopilot, 129, custom_mode, 4), now)
    if z is not None:
        observe(s, VEH.local_position_ned_encode(1, 0, 0, z, 0, 0, vz), now)
        observe(s, VEH.attitude_encode(1, roll, pitch, yaw, 0, 0, 0), now)
    if home_amsl is not None:
        observe(s, VEH.home_position_encode(473977420, 85455940, int(home_amsl * 1000), 0, 0, home_z,
                                            [1, 0, 0, 0], 0, 0, 0), now)
    return s


def gcs_frame(msg: mavlink.MAVLink_message) -> tuple[frames.FrameHeader, bytes]:
    frame = msg.pack(GCS)
    GCS.seq = (GCS.seq + 1) % 256
    return frames.parse_header(frame), frame


def vehicle_frame(msg: mavlink.MAVLink_message) -> tuple[frames.FrameHeader, bytes]:
    frame = msg.pack(VEH)
    return frames.parse_header(frame), frame


def decode(frame: bytes) -> mavlink.MAVLink_message:
    return mavlink.MAVLink(None).decode(bytearray(frame))


def payload_of(frame: bytes) -> bytes:
    return frames.full_payload(frame, frames.parse_header(frame))


@dataclass
class Recorder:
    """What the guards sent: STATUSTEXTs (text, severity), frames to the GCSs, own payloads to the vehicle."""

    texts: list[tuple[str, int]] = field(default_factory=list)
    to_gcs: list[bytes] = field(default_factory=list)
    to_vehicle: list[tuple[int, bytes]] = field(default_factory=list)
    monitor: bool = False

    def statustext(self, text: str, severity: int, key: str | None, now: float | None) -> bool:
        self.texts.append((text, severity))
        return True

    def gcs_messages(self) -> list[mavlink.MAVLink_message]:
        return [decode(f) for f in self.to_gcs]


@dataclass
class Guards:
    """The guard pipeline as the app wires it (`build_guards`), on a fake router: `play` runs a GCS frame
    through the hooks, `tick` re-judges the held setpoint, `observe_param` feeds a PARAM_VALUE to the vehicle
    model, `set(...)` changes the live settings (commands, mission, monitor_only, fallback, message_rates_hz)."""

    state: VehicleState
    filter: AltitudeFilter
    rec: Recorder
    reporter: GuardReporter
    runner: GuardRunner
    router: "FakeRouter"
    ctx: GuardContext
    guards: GuardSet
    settings: dict[str, object]
    clock: list[float]
    requested_after: list[dict[int, float]]        # the RATES requests of the verdicts (intervals guard)
    holds_requested: list[float]                   # the HOLD requests (thrust fallback, silent client)

    @property
    def model(self) -> VehicleModel:
        return self.ctx.model

    @property
    def position(self) -> PositionGuard:
        return self.guards.position

    @property
    def commands(self) -> CommandGuard:
        return self.guards.commands

    @property
    def mission(self) -> MissionGuard:
        return self.guards.mission

    @property
    def mode(self) -> ModeGuard:
        return self.guards.mode

    @property
    def vehicle_param(self) -> VehicleParamGuard:
        return self.guards.vehicle_param

    @property
    def intervals(self) -> IntervalGuard:
        return self.guards.intervals

    @property
    def thrust(self) -> ThrustGuard:
        return self.guards.thrust

    def set(self, **changes: object) -> None:
        """Change the live settings, as the app does when the configuration changes."""
        self.settings.update(changes)
        self.ctx.settings = _guard_settings(self.settings)

    def play(self, header: frames.FrameHeader, frame: bytes, now: float = 0.05) -> bytes | None:
        self.clock[0] = now
        return self.router.gcs((header, frame))

    def tick(self, now: float) -> None:
        self.clock[0] = now
        self.runner.tick(now)

    def observe_param(self, header: frames.FrameHeader, frame: bytes) -> None:
        """A PARAM_VALUE as the app takes it: from the vehicle's autopilot only."""
        if (header.sysid, header.compid) != (self.state.sysid, self.state.compid):
            return
        m = decode(frame)
        self.model.on_param_value(m.param_id, m.param_value)


def _guard_settings(settings: dict[str, object]) -> GuardSettings:
    return GuardSettings(str(settings["commands"]), str(settings["mission"]), str(settings["fallback"]),
                         bool(settings["monitor"]), dict(settings["message_rates_hz"]))  # type: ignore[call-overload]


def make_guards(state: VehicleState, config: SafetyConfig | None = None, commands: str = "clamp",
                mission: str = "clamp", command_timeout: float = 0.5, log_dir: object = None) -> Guards:
    """The app's guard set (`build_guards`) on one state, runner and reporter; `g.set(...)` changes the live
    settings (`g.settings` holds them, with the monitor flag, the command timeout, unknown_messages and
    actuators, which the runner reads live)."""
    rec = Recorder()
    settings: dict[str, object] = {"commands": commands, "mission": mission, "monitor": False, "fallback": "hover",
                                   "command_timeout": command_timeout,
                                   "unknown_messages": "drop", "actuators": "deny_while_armed",
                                   "message_rates_hz": DEFAULT_MESSAGE_RATES_HZ}
    monitor = lambda: bool(settings["monitor"])  # noqa: E731
    flt = AltitudeFilter(config or SafetyConfig(), 0.4)
    reporter = GuardReporter(rec.statustext, monitor, log_dir)  # type: ignore[arg-type]
    router, clock = FakeRouter(), [0.0]
    ctx = guard_context(state, flt)
    ctx.settings = _guard_settings(settings)
    requested_after: list[dict[int, float]] = []
    holds: list[float] = []

    def runner_settings() -> RunnerSettings:
        return RunnerSettings(flt.config.enabled, monitor(), str(settings["unknown_messages"]),
                              str(settings["actuators"]))

    def ask(request: Request, now: float) -> None:
        if request.kind is RequestKind.RATES:
            requested_after.append(dict(request.rates_hz))
        else:
            holds.append(now)

    runner = GuardRunner(router, state, reporter, runner_settings, rec.to_gcs.append,  # type: ignore[arg-type]
                         lambda m, p: rec.to_vehicle.append((m, p)), lambda f: None,
                         lambda: float(settings["command_timeout"]), lambda: clock[0], ask=ask)
    guards = build_guards(ctx)
    runner.install(guards.all, guards.setpoint_guards)
    return Guards(state, flt, rec, reporter, runner, router, ctx, guards, settings, clock, requested_after, holds)


def isclose32(a: float, b: float) -> bool:
    """Equal to float32 precision."""
    return math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-5)
