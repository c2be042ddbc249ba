"""What a guard decision reports: one `GuardEvent` per decision, handed to an `EventSink`.

The sink the gateway runs is `gateway.guard_log.GuardReporter` (app level: it counts, writes the CSV and
announces by STATUSTEXT); the guards and the runner only know this protocol. Times are monotonic seconds.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

ACTIONS = ("pass", "clamp", "limit", "deny", "drop", "takeover", "release")


@dataclass(frozen=True, slots=True)
class GuardEvent:
    """One decision of a position/command/mission guard.

    source: what was judged ("SPT_LOCAL f8", "NAV_TAKEOFF", "PARAM_SET MIS_TAKEOFF_ALT", "MISSION_ITEM_INT 3");
    field: the field ("z", "vz", "afz", "param7", "value"); action: one of ACTIONS ("pass": judged and left
    alone; "clamp": a position/altitude moved into the band; "limit": a velocity/acceleration limited;
    "deny": refused with an answer to the client; "drop": not forwarded, fail-safe; "takeover", "release":
    the flight guard took or gave back the vertical channel, `gateway.guards.flight_guard`);
    nominal, sent: the field as commanded and as sent (field units; nan when there is none);
    reason: why; notice: the STATUSTEXT text ('' for none).
    """

    t: float
    source: str
    field: str
    action: str
    nominal: float
    sent: float
    reason: str = ""
    notice: str = ""
    reemitted: bool = False


class EventSink(Protocol):
    """Where the runner reports every guard event (`gateway.guard_log.GuardReporter` in the gateway)."""

    def report(self, e: GuardEvent) -> None: ...
