"""The status line a person reads: height against ceiling and boundary, the state's age, what the filter
did since the last line (idle, passing, LIMITING, FALLBACK), per-link rates, and frames with no peer to go
to named for what they are (not counted as lost); LOG STOPPED when logging stopped."""

from __future__ import annotations

import re
from pathlib import Path

from test_gateway_app import make, sat, telemetry

LINK = re.compile(r"gcs in (\d+)/s out (\d+)/s \S+ kB/s, malformed (\d+), lost (\d+), sent to no peer (\d+)")


def parts(line: str) -> list[str]:
    return line.split(" | ")


def test_before_a_vehicle_the_line_says_so() -> None:
    gw, _router, _clock = make()
    p = parts(gw.status_line())
    assert p[0] == "height unknown, ceiling 10.0 m, boundary 9.0 m"
    assert p[1] == "no vehicle yet" and p[2].startswith("filter idle: 0 decisions")


def test_height_state_age_and_what_the_filter_does() -> None:
    gw, router, clock = make()
    telemetry(router, z=-2.0)
    clock.t += 0.014
    p = parts(gw.status_line())
    assert p[0] == "height 2.00 m, ceiling 10.0 m, boundary 9.0 m"
    assert p[1] == "state 14 ms old, OFFBOARD, armed"
    router.gcs_frame(sat(0.5))
    assert parts(gw.status_line())[2].startswith("filter passing: 1 decisions, 0 limited, 0 fallbacks")
    telemetry(router, z=-8.5, vz=-1.0)
    router.gcs_frame(sat(0.9))
    assert parts(gw.status_line())[2].startswith("filter LIMITING: 2 decisions, 1 limited, 0 fallbacks")
    assert parts(gw.status_line())[2].startswith("filter idle: 2 decisions")       # nothing since the last line
    clock.t += 1.0                                                                   # the state goes stale
    router.gcs_frame(sat(0.9))
    p = parts(gw.status_line())
    assert p[1].startswith("state STALE (stale position+attitude)")
    assert p[2].startswith("filter FALLBACK: 3 decisions, 1 limited, 1 fallbacks")


def test_frames_with_no_gcs_to_go_to_are_not_lost() -> None:
    gw, router, clock = make()
    link = router.link
    link.counters.dropped, link.counters.no_peer = 7, 5       # 5 had no peer, 2 were lost on the way out
    link.counters.frames_in, link.counters.frames_out = 0, 0
    gw.status_line()
    clock.t += 2.0
    link.counters.frames_in, link.counters.frames_out = 100, 300
    m = LINK.search(gw.status_line())
    assert m is not None and tuple(map(int, m.groups())) == (50, 150, 0, 2, 5)


def test_full_turns_clock_steps_and_unstamped_datagrams_are_on_the_line_once_there_are_some() -> None:
    gw, router, _clock = make()
    assert "full turns" not in gw.status_line() and "clock steps" not in gw.status_line()
    c = router.link.counters
    c.full_turns, c.clock_steps, c.unstamped = 4, 1, 3
    assert "sent to no peer 0, full turns 4, clock steps 1, unstamped 3" in gw.status_line()


def test_log_stopped_is_on_the_line(tmp_path: Path) -> None:
    gw, _router, _clock = make(tmp_path)
    assert parts(gw.status_line())[-1] == "log on"
    assert gw.logs is not None
    gw.logs.fail(OSError(28, "No space left on device"))
    assert parts(gw.status_line())[-1] == f"LOG STOPPED: No space left on device in {tmp_path}"
    gw.close()
