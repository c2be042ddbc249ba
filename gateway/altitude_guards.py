"""Wires the position, command and mission guards into a running gateway (`gateway.app.Gateway`).

Router hooks (all on the router's I/O thread):
* GCS -> vehicle guards: SET_POSITION_TARGET_LOCAL_NED (84) and _GLOBAL_INT (86) (gateway.guards.position),
  COMMAND_LONG (76), COMMAND_INT (75) and PARAM_SET (23) (gateway.guards.commands), MISSION_COUNT (44),
  MISSION_ITEM (39) and MISSION_ITEM_INT (73) (gateway.guards.mission); SET_ATTITUDE_TARGET (82) only
  clears the held position/velocity setpoint (a position/velocity setpoint likewise clears the held thrust).
* vehicle -> GCS observer: PARAM_VALUE (22), for the vehicle's takeoff height.
* timers: the velocity/acceleration re-emitter at `filter_rate_hz` (the rate at start), the takeoff-height
  request and the event CSV flush.
GCS frames a guard keeps from the vehicle, and the acks sent in the vehicle's name, go in the tlog.
The guards read `commands`, `mission`, `command_timeout`, `monitor_only` and the safety band live from the
gateway, so a parameter set from a GCS applies at once.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Callable

from gateway.mavlink import frames
from gateway.guards.commands import MSG_COMMAND_INT, MSG_COMMAND_LONG, MSG_PARAM_SET, MSG_PARAM_VALUE, CommandGuard
from gateway.guards.readings import GuardReporter
from gateway.guards.mission import MSG_MISSION_COUNT, MSG_MISSION_ITEM, MSG_MISSION_ITEM_INT, MissionGuard
from gateway.guards.position import (MSG_SET_POSITION_TARGET_GLOBAL_INT, MSG_SET_POSITION_TARGET_LOCAL_NED,
                                    PositionGuard)

if TYPE_CHECKING:
    from gateway.app import Gateway

Guard = Callable[[object, frames.FrameHeader, bytes], "bytes | None"]
MSG_SET_ATTITUDE_TARGET = 82
HOUSEKEEPING_PERIOD_S = 0.5


class AltitudeGuards:
    """The three guards of one gateway, their reporter (counts, CSV in `log_dir`, STATUSTEXT) and hooks."""

    def __init__(self, gw: "Gateway", log_dir: str | Path | None = None) -> None:
        self.gw = gw
        router = gw.router
        monitor = lambda: gw.monitor_only  # noqa: E731
        self.reporter = GuardReporter(gw.component.statustext, monitor, log_dir)
        self.position = PositionGuard(gw.filter, gw.state, self.reporter, gw._send_own_to_vehicle, monitor,
                                      lambda: gw.config.gateway.command_timeout, gw.config.gateway.filter_rate_hz,
                                      gw.reemitter.clear)
        self.commands = CommandGuard(gw.filter, gw.state, self.reporter, lambda: gw.config.gateway.commands,
                                     monitor, self._send_gcs, self._send_own)
        self.mission = MissionGuard(gw.filter, gw.state, self.reporter, lambda: gw.config.gateway.mission,
                                    monitor, self._send_gcs)
        for msgid in (MSG_SET_POSITION_TARGET_LOCAL_NED, MSG_SET_POSITION_TARGET_GLOBAL_INT):
            router.add_guard(msgid, self._hook(self.position.guard))
        router.add_guard(MSG_SET_ATTITUDE_TARGET, self._on_attitude_target)
        for msgid in (MSG_COMMAND_LONG, MSG_COMMAND_INT):
            router.add_guard(msgid, self._hook(self.commands.guard_command))
        router.add_guard(MSG_PARAM_SET, self._hook(self.commands.guard_param_set))
        router.add_observer(MSG_PARAM_VALUE, self.commands.observe_param_value, from_vehicle=True)
        router.add_guard(MSG_MISSION_COUNT, self._hook(self.mission.guard_count))
        for msgid in (MSG_MISSION_ITEM, MSG_MISSION_ITEM_INT):
            router.add_guard(msgid, self._hook(self.mission.guard_item))
        router.call_every(1.0 / gw.config.gateway.filter_rate_hz, lambda: self.position.tick(gw.clock()))
        router.call_every(HOUSEKEEPING_PERIOD_S, self._housekeeping)

    def _hook(self, judge: Callable[[object, frames.FrameHeader, bytes, float], bytes | None]) -> Guard:
        """A router guard around `judge(link, header, frame, now)`; frames it keeps from the vehicle still go
        in the tlog, as the app does for the GCS frames it answers itself."""
        def guard(link: object, header: frames.FrameHeader, frame: bytes) -> bytes | None:
            out = judge(link, header, frame, self.gw.clock())
            if out is None and self.gw.tlog is not None:
                self.gw.tlog.record(frame)
            return out
        return guard

    def _send_gcs(self, frame: bytes) -> None:
        """A reply made in the vehicle's name (COMMAND_ACK, MISSION_ACK): to every GCS and the tlog."""
        self.gw.router.send_to_gcs(frame)
        if self.gw.tlog is not None:
            self.gw.tlog.record(frame)

    def _send_own(self, msgid: int, payload: bytes) -> None:
        self.gw.router.send_to_vehicle(self.gw.component.frame(msgid, payload))

    def _on_attitude_target(self, link: object, header: frames.FrameHeader, frame: bytes) -> bytes:
        self.position.clear()
        return frame

    def _housekeeping(self) -> None:
        self.commands.tick(self.gw.clock())
        self.reporter.flush()

    def status(self) -> str:
        """Counts for the status line."""
        return self.reporter.status()

    def close(self) -> None:
        """Write the rest of the event CSV."""
        self.reporter.close()
