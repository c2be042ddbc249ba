"""The ArduCopter comparison script (altguard_tools.ardupilot_compare) on the simulator, lockstep: the acks
ArduCopter SITL gave for issue 20 (docs/ardupilot-sitl.md), straight to the simulator; and the guarded
flights behind the gateway, judged by the simulator's truth, with the same frames flown straight to prove
they climb."""

from __future__ import annotations

import pytest

from altguard_tools import ardupilot_compare as compare
from altguard_tools.client import ArduPilotClient
from altguard_tools.lockstep import World
from gateway.config import load_config

pytestmark = pytest.mark.world   # flies in the lockstep world: `make test-fast` leaves it out

CEILING_M = -load_config(None).safety.z_boundary_ned - load_config(None).safety.position_margin_m
#   the default config's position clamp above home (8.75 m), the guarded flights' bound


@pytest.fixture
def low_hover(monkeypatch):
    monkeypatch.setattr(compare, "HOVER_M", 5.0)


def fly(through: bool, cases: list[str]) -> tuple[list[dict[str, str]], float]:
    with World(gateway=load_config(None) if through else None, autopilot="ardupilot") as w:
        rows = compare.run(w.client(ArduPilotClient), cases)       # type: ignore[arg-type]
        return rows, w.peak_m


def test_the_commands_are_answered_as_arducopter_answers_them(low_hover) -> None:
    rows, _ = fly(False, ["commands"])
    acks = {(r["case"], r["sent"].split(",")[0]): r["ack"] for r in rows}
    assert acks == {("NAV_TAKEOFF while flying", "COMMAND_LONG param7 30"): "FAILED",
                    ("DO_CHANGE_ALTITUDE", "COMMAND_LONG 30 m"): "UNSUPPORTED",
                    ("DO_CHANGE_ALTITUDE", "COMMAND_INT 30 m"): "UNSUPPORTED",
                    ("DO_REPOSITION", "COMMAND_INT here"): "ACCEPTED",
                    ("DO_REPOSITION", "COMMAND_LONG here"): "UNSUPPORTED"}
    reposition = next(r for r in rows if r["sent"].startswith("COMMAND_INT here"))
    assert float(reposition["end_m"]) == pytest.approx(10.0, abs=0.2)          # 5 m + 5 m, as SITL flies it


@pytest.mark.parametrize("case", ["position_high", "attitude8"])
def test_a_guarded_flight_stays_under_the_ceiling_and_the_same_frames_straight_climb_past_it(low_hover,
                                                                                             case) -> None:
    _, straight_peak = fly(False, [case])
    rows, peak = fly(True, [case])
    assert straight_peak > CEILING_M + 5.0
    assert not [r for r in rows if r["ack"].startswith("timed out")]
    assert peak <= CEILING_M + 0.15                                             # the truth, not the telemetry
