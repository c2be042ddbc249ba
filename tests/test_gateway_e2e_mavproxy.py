"""MAVProxy (headless, a real client) through the gateway, by the operator guide's route
(docs/operator-guide.md): `vehicle 1:191` makes the gateway's component MAVProxy's target, so MAVProxy
prints its STATUSTEXTs and `param fetch` lists the AG_* parameters; a command for 191 the gateway does not implement gets COMMAND_ACK UNSUPPORTED; a refusal
reason longer than one STATUSTEXT (50 characters) arrives as one reassembled line; `vehicle 1:1` goes back
to the autopilot, whose denied command is answered in its name. The simulator sits on the ground (no flight)."""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import pytest

from gateway.params import PARAMS
from gateway_e2e import HeadlessMavproxy
from support import wait_until

from altguard_tools import fly  # noqa: E402

pytestmark = pytest.mark.e2e


@pytest.fixture()
def mavproxy(tmp_path: Path) -> Iterator[HeadlessMavproxy]:
    procs = fly.Processes()
    mp = None
    try:
        setup = fly.start_stack(procs, tmp_path, "mavproxy", True, gateway_args=("--param-file", "none"))
        mp = HeadlessMavproxy(setup.client_url, tmp_path)
        wait_until(lambda: mp.saw("online system 1"), 30, what="MAVProxy to see the vehicle")
        yield mp
    finally:
        if mp is not None:
            mp.stop()
            print("\n".join(mp.lines[-40:]))
        procs.stop_all()


def test_mavproxy_sees_the_gateways_statustexts_and_parameters_after_vehicle_1_191(
        mavproxy: HeadlessMavproxy) -> None:
    mp = mavproxy
    mark = mp.send("vehicle 1:191")
    wait_until(lambda: mp.saw("Set vehicle 1:191", mark), 10, what="the target switch")

    mark = mp.send("param fetch")
    wait_until(lambda: mp.saw(f"Received {len(PARAMS)} parameters", mark), 30, what="the AG_* parameter list")
    mark = mp.send("param show AG_CEIL_H")
    wait_until(lambda: mp.saw("AG_CEIL_H", mark), 10, what="AG_CEIL_H")
    assert float(mp.line_with("AG_CEIL_H", mark).split()[-1]) == pytest.approx(10.0)

    mark = mp.send("param set AG_MARGIN 2")          # the gateway's answer is its STATUSTEXT
    wait_until(lambda: mp.saw("altguard: AG_MARGIN = 2", mark), 10, what="the gateway's STATUSTEXT")

    mark = mp.send("arm throttle")                   # a command for 191 the gateway does not implement
    wait_until(lambda: mp.saw("COMPONENT_ARM_DISARM: UNSUPPORTED", mark), 10, what="the gateway's COMMAND_ACK")

    mark = mp.send("param set AG_CEIL_H 500")        # refused with a reason longer than one STATUSTEXT
    wait_until(lambda: mp.saw("AG_CEIL_H 500 rejected", mark), 10, what="the refusal reason")
    line = mp.line_with("AG_CEIL_H 500 rejected", mark)
    text = line[line.index("altguard: "):]
    assert len(text) > 50, "the reason fits one STATUSTEXT: this test needs a longer one"
    assert text.endswith("got 500"), f"not reassembled into one line: {line!r}"

    mark = mp.send("vehicle 1:1")
    wait_until(lambda: mp.saw("Set vehicle 1:1", mark), 10, what="the switch back to the autopilot")
    mark = mp.send("long DO_SET_HOME 1")             # for the autopilot: denied by the policy, in its name
    wait_until(lambda: mp.saw("DO_SET_HOME: DENIED", mark), 10, what="the COMMAND_ACK")
