"""gateway.component STATUSTEXT severities: CRITICAL once per kind, then at most once every CRITICAL_REPEAT_S
(WARNING in between), whatever the caller's own repeat period (the ArduPilot thrust_semantics reminder every
10 s is CRITICAL once a minute, not every 10 s); other severities pass unchanged."""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

from gateway.component import CRITICAL_REPEAT_S, Component  # noqa: E402
from gateway.mavlink import messages  # noqa: E402
from fakes import FakeClock  # noqa: E402

CRIT, WARN, NOTICE, EMERG = (messages.SEVERITY_CRITICAL, messages.SEVERITY_WARNING, messages.SEVERITY_NOTICE,
                             mavlink.MAV_SEVERITY_EMERGENCY)


def sent_severities(frames: list[bytes]) -> list[tuple[int, str]]:
    dec = mavlink.MAVLink(None)
    return [(m.severity, m.text) for m in (dec.decode(bytearray(f)) for f in frames)]


def test_a_repeated_critical_without_key_is_critical_once_a_minute_and_warning_between() -> None:
    frames: list[bytes] = []
    clock = FakeClock(100.0)
    comp = Component(frames.append, lambda _f: None, clock=clock)
    severities = []
    for _ in range(13):                                  # every 10 s for 2 minutes, like the semantics reminder
        frames.clear()
        comp.statustext("thrust_semantics climb_rate per vehicle", CRIT)
        severities.append(sent_severities(frames)[0][0])
        clock.t += 10.0
    assert severities == [CRIT] + [WARN] * 5 + [CRIT] + [WARN] * 5 + [CRIT]
    assert comp.criticals_demoted == 10 and comp.statustexts_sent == 13


def test_criticals_of_different_kinds_are_each_critical_and_the_caller_now_is_used() -> None:
    frames: list[bytes] = []
    comp = Component(frames.append, lambda _f: None, clock=lambda: 1e9)     # `now` given: the clock unused
    comp.statustext("altitude filter DISABLED", CRIT, "enable", now=0.0)
    comp.statustext("ceiling infeasible, least violation", CRIT, "infeasible", now=1.0)
    comp.statustext("ceiling infeasible, least violation", CRIT, "infeasible", now=2.5)
    comp.statustext("ceiling infeasible, least violation", CRIT, "infeasible", now=1.0 + CRITICAL_REPEAT_S)
    comp.statustext("altitude filter DISABLED", CRIT, "enable", now=30.0)
    assert [s for s, _ in sent_severities(frames)] == [CRIT, CRIT, WARN, CRIT, WARN]


def test_more_severe_than_critical_keeps_its_severity_and_other_severities_pass() -> None:
    frames: list[bytes] = []
    comp = Component(frames.append, lambda _f: None, clock=FakeClock(100.0))
    comp.statustext("boom", EMERG)
    comp.statustext("boom", EMERG)
    for _ in range(3):
        comp.statustext("limiting thrust", NOTICE)
        comp.statustext("fallback", WARN)
    assert [s for s, _ in sent_severities(frames)] == [EMERG, WARN] + [NOTICE, WARN] * 3
    assert comp.criticals_demoted == 1


def test_a_long_critical_is_demoted_whole_every_chunk_the_same_severity() -> None:
    frames: list[bytes] = []
    clock = FakeClock(100.0)
    comp = Component(frames.append, lambda _f: None, clock=clock)
    text = "thrust_semantics climb_rate per vehicle (GUID_OPTIONS bit 3 clear): thrust read as climb rate"
    comp.statustext(text, CRIT)
    comp.statustext(text, CRIT)
    got = sent_severities(frames)
    assert len(got) == 6 and [s for s, _ in got] == [CRIT] * 3 + [WARN] * 3
    assert "".join(t for _, t in got[:3]) == "altguard: " + text
