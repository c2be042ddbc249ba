"""The guard set: one `build_guards(context)` for the app and the tests, checked against the policy table.

Every guard declares on its class what it judges (`gateway.guards.base.Guard`): `msgids`, `commands`
(MAV_CMD names) and the `vehicle_params` it reads. `check` holds those declarations against the policy
table (`gateway.guards.policy`): a declared message or command must have a `guard` row naming that guard,
and (`complete=True`, the shipped set) every `guard` row must have its guard, except the rows the runner
and the own component answer themselves (`policy.OWN`, and COMMAND_LONG / COMMAND_INT, which the runner
decodes and dispatches by their MAV_CMD row). The runner checks the set it installs the same way.

To add a guard: write its module (a `Guard` subclass with its declarations), add it here, move its
messages or commands to a `guard` row naming it in the policy table, and write its test.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

from gateway.guards import policy
from gateway.guards.attitude import ThrustGuard
from gateway.guards.base import Guard, SetpointGuard
from gateway.guards.commands import CommandGuard
from gateway.guards.context import GuardContext
from gateway.guards.ftp import FtpGuard
from gateway.guards.intervals import IntervalGuard
from gateway.guards.manual import ManualGuard
from gateway.guards.mission import MissionGuard
from gateway.guards.mode import ModeGuard
from gateway.guards.position import PositionGuard
from gateway.guards.vehicle_params import VehicleParamGuard


@dataclass(frozen=True, slots=True)
class GuardSet:
    """The guards the runner installs (`all`), by name for the app and the tests."""

    thrust: ThrustGuard
    position: PositionGuard
    commands: CommandGuard
    mission: MissionGuard
    mode: ModeGuard
    vehicle_param: VehicleParamGuard
    manual: ManualGuard
    intervals: IntervalGuard
    ftp: FtpGuard

    @property
    def all(self) -> tuple[Guard, ...]:
        return (self.thrust, self.position, self.commands, self.mission, self.mode, self.vehicle_param,
                self.manual, self.intervals, self.ftp)

    @property
    def setpoint_guards(self) -> tuple[SetpointGuard, ...]:
        """The guards whose verdicts say what the vehicle executes (the held setpoint's)."""
        return (self.thrust, self.position)

    def vehicle_params(self) -> frozenset[str]:
        """The union of the vehicle parameters the guards read (what the vehicle-parameter reader asks for)."""
        return vehicle_params(self.all)


def build_guards(ctx: GuardContext) -> GuardSet:
    """Every guard of the gateway on one context (filter, vehicle state and model, live settings)."""
    mission = MissionGuard(ctx)
    return GuardSet(thrust=ThrustGuard(ctx), position=PositionGuard(ctx), commands=CommandGuard(ctx),
                    mission=mission, mode=ModeGuard(ctx, mission), vehicle_param=VehicleParamGuard(ctx),
                    manual=ManualGuard(ctx), intervals=IntervalGuard(ctx), ftp=FtpGuard())


def vehicle_params(guards: Iterable[Guard]) -> frozenset[str]:
    return frozenset(name for g in guards for name in g.vehicle_params)


def check(guards: Iterable[Guard], complete: bool = False) -> list[str]:
    """What in the guards' declarations disagrees with the policy table (empty: nothing). complete: every
    `guard` row must also have its guard among `guards`."""
    problems: list[str] = []
    names: set[str] = set()
    declared_msgids: set[int] = set()
    declared_commands: set[str] = set()
    for g in guards:
        if g.name in names:
            problems.append(f"guard {g.name!r} twice")
        names.add(g.name)
        for msgid in g.msgids:
            rule = policy.message_rule(msgid)
            if rule is None or rule.policy is not policy.Policy.GUARD or rule.guard != g.name:
                problems.append(f"{g.name}: message {msgid} has no guard row naming it")
            declared_msgids.add(msgid)
        for command in g.commands:
            crule = policy.COMMANDS.get(command)
            if crule is None or crule.policy is not policy.Policy.GUARD or crule.guard != g.name:
                problems.append(f"{g.name}: command {command} has no guard row naming it")
            declared_commands.add(command)
    if complete:
        for name, msgid in policy.DIALECT_MESSAGES.items():
            rule = policy.message_rule(msgid)
            if (rule is not None and rule.policy is policy.Policy.GUARD and rule.guard != policy.OWN
                    and msgid not in policy.COMMAND_MSGIDS and msgid not in declared_msgids):
                problems.append(f"message {name}: guard row {rule.guard!r} without a guard declaring it")
        for command, crule in policy.COMMANDS.items():
            if crule.policy is policy.Policy.GUARD and command not in declared_commands:
                problems.append(f"command {command}: guard row {crule.guard!r} without a guard declaring it")
    return problems
