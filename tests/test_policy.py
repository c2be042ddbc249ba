"""gateway.guards.policy: every message and MAV_CMD of the dialect is classified explicitly, once, with a
known guard and a short reason; the lookups fail closed; the table in docs/policy.md is the generated one."""

from __future__ import annotations

import os
from collections import Counter
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402  (after MAVLINK20)

from gateway.guards import policy  # noqa: E402
from gateway.guards.policy import COMMANDS, MESSAGES, OWN, Policy  # noqa: E402

REPO = Path(__file__).resolve().parents[1]

from altguard_tools import policy_table  # noqa: E402

# The dialect itself, read here independently of the module under test.
DIALECT_MESSAGES: dict[str, int] = {cls.msgname: msgid for msgid, cls in mavlink.mavlink_map.items()}
DIALECT_COMMANDS: dict[str, int] = {e.name.removeprefix("MAV_CMD_"): number
                                    for number, e in mavlink.enums["MAV_CMD"].items()
                                    if not e.name.endswith("_ENUM_END")}


def unlisted(dialect: dict[str, int], table: dict[str, policy.Rule]) -> list[str]:
    """Dialect names the table does not list, with their numbers, sorted."""
    return sorted(f"{name} ({number})" for name, number in dialect.items() if name not in table)


# ------------------------------------------------------------------------------------------ completeness

def test_every_dialect_message_is_listed():
    missing = unlisted(DIALECT_MESSAGES, MESSAGES)
    assert not missing, f"messages of the dialect not in policy.MESSAGES (classify them): {', '.join(missing)}"


def test_every_dialect_command_is_listed():
    missing = unlisted(DIALECT_COMMANDS, COMMANDS)
    assert not missing, f"MAV_CMDs of the dialect not in policy.COMMANDS (classify them): {', '.join(missing)}"


def test_unlisted_names_a_new_dialect_entry():
    """The completeness check names what the table lacks (as it would for a newer dialect)."""
    grown = dict(DIALECT_MESSAGES, NEW_CLIMB_MESSAGE=60123)
    assert unlisted(grown, MESSAGES) == ["NEW_CLIMB_MESSAGE (60123)"]


def test_no_stale_names():
    stale_messages = sorted(set(MESSAGES) - set(DIALECT_MESSAGES))
    stale_commands = sorted(set(COMMANDS) - set(DIALECT_COMMANDS))
    assert not stale_messages, f"policy.MESSAGES lists names the dialect does not have: {stale_messages}"
    assert not stale_commands, f"policy.COMMANDS lists names the dialect does not have: {stale_commands}"


def test_command_names_have_no_prefix_and_no_sentinel():
    assert not [n for n in COMMANDS if n.startswith("MAV_CMD_") or n.endswith("ENUM_END")]


@pytest.mark.parametrize("groups", [policy.MESSAGE_GROUPS, policy.COMMAND_GROUPS], ids=["messages", "commands"])
def test_no_name_listed_twice(groups):
    counts = Counter(name for _, names in groups for name in names)
    twice = sorted(name for name, n in counts.items() if n > 1)
    assert not twice, f"listed more than once: {twice}"


def test_expand_refuses_a_duplicate():
    rule = policy.Rule(Policy.PASS, "x")
    with pytest.raises(ValueError, match="HEARTBEAT listed twice"):
        policy._expand(((rule, ("HEARTBEAT",)), (rule, ("HEARTBEAT",))))


# ------------------------------------------------------------------------------------------ rules

def _guard_names() -> set[str]:
    """The names of the app's guards (gateway.guards.registry) and the own component's rows."""
    from gateway_guards_support import make_guards, make_state
    return {g.name for g in make_guards(make_state()).guards.all} | {OWN}


GUARD_NAMES = _guard_names()
ALL_RULES = sorted({*MESSAGES.values(), *COMMANDS.values()}, key=lambda r: (r.policy.value, r.guard, r.why))


@pytest.mark.parametrize("rule", ALL_RULES, ids=lambda r: f"{r.policy.value}:{r.why[:30]}")
def test_rule_is_well_formed(rule):
    if rule.policy is Policy.GUARD:
        assert rule.guard in GUARD_NAMES, f"guard {rule.guard!r} is not one of {GUARD_NAMES}"
    else:
        assert rule.guard == "", "only guard rules name a guard"
    assert rule.why.strip() == rule.why and rule.why, "why must be a non-empty sentence"
    assert len(rule.why) <= 60, f"why longer than 60 characters ({len(rule.why)}): {rule.why}"
    assert "|" not in rule.why and "\n" not in rule.why, "why must fit one Markdown table cell"


def test_command_rows_name_a_guard_that_judges_commands():
    """COMMAND_LONG / COMMAND_INT are dispatched by the runner to the guard of the MAV_CMD's row: command, mode
    or intervals (gateway.guards.registry checks that each declares its commands)."""
    assert {r.guard for r in COMMANDS.values() if r.policy is Policy.GUARD} == {"command", "mode", "intervals"}


def test_every_guard_name_is_used():
    used = {r.guard for r in ALL_RULES if r.policy is Policy.GUARD}
    assert used == set(GUARD_NAMES)


# ------------------------------------------------------------------------------------------ lookups

def test_message_rule_of_every_dialect_id():
    for name, msgid in DIALECT_MESSAGES.items():
        assert policy.message_rule(msgid) is MESSAGES[name], name


def test_message_rule_of_unknown_id_is_none():
    unknown = next(i for i in range(60000, 1 << 24) if i not in mavlink.mavlink_map)
    assert policy.message_rule(unknown) is None
    assert policy.message_rule((1 << 24) - 1) is None


def test_command_rule_of_every_dialect_command():
    for name, number in DIALECT_COMMANDS.items():
        assert policy.command_rule(number) is COMMANDS[name], name


def test_command_rule_of_unknown_number_is_deny():
    unknown = next(n for n in range(1, 65536) if n not in mavlink.enums["MAV_CMD"])
    for number in (unknown, 65535, 0):
        if number in mavlink.enums["MAV_CMD"]:
            continue
        rule = policy.command_rule(number)
        assert rule.policy is Policy.DENY and rule.why == "unknown command"
    assert policy.command_rule(mavlink.MAV_CMD_ENUM_END).policy is Policy.DENY


def test_message_ids_partition_the_dialect():
    sets = {p: policy.message_ids(p) for p in Policy}
    assert sum(len(s) for s in sets.values()) == len(DIALECT_MESSAGES)
    assert frozenset().union(*sets.values()) == frozenset(DIALECT_MESSAGES.values())
    for p, ids in sets.items():
        assert all(MESSAGES[mavlink.mavlink_map[i].msgname].policy is p for i in ids)
    assert DIALECT_MESSAGES["HEARTBEAT"] in sets[Policy.PASS]
    assert DIALECT_MESSAGES["SET_ATTITUDE_TARGET"] in sets[Policy.GUARD]


# ------------------------------------------------------------------------------------------ classification

GUARDED_MESSAGES = {
    "SET_ATTITUDE_TARGET": "attitude", "SET_POSITION_TARGET_LOCAL_NED": "position",
    "SET_POSITION_TARGET_GLOBAL_INT": "position", "COMMAND_LONG": "command", "COMMAND_INT": "command",
    "MISSION_COUNT": "mission", "MISSION_ITEM": "mission", "MISSION_ITEM_INT": "mission",
    "MISSION_SET_CURRENT": "mission", "MISSION_WRITE_PARTIAL_LIST": "mission", "MISSION_CLEAR_ALL": "mission",
    "MANUAL_CONTROL": "manual", "RC_CHANNELS_OVERRIDE": "manual", "SET_MODE": "mode",
    "PARAM_SET": "vehicle_param", "PARAM_EXT_SET": "vehicle_param", "PARAM_REQUEST_READ": "own",
    "PARAM_REQUEST_LIST": "own", "FILE_TRANSFER_PROTOCOL": "ftp", "REQUEST_DATA_STREAM": "intervals",
}


@pytest.mark.parametrize("name,guard", sorted(GUARDED_MESSAGES.items()))
def test_guarded_messages(name, guard):
    assert MESSAGES[name].policy is Policy.GUARD and MESSAGES[name].guard == guard


def test_only_the_listed_messages_are_guarded():
    assert {n for n, r in MESSAGES.items() if r.policy is Policy.GUARD} == set(GUARDED_MESSAGES)


@pytest.mark.parametrize("name", [
    "HIL_ACTUATOR_CONTROLS", "HIL_CONTROLS", "HIL_STATE", "HIL_STATE_QUATERNION", "HIL_SENSOR", "HIL_GPS",
    "HIL_OPTICAL_FLOW", "HIL_RC_INPUTS_RAW", "SIM_STATE", "VISION_POSITION_ESTIMATE", "VICON_POSITION_ESTIMATE",
    "ODOMETRY", "GPS_INPUT", "ATT_POS_MOCAP", "DISTANCE_SENSOR", "LANDING_TARGET", "VISION_SPEED_ESTIMATE",
    "GLOBAL_VISION_POSITION_ESTIMATE", "HIGHRES_IMU", "SCALED_PRESSURE", "SCALED_PRESSURE2", "SCALED_PRESSURE3",
    "SET_GPS_GLOBAL_ORIGIN", "SET_HOME_POSITION", "SETUP_SIGNING", "RALLY_POINT", "FENCE_POINT",
    "SET_MAG_OFFSETS", "FOLLOW_TARGET", "SERIAL_CONTROL", "TERRAIN_DATA", "CAN_FRAME",
])
def test_denied_messages(name):
    assert MESSAGES[name].policy is Policy.DENY


@pytest.mark.parametrize("name", [
    "HEARTBEAT", "COMMAND_ACK", "STATUSTEXT", "PING", "TIMESYNC", "RADIO_STATUS", "ACTUATOR_OUTPUT_STATUS",
    "LOG_REQUEST_DATA", "GIMBAL_MANAGER_SET_ATTITUDE", "GIMBAL_DEVICE_SET_ATTITUDE", "DIGICAM_CONTROL",
    "MOUNT_CONTROL", "LED_CONTROL", "REMOTE_LOG_BLOCK_STATUS", "OSD_PARAM_CONFIG", "GPS_RTCM_DATA",
])
def test_passed_messages(name):
    assert MESSAGES[name].policy is Policy.PASS


def test_actuator_control_target_is_denied_while_armed():
    assert MESSAGES["SET_ACTUATOR_CONTROL_TARGET"].policy is Policy.DENY_ARMED


@pytest.mark.parametrize("name,guard", [
    *((n, "command") for n in ("NAV_TAKEOFF", "NAV_WAYPOINT", "NAV_LOITER_UNLIM", "NAV_LOITER_TURNS",
                               "NAV_LOITER_TIME", "NAV_LOITER_TO_ALT", "NAV_SPLINE_WAYPOINT", "NAV_VTOL_TAKEOFF",
                               "NAV_CONTINUE_AND_CHANGE_ALT", "DO_REPOSITION", "DO_CHANGE_ALTITUDE", "DO_ORBIT",
                               "COMPONENT_ARM_DISARM")),
    *((n, "mode") for n in ("DO_SET_MODE", "NAV_RETURN_TO_LAUNCH", "MISSION_START", "DO_SET_MISSION_CURRENT",
                            "DO_PAUSE_CONTINUE")),
    ("SET_MESSAGE_INTERVAL", "intervals"),
])
def test_guarded_commands(name, guard):
    assert COMMANDS[name].policy is Policy.GUARD and COMMANDS[name].guard == guard


@pytest.mark.parametrize("name", [
    "DO_MOTOR_TEST", "DO_SET_ACTUATOR", "DO_SET_SERVO", "DO_REPEAT_SERVO", "DO_ENGINE_CONTROL",
    "PREFLIGHT_CALIBRATION", "PREFLIGHT_SET_SENSOR_OFFSETS", "PREFLIGHT_UAVCAN", "PREFLIGHT_STORAGE",
    "PREFLIGHT_REBOOT_SHUTDOWN",
])
def test_commands_denied_while_armed(name):
    assert COMMANDS[name].policy is Policy.DENY_ARMED


@pytest.mark.parametrize("name", [
    "DO_SET_HOME", "DO_JUMP", "DO_JUMP_TAG", "NAV_GUIDED_ENABLE", "DO_SET_PARAMETER", "DO_AUX_FUNCTION",
    "SCRIPTING", "DO_SEND_SCRIPT_MESSAGE", "NAV_SCRIPT_TIME", "NAV_ATTITUDE_TIME",
    "DO_FOLLOW", "DO_FOLLOW_REPOSITION", "DO_GUIDED_LIMITS", "DO_FENCE_ENABLE", "DO_CHANGE_SPEED",
    "DO_SET_STANDARD_MODE", "DO_VTOL_TRANSITION", "NAV_TAKEOFF_LOCAL", "NAV_VTOL_LAND", "DO_GO_AROUND",
    *(f"{kind}_{i}" for kind in ("USER", "WAYPOINT_USER", "SPATIAL_USER") for i in range(1, 6)),
])
def test_denied_commands(name):
    assert COMMANDS[name].policy is Policy.DENY


@pytest.mark.parametrize("name", [
    "DO_FLIGHTTERMINATION", "NAV_LAND", "REQUEST_MESSAGE", "DO_WINCH", "DO_GRIPPER", "DO_SET_CAM_TRIGG_DIST",
    "DO_SET_RELAY", "DO_SET_ROI", "DO_SET_ROI_LOCATION", "DO_SET_ROI_NONE", "DO_SET_ROI_SYSID",
    "DO_SET_ROI_WPNEXT_OFFSET", "DO_GIMBAL_MANAGER_PITCHYAW", "IMAGE_START_CAPTURE", "LOGGING_START",
])
def test_passed_commands(name):
    assert COMMANDS[name].policy is Policy.PASS


# -------------------------------------------------------------------------------------- docs/policy.md

def test_markdown_table_lists_every_name_once():
    table = policy.markdown_table()
    messages, commands = table.split("\nCommands ", 1)
    for section, names in ((messages, MESSAGES), (commands, COMMANDS)):
        for name in names:
            assert section.count(f"`{name}`") == 1, name
    assert table.endswith("\n") and "| policy | why | names |" in table


def test_docs_section_is_the_generated_table():
    doc = (REPO / policy_table.DOC).read_text(encoding="utf-8")
    assert doc.count(policy_table.SECTION.start) == 1 and doc.count(policy_table.SECTION.end) == 1
    assert "## The policy table" in doc
    assert policy_table.SECTION.between_markers(doc) == policy.markdown_table(), \
        f"{policy_table.DOC} policy table is stale: python tools/policy_table.py --write {policy_table.DOC}"
    assert policy_table.main(["--check", str(REPO / policy_table.DOC)]) == 0


def test_tool_rewrites_only_between_the_markers():
    text = f"before\n{policy_table.SECTION.start}\nold table\n{policy_table.SECTION.end}\nafter\n"
    new = policy_table.SECTION.replaced(text, "| t |\n")
    assert new == f"before\n{policy_table.SECTION.start}\n| t |\n{policy_table.SECTION.end}\nafter\n"
    assert policy_table.SECTION.between_markers(new) == "| t |\n"
    assert policy_table.SECTION.replaced(new, "| t |\n") == new
