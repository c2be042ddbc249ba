"""The `intervals` guard: a GCS may not slow or stop the telemetry the gateway judges by.

The gateway asks the vehicle for its state streams at `gateway.message_rates_hz` (Hz, by message name;
`gateway.component.IntervalRequester`). A GCS slowing those streams leaves the state stale or coarse (the
vehicle climbs between two samples), so the requests that change stream rates are judged against the
needed rates, read live from the config (`rates()`; a rate of 0 Hz means the gateway does not need the
message):

* MAV_CMD_SET_MESSAGE_INTERVAL (511, COMMAND_LONG or COMMAND_INT; dispatched here by the runner):
  param1 message id (truncated toward zero, as the autopilots' C casts do), param2 interval in us
  (< 0 disables, 0 the vehicle's default, which may be slower). For a needed message, an interval longer
  than the gateway's, a disable or the default is REWRITTEN to the gateway's interval (float32, as sent):
  the GCS gets what it asked for or more. Faster requests and messages the gateway does not need pass.
  NaN/inf in param1 or param2: COMMAND_ACK DENIED.
* REQUEST_DATA_STREAM (66): req_message_rate (Hz), req_stream_id (MAV_DATA_STREAM_*), start_stop. Read two
  ways, since the frame does not say which autopilot reads it:
  - ArduPilot (libraries/GCS_MAVLink/GCS_Param.cpp, formerly GCS_Common.cpp, handle_request_data_stream):
    start_stop 0 stops the group, 1 sets it to req_message_rate, other values are ignored;
    MAV_DATA_STREAM_ALL sets every group but PARAMS. The rate is read as an int16 (a rate of 32768 or more
    is negative) and every message of the group gets the interval 1000 / rate ms (C integer division;
    0 Hz, and so any rate above 32768 + 1000, stops it; a negative interval becomes 60 s:
    `ardupilot_stream_interval_ms`), which overrides an earlier SET_MESSAGE_INTERVAL of those messages.
    The groups carrying messages the gateway may need (`STREAM_GROUPS`; GCS_MAVLink_Parameters.cpp, formerly
    ArduCopter/GCS_Mavlink.cpp, STREAM_*_msgs): POSITION: GLOBAL_POSITION_INT, LOCAL_POSITION_NED;
    EXTRA1: ATTITUDE; EXTENDED_STATUS: SYS_STATUS, GPS_RAW_INT. HOME_POSITION, EXTENDED_SYS_STATE and
    HEARTBEAT are in no group. The request PASSES as sent, so the GCS gets the rate it asked for on every
    message it asked for; when it would leave a needed message slower than needed, the gateway asks the
    vehicle for that message's rate again right after the request (a `RATES` request of the verdict: the vehicle
    component's MAV_CMD_SET_MESSAGE_INTERVAL, once the frame has gone on), with a notice. A GCS's
    `MAV_DATA_STREAM_ALL` at 4 Hz thus leaves everything at 4 Hz but the gateway's messages, at the
    gateway's rates: no group is raised, so no message the gateway does not need comes faster. A vehicle
    known to be PX4 is not read this way (it ignores the message): no notice, nothing asked again.
  - PX4: current PX4 ignores REQUEST_DATA_STREAM (deprecated for SET_MESSAGE_INTERVAL); older PX4
    (src/modules/mavlink/mavlink_receiver.cpp) read req_stream_id as a message id, start_stop 0 as stop and
    req_message_rate as an interval in ms. Unless the vehicle is known to be ArduPilot, a frame that would
    stop or slow a needed message under that reading is DENIED (dropped with a STATUSTEXT: the message
    has no ack).

A rewritten SET_MESSAGE_INTERVAL leaves the vehicle streaming at least as fast as the gateway asked, so
the gateway's own requests (`IntervalRequester`) need not be repeated; a passed REQUEST_DATA_STREAM that
resets a needed message does need them, and gets them (the verdict's `RATES` request).
"""

from __future__ import annotations

import math

from gateway.guards.base import Guard, Inbound, Request, RequestKind, Verdict
from gateway.guards.commands import CMD, Command, deny_command
from gateway.guards.context import GuardContext
from gateway.guards.events import GuardEvent
from gateway.guards.readings import float32, put_float
from gateway.mavlink import messages

SET_MESSAGE_INTERVAL = CMD["SET_MESSAGE_INTERVAL"]
PARAM2_OFFSET = messages.field_offset(messages.COMMAND_LONG, "param2")
assert PARAM2_OFFSET == messages.field_offset(messages.COMMAND_INT, "param2")

_STREAM = messages.dialect
#: ArduPilot MAV_DATA_STREAM group -> the messages (by dialect name) it carries.
STREAM_GROUPS: dict[int, tuple[str, ...]] = {
    _STREAM.MAV_DATA_STREAM_POSITION: ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),
    _STREAM.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE",),
    _STREAM.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS", "GPS_RAW_INT"),
}
STREAM_ALL = _STREAM.MAV_DATA_STREAM_ALL
MESSAGE_IDS = messages.MSG_IDS
assert all(n in MESSAGE_IDS for names in STREAM_GROUPS.values() for n in names)
_STREAM_NAMES = {v: e.name.removeprefix("MAV_DATA_STREAM_") for v, e in _STREAM.enums["MAV_DATA_STREAM"].items()}
_NAMES = {msgid: name for name, msgid in MESSAGE_IDS.items()}


class IntervalGuard(Guard):
    """The `intervals` guard (see the module docstring). `ctx.settings.message_rates_hz`: the rates the
    gateway needs (message name -> Hz), read at every decision."""

    name = "intervals"
    msgids = (messages.REQUEST_DATA_STREAM,)
    commands = ("SET_MESSAGE_INTERVAL",)

    def __init__(self, ctx: GuardContext) -> None:
        self.ctx = ctx
        self.model = ctx.model

    def rates(self) -> dict[str, float]:
        return dict(self.ctx.settings.message_rates_hz)

    def _needed_hz(self, msgid: int) -> float:
        """The rate (Hz) the gateway needs of `msgid`; 0 when it does not need it."""
        name = _NAMES.get(msgid)
        return self.rates().get(name, 0.0) if name is not None else 0.0

    # ------------------------------------------------------------------ SET_MESSAGE_INTERVAL

    def judge_command(self, cmd: Command, frame: Inbound) -> Verdict:
        """SET_MESSAGE_INTERVAL (`commands`, COMMAND_LONG / COMMAND_INT)."""
        msg_value, interval_us = cmd.params[0], cmd.params[1]
        for field, value in (("param1", msg_value), ("param2", interval_us)):
            if not math.isfinite(value):
                return deny_command(cmd, frame.now, field, value, f"{field} not finite", self.ctx.state)
        msgid = int(msg_value)
        hz = self._needed_hz(msgid)
        if hz <= 0.0:
            return Verdict.pass_()
        needed_us = float32(1e6 / hz)
        if 0.0 < interval_us <= needed_us:
            return Verdict.pass_()
        name = _NAMES[msgid]
        reason = ("disable" if interval_us < 0 else "vehicle default" if interval_us == 0
                  else f"{interval_us / 1000:g} ms > {needed_us / 1000:g} ms")
        event = GuardEvent(frame.now, cmd.name, "param2", "clamp", interval_us, needed_us, f"{name}: {reason}",
                           f"{name} interval kept at {needed_us / 1000:g} ms")
        return Verdict.rewrite(put_float(cmd.payload, PARAM2_OFFSET, needed_us), event)

    # ------------------------------------------------------------------ REQUEST_DATA_STREAM

    def judge(self, frame: Inbound) -> Verdict:
        m = messages.unpack(frame.msgid, frame.payload)
        rate, stream, start_stop = m["req_message_rate"], m["req_stream_id"], m["start_stop"]
        events: list[GuardEvent] = []
        reset: dict[int, float] = {}
        px4 = self.model.is_px4
        if start_stop in (0, 1) and not px4:                         # ArduPilot's reading (PX4 ignores it)
            interval_ms = ardupilot_stream_interval_ms(rate, start_stop)
            asked = 1000.0 / interval_ms if interval_ms else 0.0
            carried = (tuple(n for names in STREAM_GROUPS.values() for n in names) if stream == STREAM_ALL
                       else STREAM_GROUPS.get(stream, ()))
            reset = {MESSAGE_IDS[n]: hz for n in carried if (hz := self.rates().get(n, 0.0)) > asked}
            if reset:
                group = _STREAM_NAMES.get(stream, str(stream))
                kept = ", ".join(f"{_NAMES[m]} {hz:g}" for m, hz in reset.items())
                events.append(GuardEvent(frame.now, "REQUEST_DATA_STREAM", "req_message_rate", "clamp", asked,
                                         min(reset.values()), f"{group} at {asked:g} Hz would slow {kept} Hz",
                                         f"{group} stream {asked:g} Hz; kept {kept} Hz"))
        if not self.model.is_ardupilot:                            # older PX4's reading
            hz = self._needed_hz(stream)
            if hz > 0.0 and (start_stop == 0 or (rate > 0 and 1000.0 / rate < hz)):
                reason = f"would {'stop' if start_stop == 0 else 'slow'} {_NAMES[stream]} (PX4 reading)"
                events.append(GuardEvent(frame.now, "REQUEST_DATA_STREAM", "req_stream_id", "deny", float(stream),
                                         math.nan, reason, f"data stream request denied: {reason}"))
                return Verdict.deny(reason, *events)
        verdict = Verdict.pass_(*events)
        return verdict.with_(requests=(Request(RequestKind.RATES, reset),)) if reset else verdict


def ardupilot_stream_interval_ms(rate: int, start_stop: int) -> int:
    """The interval (ms; 0 = stopped) ArduPilot gives every message of a group for REQUEST_DATA_STREAM
    `rate` (uint16, Hz) with start_stop 0 or 1 (handle_request_data_stream, get_interval_for_stream): the
    rate as an int16, 1000 / rate in C integer division, a negative result taken as 60 s."""
    freq = (rate - 65536 if rate >= 32768 else rate) if start_stop == 1 else 0
    if freq == 0:
        return 0
    interval = int(1000 / freq)                 # C division truncates toward zero
    return 60000 if interval < 0 or interval > 60000 else interval
