"""The gateway's TIMESYNC probe of the vehicle: it brackets the vehicle's clock for `TelemetryAge`.

The gateway sends TIMESYNC(tc1 = 0, ts1 = its clock in ns) to the vehicle; PX4 (`MavlinkTimesync`) and
ArduPilot (`GCS_MAVLINK::handle_timesync`) answer with tc1 = their boot clock in ns and ts1 echoed. An
answer whose ts1 is one of the last few the gateway sent is evidence for `TelemetryAge.observe_timesync`;
answers to other clients' requests (their own ts1) are not. Times: the gateway's monotonic clock, s.
"""

from __future__ import annotations

from collections import deque

from gateway.mavlink import messages
from gateway.vehicle.telemetry_age import TelemetryAge

_ANSWER = messages.reader(messages.TIMESYNC, "tc1", "ts1")      # ns
REMEMBERED = 10                       # requests whose answers are still taken


class TimesyncProbe:
    """Makes the gateway's TIMESYNC requests and feeds their answers to `age`."""

    def __init__(self, age: TelemetryAge) -> None:
        self.age = age
        self._sent: deque[int] = deque(maxlen=REMEMBERED)
        self.answers = 0

    def request(self, now: float) -> bytes:
        """The TIMESYNC payload to send the vehicle at `now` (s)."""
        ts1 = int(now * 1e9)
        self._sent.append(ts1)
        return messages.pack(messages.TIMESYNC, {"tc1": 0, "ts1": ts1})

    def answer(self, payload: bytes, arrival: float) -> None:
        """A TIMESYNC from the vehicle (zero-extended payload) that arrived at `arrival` (s): taken if it
        answers one of the gateway's requests."""
        tc1, ts1 = _ANSWER(payload)
        if tc1 == 0 or ts1 not in self._sent:
            return
        self.answers += 1
        self.age.observe_timesync(tc1 / 1e9, ts1 / 1e9, arrival)
