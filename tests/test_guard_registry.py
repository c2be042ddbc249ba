"""The guard registry against the policy table: every guard's declared messages and commands have a guard
row naming it, every guard row has a guard declaring it, and the vehicle-parameter reader asks for the union
of what the guards declare (gateway.guards.registry)."""

from __future__ import annotations

import pytest

from gateway.guards import policy, registry
from gateway.guards.base import Guard
from gateway.guards.runner import GuardRunner
from gateway.mavlink import messages
from gateway.vehicle.profile import ARDUPILOT_PARAMS, PX4_PARAMS, vehicle_param_names
from gateway_guards_support import make_guards, make_state


@pytest.fixture
def guards() -> registry.GuardSet:
    return make_guards(make_state()).guards


def test_the_shipped_guards_agree_with_the_policy_table(guards) -> None:
    assert registry.check(guards.all, complete=True) == []


def test_no_guard_without_a_row_and_no_guarded_row_without_a_guard(guards) -> None:
    declared = {msgid for g in guards.all for msgid in g.msgids}
    guarded = {msgid for name, msgid in policy.DIALECT_MESSAGES.items()
               if (r := policy.MESSAGES.get(name)) is not None and r.policy is policy.Policy.GUARD
               and r.guard != policy.OWN and msgid not in policy.COMMAND_MSGIDS}
    assert declared == guarded
    commands = {c for g in guards.all for c in g.commands}
    assert commands == {n for n, r in policy.COMMANDS.items() if r.policy is policy.Policy.GUARD}
    for g in guards.all:
        for c in g.commands:
            assert policy.COMMANDS[c].guard == g.name
        for msgid in g.msgids:
            assert policy.message_rule(msgid).guard == g.name   # type: ignore[union-attr]


def test_a_guard_declaring_what_the_table_gives_another_is_refused(guards) -> None:
    class Impostor(Guard):
        name = "position"
        msgids = (policy.DIALECT_MESSAGES["SET_ATTITUDE_TARGET"],)
        commands = ("NAV_TAKEOFF",)

    problems = registry.check([Impostor()])
    assert len(problems) == 2 and all("position" in p for p in problems)
    runner: GuardRunner = make_guards(make_state()).runner
    with pytest.raises(ValueError, match="disagree with the policy table"):
        runner.install([Impostor()])


def test_a_guard_listed_twice_is_refused(guards) -> None:
    assert registry.check([guards.ftp, guards.ftp]) == ["guard 'ftp' twice"]


def test_the_vehicle_parameters_read_are_the_union_the_guards_declare(guards) -> None:
    union = guards.vehicle_params()
    assert union == {n for g in guards.all for n in g.vehicle_params}
    assert set(PX4_PARAMS) | set(ARDUPILOT_PARAMS) == union      # each described by its autopilot's table, all used
    assert vehicle_param_names(messages.MAV_AUTOPILOT_PX4, union) == tuple(PX4_PARAMS)
    assert vehicle_param_names(messages.MAV_AUTOPILOT_ARDUPILOTMEGA, {"MOT_THST_HOVER", "RTL_ALT"}) == (
        "MOT_THST_HOVER", "RTL_ALT")


def test_the_setpoint_guards_are_the_ones_that_hold_setpoints(guards) -> None:
    assert {g.name for g in guards.setpoint_guards} == {g.name for g in guards.all if g.holds_setpoints}
    runner: GuardRunner = make_guards(make_state()).runner
    with pytest.raises(ValueError, match="setpoint guards"):
        runner.install([guards.position], [])                  # a setpoint guard not given the held setpoint
