"""What a vehicle under external control executes on the vertical channel, and what each frame does to it.

An autopilot in PX4 OFFBOARD or ArduPilot GUIDED latches one setpoint and flies it until a newer one
arrives or its own loss timer fires. Autopilots (and versions of one autopilot) differ in what a frame that
says nothing vertical does to the latched vertical command. This module is the gateway's model of that,
per vehicle flavour, as `Effect`s on the vertical part of the latched setpoint:

* REPLACES: the frame carries the new vertical command (which fields are read: `thrust_fields`);
* KEEPS: the vertical command stays as it was, and the frame counts as a keep-alive for the loss timer;
* ZEROES: the vertical command becomes zero thrust;
* BRAKES: the vehicle stops vertically on its own (its position controller holds or brakes);
* DROPPED: the frame is ignored: the latched command runs on, and the loss timer is not refreshed.

A frame leaves the vertical part unspecified (`unspecified`) when some flavour the vehicle may be KEEPS or
DROPS it: the vehicle may then go on executing an older vertical command. The gateway is safe under every
reading by making such frames carry a judged vertical command (gateway.guards.attitude / position).

Flavours and where each reading comes from (source read, not copied):

* PX4 (v1.12 to main), `src/modules/mavlink/mavlink_receiver.cpp`, `handle_message_set_attitude_target`:
  a fresh `vehicle_attitude_setpoint_s` per frame. type_mask bit 32 (THRUST_BODY_SET) is checked first
  and takes all of `thrust_body[]` from the frame; else with bit 64 clear the scalar `thrust` fills it
  (`fill_thrust`, multicopter: `thrust_body[2] = -thrust`); else it stays zero: a thrust-ignored frame
  commands ZERO thrust (and is a keep-alive). Published only with the attitude used, else with the roll
  and pitch rates used; neither: nothing is published, no `offboard_control_mode`: DROPPED.
  `handle_message_set_position_target_local_ned` / `_global_int`: a fresh trajectory setpoint, NaN in
  every ignored field; `mc_pos_control` treats an axis with no position, velocity or acceleration as an
  invalid setpoint and runs its failsafe (velocity 0 on z): BRAKES. A frame with no position, velocity
  or acceleration at all (yaw only) leaves `offboard_control_mode` empty (not a keep-alive; what the
  commander then does with the last setpoint depends on the version): DROPPED. Loss timer COM_OF_LOSS_T.
* PX4 legacy (up to v1.9), same file: `_att_sp` / `_rates_sp` were members of MavlinkReceiver, updated
  "only if the message contained new data": a thrust-ignored frame KEEPS the last thrust (and refreshes
  `offboard_control_mode`). No thrust_body field. Position targets (v1.10 `FlightTaskOffboard`): z with no
  valid position/velocity/acceleration is locked where the vehicle is (BRAKES), but a frame that uses
  only the yaw leaves OFFBOARD in attitude control (ignore_attitude false, everything else ignored),
  flying the last attitude setpoint: KEEPS.
* ArduPilot (ArduCopter 4.x), `ArduCopter/GCS_Mavlink.cpp`, `handle_message_set_attitude_target`: a
  thrust-ignored frame is DROPPED (`break`), as is one with only some body rates ignored; the last angle
  target runs on until GUID_TIMEOUT (`mode_guided.cpp` `angle_control_run`: then level, zero climb rate).
  Only the scalar `thrust` is read: a climb-rate demand, or thrust with GUID_OPTIONS bit 3, decided per
  frame and stored with the target (`set_attitude_target_provides_thrust`, `guided_angle_state.use_thrust`).
  `handle_message_set_position_target_local_ned` / `_global_int`: a group is ignored if ANY of its bits is
  set (`pos_ignore = type_mask & POS_IGNORE`); position+velocity, velocity, acceleration or position
  targets REPLACE (each group has its z); nothing usable: `mode_guided.init(true)`, stop at the stopping
  point: BRAKES. Velocity/acceleration targets older than GUID_TIMEOUT become zero velocity.
* keep-last (any other autopilot or firmware, and the worst case of every ambiguity): whatever a frame
  leaves unspecified keeps its last value, for ever (no loss timer).

Thrust is normalised 0..1 (upward); type_mask bits are those of the MAVLink messages (set = ignored).
"""

from __future__ import annotations

import enum
import functools
from typing import Iterable

from gateway.mavlink import messages

# SET_ATTITUDE_TARGET type_mask (ATTITUDE_TARGET_TYPEMASK)
AT_ROLL_RATE, AT_PITCH_RATE, AT_YAW_RATE = 1, 2, 4
AT_RATES = AT_ROLL_RATE | AT_PITCH_RATE | AT_YAW_RATE
AT_THRUST_BODY, AT_THRUST_IGNORED, AT_ATTITUDE_IGNORED = 32, 64, 128
# SET_POSITION_TARGET_* type_mask (POSITION_TARGET_TYPEMASK)
PT_X, PT_Y, PT_Z = 1, 2, 4
PT_VX, PT_VY, PT_VZ = 8, 16, 32
PT_AX, PT_AY, PT_AZ = 64, 128, 256
PT_YAW = 1024
PT_POSITION, PT_VELOCITY, PT_ACCEL = PT_X | PT_Y | PT_Z, PT_VX | PT_VY | PT_VZ, PT_AX | PT_AY | PT_AZ
PT_VERTICAL = PT_Z | PT_VZ | PT_AZ

THRUST = "thrust"                # the scalar field
THRUST_BODY = "thrust_body"      # the extension's thrust_body[2] (body NED: upward thrust is -thrust_body[2])


class Flavour(enum.Enum):
    """A way of reading external setpoints (see the module docstring)."""

    PX4 = "px4"
    PX4_LEGACY = "px4_legacy"
    ARDUPILOT = "ardupilot"
    KEEP_LAST = "keep_last"

    __hash__ = object.__hash__       # members are singletons: hash by identity, in C (cache keys, per setpoint)


class Effect(enum.Enum):
    """What a frame does to the vertical part of the latched setpoint (see the module docstring)."""

    REPLACES = "replaces"
    KEEPS = "keeps"
    ZEROES = "zeroes"
    BRAKES = "brakes"
    DROPPED = "dropped"


_PX4_FLAVOURS = (Flavour.PX4, Flavour.PX4_LEGACY, Flavour.KEEP_LAST)
_ARDUPILOT_FLAVOURS = (Flavour.ARDUPILOT, Flavour.KEEP_LAST)
_ANY_FLAVOURS = tuple(Flavour)


def flavours_for(autopilot: int | None) -> tuple[Flavour, ...]:
    """The readings a vehicle with HEARTBEAT.autopilot `autopilot` may use (None: not known yet): PX4 of
    any version, ArduPilot, and always keep-last (other firmware, and the worst case of each). The same
    tuple objects every call (asked for every setpoint judged: no tuple made each time)."""
    if autopilot == messages.MAV_AUTOPILOT_PX4:
        return _PX4_FLAVOURS
    if autopilot == messages.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return _ARDUPILOT_FLAVOURS
    return _ANY_FLAVOURS


def attitude_effect(flavour: Flavour, type_mask: int) -> Effect:
    """What a SET_ATTITUDE_TARGET with `type_mask` does to the latched vertical command under `flavour`."""
    thrust_ignored = bool(type_mask & AT_THRUST_IGNORED)
    thrust_body = bool(type_mask & AT_THRUST_BODY)
    attitude_used = not type_mask & AT_ATTITUDE_IGNORED
    if flavour is Flavour.PX4:
        rates_used = not type_mask & (AT_ROLL_RATE | AT_PITCH_RATE)
        if not attitude_used and not rates_used:
            return Effect.DROPPED
        return Effect.ZEROES if thrust_ignored and not thrust_body else Effect.REPLACES
    if flavour is Flavour.ARDUPILOT:
        partial_rates = 0 < (type_mask & AT_RATES) < AT_RATES
        return Effect.DROPPED if thrust_ignored or partial_rates else Effect.REPLACES
    return Effect.KEEPS if thrust_ignored else Effect.REPLACES     # PX4 legacy, keep-last


def thrust_fields(flavour: Flavour, type_mask: int) -> frozenset[str]:
    """The thrust fields a REPLACES frame is read from under `flavour`: PX4 reads thrust_body with bit 32
    and the scalar without; PX4 legacy and ArduPilot only the scalar; keep-last may read either."""
    uses_body = bool(type_mask & AT_THRUST_BODY)
    if flavour is Flavour.PX4:
        return frozenset({THRUST_BODY if uses_body else THRUST})
    if flavour is Flavour.KEEP_LAST and uses_body:
        return frozenset({THRUST, THRUST_BODY})
    return frozenset({THRUST})


def position_effect(flavour: Flavour, type_mask: int) -> Effect:
    """What a SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT with `type_mask` does to the vertical part."""
    if flavour is Flavour.ARDUPILOT:
        groups_used = [not type_mask & g for g in (PT_POSITION, PT_VELOCITY, PT_ACCEL)]
        return Effect.REPLACES if any(groups_used) else Effect.BRAKES
    if (type_mask & PT_VERTICAL) != PT_VERTICAL:
        return Effect.REPLACES
    anything = (type_mask & (PT_POSITION | PT_VELOCITY | PT_ACCEL)) != (PT_POSITION | PT_VELOCITY | PT_ACCEL)
    if flavour is Flavour.PX4:
        return Effect.BRAKES if anything else Effect.DROPPED
    if flavour is Flavour.PX4_LEGACY:
        return Effect.BRAKES if anything or type_mask & PT_YAW else Effect.KEEPS
    return Effect.KEEPS


def unspecified(effects: Iterable[Effect]) -> bool:
    """Some reading leaves the latched vertical command running (KEEPS or DROPPED)."""
    return any(e in (Effect.KEEPS, Effect.DROPPED) for e in effects)


@functools.lru_cache(maxsize=1024)
def attitude_unspecified(flavours: tuple[Flavour, ...], type_mask: int) -> bool:
    """A SET_ATTITUDE_TARGET with `type_mask` may leave the vertical command as it was (cached: a pure
    function of a few flavour tuples and a mask, asked for every setpoint)."""
    return unspecified(attitude_effect(f, type_mask) for f in flavours)


@functools.lru_cache(maxsize=1024)
def position_unspecified(flavours: tuple[Flavour, ...], type_mask: int) -> bool:
    """A position target with `type_mask` may leave the vertical command as it was (cached)."""
    return unspecified(position_effect(f, type_mask) for f in flavours)


@functools.lru_cache(maxsize=1024)
def fields_read(flavours: tuple[Flavour, ...], type_mask: int) -> frozenset[str]:
    """Every thrust field some flavour that takes the frame (REPLACES) reads (cached)."""
    out: set[str] = set()
    for f in flavours:
        if attitude_effect(f, type_mask) is Effect.REPLACES:
            out |= thrust_fields(f, type_mask)
    return frozenset(out)
