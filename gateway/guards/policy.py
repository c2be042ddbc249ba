"""The policy table: what every MAVLink message (and every MAV_CMD) toward the vehicle is allowed to do.

The gateway fails closed. Every frame a GCS sends toward the vehicle is classified by message name, and
every COMMAND_LONG / COMMAND_INT by its MAV_CMD, into one of four policies:

* `pass`: cannot move the vehicle vertically; forwarded as the bytes that arrived.
* `guard`: can move the vehicle vertically and is judged by the guard named in `Rule.guard` (a guard of
  `gateway.guards.registry`, which declares the message or command: checked both ways by
  tests/test_guard_registry.py; `own`: the gateway's own component answers it), which passes, rewrites
  (clamps) or refuses it.
* `deny`: can move the vehicle vertically (or lie to it about its height) and no guard judges it:
  dropped, counted, and answered (COMMAND_ACK DENIED for commands, a STATUSTEXT with `Rule.why`).
* `deny_armed`: drives motors or actuators directly, or is maintenance that must not run in flight:
  denied while the vehicle is armed (or always, config `actuators: deny`), forwarded while disarmed.

The rule of thumb: where it is in doubt whether a message can make the vehicle climb (directly, through
its estimator, through a failsafe that climbs, through a script), it is not `pass`.

Every message of the dialect (`pymavlink.dialects.v20.ardupilotmega`: common + ardupilotmega, the
dialect `gateway.mavlink.frames` checks CRCs against) and every MAV_CMD entry is listed by name, explicitly:
there is no "everything else passes". A dialect that gains a message or a command fails
tests/test_policy.py with its name; at run time a message or command the table does not list is denied
("not in the policy table"). Message ids the dialect does not know at all get no rule (`message_rule`
returns None) and the runner applies `unknown_messages: drop | pass`; MAV_CMD numbers it does not know
are denied ("unknown command").

The tables are written as groups: one `Rule` (policy, a short why, the guard) and the tuple of names it
covers. A `why` is at most 60 characters: it is shown in the deny STATUSTEXT and in the table of
docs/policy.md (`python tools/policy_table.py --write docs/policy.md` regenerates it).

To judge a message (or command) that is denied today: write the guard module (its `msgids` or `commands`
declare it) and add it to `gateway.guards.registry`, move the name to a `guard` group here naming the
guard, and add a test for the guard; then regenerate the table in docs/policy.md (tests/test_policy.py
checks that it is current).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from enum import Enum

from gateway.mavlink.frames import MESSAGES as _FRAME_MESSAGES

os.environ.setdefault("MAVLINK20", "1")

# The same dialect module `gateway.mavlink.frames` loads (already imported by it): MAV_CMD numbers.
from pymavlink.dialects.v20 import ardupilotmega as _dialect  # noqa: E402  (after MAVLINK20)


class Policy(str, Enum):
    PASS = "pass"              # cannot move the vehicle vertically: forwarded as it arrived
    GUARD = "guard"            # judged by the guard module named in Rule.guard
    DENY = "deny"              # can move the vehicle vertically and is not judged: dropped, counted, answered
    DENY_ARMED = "deny_armed"  # denied while the vehicle is armed (configurable), passes while disarmed


@dataclass(frozen=True, slots=True)
class Rule:
    policy: Policy
    why: str                   # one short sentence shown in docs/policy.md and in the deny STATUSTEXT
    guard: str = ""            # for GUARD: the name of the guard that declares it (gateway.guards.registry)


OWN = "own"                    # Rule.guard of the rows the gateway's own component answers (gateway.app)

#: Policies in the order the table in docs/policy.md lists them.
POLICY_ORDER = (Policy.GUARD, Policy.DENY, Policy.DENY_ARMED, Policy.PASS)

NOT_LISTED = Rule(Policy.DENY, "not in the policy table")
UNKNOWN_COMMAND = Rule(Policy.DENY, "unknown command")

G, D, DA, P = Policy.GUARD, Policy.DENY, Policy.DENY_ARMED, Policy.PASS

# --------------------------------------------------------------------------------------------- messages

# Denied readings and estimates that a local sensor bridge legitimately sends (a motion-capture bridge, a VIO
# node, a rangefinder or battery driver): the only rows `gateway.trusted_sources` may open, for one source
# (gateway.guards.trusted). Never setpoints, commands, side doors, keys, home, terrain or simulation input.
EXTERNAL_STATE = Rule(D, "external position/velocity: can fake the height")
SENSOR_READING = Rule(D, "range/baro/IMU reading: can fake the height")
OPTICAL_FLOW = Rule(D, "optical flow: carries range, feeds terrain height")
AIRSPEED_READING = Rule(D, "airspeed reading: TECS trades speed for height")
LANDING_TARGET = Rule(D, "landing target: drives precision landing and search")
OBSTACLES_3D = Rule(D, "3D obstacles: avoidance may move it vertically")
TRAFFIC_REPORT = Rule(D, "traffic report: avoidance may climb or return")
BATTERY_REPORT = Rule(D, "battery report: a false low battery triggers RTL")
TRUSTABLE_RULES = (EXTERNAL_STATE, SENSOR_READING, OPTICAL_FLOW, AIRSPEED_READING, LANDING_TARGET, OBSTACLES_3D,
                   TRAFFIC_REPORT, BATTERY_REPORT)


MESSAGE_GROUPS: tuple[tuple[Rule, tuple[str, ...]], ...] = (
    # ---- guard
    (Rule(G, "thrust/attitude setpoint: HOCBF altitude filter", "attitude"), (
        "SET_ATTITUDE_TARGET",)),
    (Rule(G, "position/velocity setpoint: kept inside the band", "position"), (
        "SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT")),
    (Rule(G, "command: judged by its MAV_CMD row below", "command"), (
        "COMMAND_LONG", "COMMAND_INT")),
    (Rule(G, "mission/fence/rally upload: altitudes judged", "mission"), (
        "MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_SET_CURRENT",
        "MISSION_WRITE_PARTIAL_LIST", "MISSION_CLEAR_ALL")),
    (Rule(G, "sticks / RC override: throttle judged", "manual"), (
        "MANUAL_CONTROL", "RC_CHANNELS_OVERRIDE")),
    (Rule(G, "mode change: judged by where the vehicle will fly", "mode"), (
        "SET_MODE",)),
    (Rule(G, "parameter set: altitude parameters judged", "vehicle_param"), (
        "PARAM_SET", "PARAM_EXT_SET")),
    (Rule(G, "parameter read: the gateway answers its own", "own"), (
        "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST")),
    (Rule(G, "file transfer: reads pass, writes are denied", "ftp"), (
        "FILE_TRANSFER_PROTOCOL",)),
    (Rule(G, "stream rates: the state streams the gateway needs", "intervals"), (
        "REQUEST_DATA_STREAM",)),

    # ---- deny: fake state
    (Rule(D, "simulation input: fakes the state or drives outputs"), (
        "HIL_ACTUATOR_CONTROLS", "HIL_CONTROLS", "HIL_GPS", "HIL_OPTICAL_FLOW", "HIL_RC_INPUTS_RAW",
        "HIL_SENSOR", "HIL_STATE", "HIL_STATE_QUATERNION", "SIM_STATE", "SIMSTATE")),
    (EXTERNAL_STATE, (
        "ATT_POS_MOCAP", "GLOBAL_POSITION_SENSOR", "GLOBAL_VISION_POSITION_ESTIMATE", "GPS_INPUT",
        "ODOMETRY", "VICON_POSITION_ESTIMATE", "VISION_POSITION_DELTA", "VISION_POSITION_ESTIMATE",
        "VISION_SPEED_ESTIMATE")),
    (SENSOR_READING, (
        "DISTANCE_SENSOR", "HIGHRES_IMU", "RANGEFINDER", "RAW_IMU", "RAW_PRESSURE", "SCALED_IMU",
        "SCALED_IMU2", "SCALED_IMU3", "SCALED_PRESSURE", "SCALED_PRESSURE2", "SCALED_PRESSURE3")),
    (OPTICAL_FLOW, (
        "OPTICAL_FLOW", "OPTICAL_FLOW_RAD")),
    (AIRSPEED_READING, (
        "AIRSPEED",)),
    (Rule(D, "compass offsets: corrupt the estimator"), (
        "SET_MAG_OFFSETS",)),
    (Rule(D, "moves home/origin: changes what height means"), (
        "SET_GPS_GLOBAL_ORIGIN", "SET_HOME_POSITION")),
    (Rule(D, "terrain heights: terrain following climbs with them"), (
        "TERRAIN_DATA",)),
    (LANDING_TARGET, (
        "LANDING_TARGET",)),
    (OBSTACLES_3D, (
        "OBSTACLE_DISTANCE_3D",)),
    (TRAFFIC_REPORT, (
        "ADSB_VEHICLE", "COLLISION", "UTM_GLOBAL_POSITION")),
    (Rule(D, "target position: Follow mode flies to its height"), (
        "FOLLOW_TARGET", "GLOBAL_POSITION_INT")),
    (BATTERY_REPORT, (
        "BATTERY_STATUS", "BATTERY2", "SMART_BATTERY_INFO")),
    # ---- deny: commands no guard judges
    (Rule(D, "operator thrust setpoint: no guard judges it"), (
        "MANUAL_SETPOINT",)),
    (Rule(D, "raw RC input: no guard judges it"), (
        "CUBEPILOT_RAW_RC",)),
    (Rule(D, "avoidance trajectory: 3D setpoints, not judged"), (
        "TRAJECTORY_REPRESENTATION_BEZIER", "TRAJECTORY_REPRESENTATION_WAYPOINTS")),
    (Rule(D, "sets the allowed volume: not judged"), (
        "SAFETY_SET_ALLOWED_AREA",)),
    (Rule(D, "legacy fence upload, use the mission protocol"), (
        "FENCE_POINT",)),
    (Rule(D, "legacy rally upload, use the mission protocol"), (
        "RALLY_POINT",)),
    (Rule(D, "binds RC to a parameter: bypasses the param guard"), (
        "PARAM_MAP_RC",)),
    # ---- deny: side doors
    (Rule(D, "serial passthrough/shell: bypasses every guard"), (
        "SERIAL_CONTROL",)),
    (Rule(D, "sensor register write: can fake the height"), (
        "DEVICE_OP_WRITE",)),
    (Rule(D, "raw CAN frames: can command ESCs"), (
        "CAN_FRAME", "CANFD_FRAME")),
    (Rule(D, "free-form data: an onboard script may act on it"), (
        "DATA16", "DATA32", "DATA64", "DATA96", "DEBUG", "DEBUG_FLOAT_ARRAY", "DEBUG_VECT", "MEMORY_VECT",
        "NAMED_VALUE_FLOAT", "NAMED_VALUE_INT", "NAMED_VALUE_STRING", "TUNNEL", "V2_EXTENSION")),
    (Rule(D, "firmware update data: replaces the vehicle's code"), (
        "CUBEPILOT_FIRMWARE_UPDATE_START", "ENCAPSULATED_DATA")),
    (Rule(D, "signing and keys: never forwarded, from any link"), (
        "SETUP_SIGNING", "SECURE_COMMAND")),

    # ---- deny while armed
    (Rule(DA, "direct actuator control: bypasses the thrust guard"), (
        "SET_ACTUATOR_CONTROL_TARGET", "ACTUATOR_CONTROL_TARGET")),
    (Rule(DA, "sensor bus read: can disturb sensors in flight"), (
        "DEVICE_OP_READ",)),

    # ---- pass
    (Rule(P, "link upkeep, acks and requests: move nothing"), (
        "AIRLINK_AUTH", "AIRLINK_AUTH_RESPONSE", "AUTH_KEY", "AUTOPILOT_VERSION_REQUEST",
        "CHANGE_OPERATOR_CONTROL", "CHANGE_OPERATOR_CONTROL_ACK", "COMMAND_ACK", "DATA_STREAM", "HEARTBEAT",
        "HERELINK_TELEM", "ICAROUS_HEARTBEAT", "ISBD_LINK_STATUS", "MESSAGE_INTERVAL", "ONBOARD_COMPUTER_STATUS",
        "PING", "RADIO", "RADIO_STATUS", "RESOURCE_REQUEST", "STATUSTEXT", "SYSTEM_TIME", "TIMESYNC",
        "WIFI_CONFIG_AP")),
    (Rule(P, "reads, requests and replies: change nothing"), (
        "CUBEPILOT_FIRMWARE_UPDATE_RESP", "DEVICE_OP_READ_REPLY", "DEVICE_OP_WRITE_REPLY", "FENCE_FETCH_POINT",
        "MISSION_ACK", "MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_REQUEST_LIST",
        "MISSION_REQUEST_PARTIAL_LIST", "OSD_PARAM_CONFIG_REPLY", "OSD_PARAM_SHOW_CONFIG",
        "OSD_PARAM_SHOW_CONFIG_REPLY", "PARAM_ERROR", "PARAM_EXT_ACK", "PARAM_EXT_REQUEST_LIST",
        "PARAM_EXT_REQUEST_READ", "PARAM_EXT_VALUE", "PARAM_VALUE", "RALLY_FETCH_POINT",
        "SECURE_COMMAND_REPLY", "TERRAIN_CHECK", "TERRAIN_REQUEST", "UAVIONIX_ADSB_GET")),
    (Rule(P, "log download and erase: move nothing"), (
        "LOG_DATA", "LOG_ENTRY", "LOG_ERASE", "LOG_REQUEST_DATA", "LOG_REQUEST_END", "LOG_REQUEST_LIST",
        "LOGGING_ACK", "LOGGING_DATA", "LOGGING_DATA_ACKED", "REMOTE_LOG_BLOCK_STATUS",
        "REMOTE_LOG_DATA_BLOCK")),
    (Rule(P, "camera, gimbal, mount: cannot move it vertically"), (
        "AUTOPILOT_STATE_FOR_GIMBAL_DEVICE", "CAMERA_CAPTURE_STATUS", "CAMERA_FEEDBACK", "CAMERA_FOV_STATUS",
        "CAMERA_IMAGE_CAPTURED", "CAMERA_INFORMATION", "CAMERA_SETTINGS", "CAMERA_STATUS",
        "CAMERA_THERMAL_RANGE", "CAMERA_TRACKING_GEO_STATUS", "CAMERA_TRACKING_IMAGE_STATUS", "CAMERA_TRIGGER",
        "DATA_TRANSMISSION_HANDSHAKE", "DIGICAM_CONFIGURE", "DIGICAM_CONTROL", "GIMBAL_CONTROL",
        "GIMBAL_DEVICE_ATTITUDE_STATUS", "GIMBAL_DEVICE_INFORMATION", "GIMBAL_DEVICE_SET_ATTITUDE",
        "GIMBAL_MANAGER_INFORMATION", "GIMBAL_MANAGER_SET_ATTITUDE", "GIMBAL_MANAGER_SET_MANUAL_CONTROL",
        "GIMBAL_MANAGER_SET_PITCHYAW", "GIMBAL_MANAGER_STATUS", "GIMBAL_REPORT", "GIMBAL_TORQUE_CMD_REPORT",
        "GOPRO_GET_REQUEST", "GOPRO_GET_RESPONSE", "GOPRO_HEARTBEAT", "GOPRO_SET_REQUEST", "GOPRO_SET_RESPONSE",
        "HERELINK_VIDEO_STREAM_INFORMATION", "MOUNT_CONFIGURE", "MOUNT_CONTROL", "MOUNT_ORIENTATION",
        "MOUNT_STATUS", "STORAGE_INFORMATION", "VIDEO_STREAM_INFORMATION", "VIDEO_STREAM_STATUS")),
    (Rule(P, "lights, tunes, remote ID, transponder: no flight effect"), (
        "BUTTON_CHANGE", "LED_CONTROL", "OPEN_DRONE_ID_ARM_STATUS", "OPEN_DRONE_ID_AUTHENTICATION",
        "OPEN_DRONE_ID_BASIC_ID", "OPEN_DRONE_ID_LOCATION", "OPEN_DRONE_ID_MESSAGE_PACK",
        "OPEN_DRONE_ID_OPERATOR_ID", "OPEN_DRONE_ID_SELF_ID", "OPEN_DRONE_ID_SYSTEM",
        "OPEN_DRONE_ID_SYSTEM_UPDATE", "PLAY_TUNE", "UAVIONIX_ADSB_OUT_CFG", "UAVIONIX_ADSB_OUT_CFG_FLIGHTID",
        "UAVIONIX_ADSB_OUT_CFG_REGISTRATION", "UAVIONIX_ADSB_OUT_CONTROL", "UAVIONIX_ADSB_OUT_DYNAMIC",
        "UAVIONIX_ADSB_OUT_STATUS", "UAVIONIX_ADSB_TRANSCEIVER_HEALTH_REPORT")),
    (Rule(P, "OSD menu slot: a param edit needs the pilot's sticks"), (
        "OSD_PARAM_CONFIG",)),
    (Rule(P, "RTK corrections: needed in the field (accepted risk)"), (
        "GPS_INJECT_DATA", "GPS_RTCM_DATA")),
    (Rule(P, "horizontal obstacle ranges: avoidance only slows"), (
        "OBSTACLE_DISTANCE",)),
    (Rule(P, "CAN forward filter: frames toward the bus are denied"), (
        "CAN_FILTER_MODIFY",)),
    (Rule(P, "telemetry: autopilots do not act on it"), (
        "ACTUATOR_OUTPUT_STATUS", "ADAP_TUNING", "AHRS", "AHRS2", "AHRS3", "AIRSPEED_AUTOCAL", "AIS_VESSEL",
        "ALTITUDE", "AOA_SSA", "AP_ADC", "ATTITUDE", "ATTITUDE_QUATERNION", "ATTITUDE_QUATERNION_COV",
        "ATTITUDE_TARGET", "AUTOPILOT_VERSION", "COMPASSMOT_STATUS", "CONTROL_SYSTEM_STATE", "DEEPSTALL",
        "EFI_STATUS", "EKF_STATUS_REPORT", "ESC_TELEMETRY_1_TO_4", "ESC_TELEMETRY_5_TO_8",
        "ESC_TELEMETRY_9_TO_12", "ESC_TELEMETRY_13_TO_16", "ESC_TELEMETRY_17_TO_20", "ESC_TELEMETRY_21_TO_24",
        "ESC_TELEMETRY_25_TO_28", "ESC_TELEMETRY_29_TO_32", "ESTIMATOR_STATUS", "EXTENDED_SYS_STATE",
        "FENCE_STATUS", "FLIGHT_INFORMATION", "GENERATOR_STATUS", "GLOBAL_POSITION_INT_COV", "GPS2_RAW",
        "GPS2_RTK", "GPS_GLOBAL_ORIGIN", "GPS_RAW_INT", "GPS_RTK", "GPS_STATUS", "HIGH_LATENCY",
        "HIGH_LATENCY2", "HOME_POSITION", "HWSTATUS", "HYGROMETER_SENSOR", "ICAROUS_KINEMATIC_BANDS",
        "LIMITS_STATUS", "LOCAL_POSITION_NED", "LOCAL_POSITION_NED_COV", "LOCAL_POSITION_NED_SYSTEM_GLOBAL_OFFSET",
        "LOWEHEISER_GOV_EFI", "MAG_CAL_PROGRESS", "MAG_CAL_REPORT", "MCU_STATUS", "MEMINFO", "MISSION_CURRENT",
        "MISSION_ITEM_REACHED", "NAV_CONTROLLER_OUTPUT", "ORBIT_EXECUTION_STATUS", "PID_TUNING",
        "POSITION_TARGET_GLOBAL_INT", "POSITION_TARGET_LOCAL_NED", "POWER_STATUS", "RAW_RPM", "RC_CHANNELS",
        "RC_CHANNELS_RAW", "RC_CHANNELS_SCALED", "RELAY_STATUS", "RPM", "SAFETY_ALLOWED_AREA", "SENSOR_OFFSETS",
        "SERVO_OUTPUT_RAW", "SYS_STATUS", "TERRAIN_REPORT", "UAVCAN_NODE_INFO", "UAVCAN_NODE_STATUS", "VFR_HUD",
        "VIBRATION", "WATER_DEPTH", "WHEEL_DISTANCE", "WIND", "WIND_COV", "WINCH_STATUS")),
)

# --------------------------------------------------------------------------------------------- commands

COMMAND_GROUPS: tuple[tuple[Rule, tuple[str, ...]], ...] = (
    # ---- guard
    (Rule(G, "takeoff height: clamped or refused", "command"), (
        "NAV_TAKEOFF", "NAV_VTOL_TAKEOFF")),
    (Rule(G, "target altitude: clamped or refused", "command"), (
        "NAV_WAYPOINT", "NAV_LOITER_UNLIM", "NAV_LOITER_TURNS", "NAV_LOITER_TIME", "NAV_LOITER_TO_ALT",
        "NAV_SPLINE_WAYPOINT", "NAV_CONTINUE_AND_CHANGE_ALT", "DO_ORBIT", "DO_REPOSITION", "DO_CHANGE_ALTITUDE",
        "GUIDED_CHANGE_ALTITUDE")),
    (Rule(G, "arming: forced variants refused while armed", "command"), (
        "COMPONENT_ARM_DISARM",)),
    (Rule(G, "mode or mission start: judged by where it will fly", "mode"), (
        "DO_SET_MODE", "NAV_RETURN_TO_LAUNCH", "MISSION_START", "DO_SET_MISSION_CURRENT", "DO_PAUSE_CONTINUE",
        "DO_LAND_START", "DO_RETURN_PATH_START")),
    (Rule(G, "stream rates: the state streams the gateway needs", "intervals"), (
        "SET_MESSAGE_INTERVAL",)),

    # ---- deny
    (Rule(D, "carries an altitude the command guard does not judge"), (
        "CONDITION_CHANGE_ALT", "DO_FIGURE_EIGHT", "NAV_ARC_WAYPOINT",
        "NAV_PATHPLANNING", "NAV_PAYLOAD_PLACE", "OVERRIDE_GOTO", "PAYLOAD_CONTROL_DEPLOY",
        "PAYLOAD_PREPARE_DEPLOY", "DO_RALLY_LAND")),
    (Rule(D, "speed change: climb speed (types 2, 3) not judged"), (
        "DO_CHANGE_SPEED",)),
    (Rule(D, "standard mode: target mode not judged yet"), (
        "DO_SET_STANDARD_MODE",)),
    (Rule(D, "VTOL transition: not judged"), (
        "DO_VTOL_TRANSITION",)),
    (Rule(D, "go-around climbs to its altitude: not judged"), (
        "DO_GO_AROUND",)),
    (Rule(D, "VTOL landing approach altitude: not judged"), (
        "NAV_VTOL_LAND",)),
    (Rule(D, "local-frame land/takeoff: z not judged"), (
        "NAV_LAND_LOCAL", "NAV_TAKEOFF_LOCAL")),
    (Rule(D, "follow: flies to the target's altitude"), (
        "DO_FOLLOW", "DO_FOLLOW_REPOSITION", "NAV_FOLLOW")),
    (Rule(D, "attitude and climb rate for a time: not judged"), (
        "NAV_ATTITUDE_TIME",)),
    (Rule(D, "hands control to another controller"), (
        "NAV_GUIDED_ENABLE", "DO_GUIDED_MASTER")),
    (Rule(D, "guided altitude limits: not judged"), (
        "DO_GUIDED_LIMITS",)),
    (Rule(D, "guided submode: unused by PX4/ArduPilot, not judged"), (
        "SET_GUIDED_SUBMODE_STANDARD", "SET_GUIDED_SUBMODE_CIRCLE")),
    (Rule(D, "Solo button: takes off or changes mode"), (
        "SOLO_BTN_FLY_CLICK", "SOLO_BTN_FLY_HOLD", "SOLO_BTN_PAUSE_CLICK")),
    (Rule(D, "RC aux function: can switch modes or features"), (
        "DO_AUX_FUNCTION",)),
    (Rule(D, "scripting: a script may fly the vehicle"), (
        "SCRIPTING", "DO_SEND_SCRIPT_MESSAGE", "NAV_SCRIPT_TIME")),
    (Rule(D, "parameter set the param guard cannot see"), (
        "DO_SET_PARAMETER",)),
    (Rule(D, "moves home: changes what height above home means"), (
        "DO_SET_HOME",)),
    (Rule(D, "fence on/off: disabling removes the vehicle's backstop"), (
        "DO_FENCE_ENABLE",)),
    (Rule(D, "EKF source switch: can change the height source"), (
        "SET_EKF_SOURCE_SET",)),
    (Rule(D, "height above ground: feeds height control"), (
        "SET_HAGL",)),
    (Rule(D, "external position reset: feeds the estimator"), (
        "EXTERNAL_POSITION_ESTIMATE",)),
    (Rule(D, "failure injection: not on a live link"), (
        "INJECT_FAILURE",)),
    (Rule(D, "autotune: twitches the vehicle, height can change"), (
        "DO_AUTOTUNE_ENABLE",)),
    (Rule(D, "inverted flight: height control not judged"), (
        "DO_INVERTED_FLIGHT",)),
    (Rule(D, "jump: only meaningful inside a mission"), (
        "DO_JUMP", "DO_JUMP_TAG")),
    (Rule(D, "mission-flow item: only meaningful in a mission"), (
        "CONDITION_DELAY", "CONDITION_DISTANCE", "CONDITION_GATE", "JUMP_TAG", "NAV_ALTITUDE_WAIT",
        "NAV_DELAY")),
    (Rule(D, "fence/rally item: upload with the mission protocol"), (
        "NAV_FENCE_RETURN_POINT", "NAV_FENCE_POLYGON_VERTEX_INCLUSION", "NAV_FENCE_POLYGON_VERTEX_EXCLUSION",
        "NAV_FENCE_CIRCLE_INCLUSION", "NAV_FENCE_CIRCLE_EXCLUSION", "NAV_RALLY_POINT")),
    (Rule(D, "range marker, not a command"), (
        "NAV_LAST", "CONDITION_LAST", "DO_LAST")),
    (Rule(D, "user-defined, cannot be judged"), (
        "WAYPOINT_USER_1", "WAYPOINT_USER_2", "WAYPOINT_USER_3", "WAYPOINT_USER_4", "WAYPOINT_USER_5",
        "SPATIAL_USER_1", "SPATIAL_USER_2", "SPATIAL_USER_3", "SPATIAL_USER_4", "SPATIAL_USER_5",
        "USER_1", "USER_2", "USER_3", "USER_4", "USER_5")),

    # ---- deny while armed
    (Rule(DA, "motor/servo output: drives actuators directly"), (
        "DO_MOTOR_TEST", "ACTUATOR_TEST", "DO_SET_ACTUATOR", "DO_SET_SERVO", "DO_REPEAT_SERVO",
        "CONFIGURE_ACTUATOR")),
    (Rule(DA, "engine/generator control: a thrust source"), (
        "DO_ENGINE_CONTROL", "LOWEHEISER_SET_STATE")),
    (Rule(DA, "calibration/maintenance: not in flight"), (
        "PREFLIGHT_CALIBRATION", "PREFLIGHT_SET_SENSOR_OFFSETS", "PREFLIGHT_UAVCAN", "PREFLIGHT_STORAGE",
        "PREFLIGHT_REBOOT_SHUTDOWN", "FIXED_MAG_CAL", "FIXED_MAG_CAL_FIELD", "FIXED_MAG_CAL_YAW",
        "DO_START_MAG_CAL", "DO_ACCEPT_MAG_CAL", "DO_CANCEL_MAG_CAL", "ACCELCAL_VEHICLE_POS",
        "FLASH_BOOTLOADER", "SET_FACTORY_TEST_MODE", "DEBUG_TRAP", "STORAGE_FORMAT")),
    (Rule(DA, "RC pairing: drops the RC link (failsafe)"), (
        "START_RX_PAIR",)),
    (Rule(DA, "battery reset: a false low battery triggers RTL"), (
        "BATTERY_RESET",)),

    # ---- pass
    (Rule(P, "landing, termination, parachute: only downward"), (
        "NAV_LAND", "DO_FLIGHTTERMINATION", "DO_PARACHUTE")),
    (Rule(P, "yaw, heading, ROI: no vertical motion"), (
        "CONDITION_YAW", "DO_SET_REVERSE", "DO_SET_ROI", "DO_SET_ROI_LOCATION", "DO_SET_ROI_NONE",
        "DO_SET_ROI_SYSID", "DO_SET_ROI_WPNEXT_OFFSET", "GUIDED_CHANGE_HEADING", "NAV_ROI", "NAV_SET_YAW_SPEED")),
    (Rule(P, "horizontal speed/distance: no altitude in it"), (
        "GUIDED_CHANGE_SPEED", "DO_SET_RESUME_REPEAT_DIST")),
    (Rule(P, "camera, gimbal, mount: cannot move it vertically"), (
        "CAMERA_STOP_TRACKING", "CAMERA_TRACK_POINT", "CAMERA_TRACK_RECTANGLE", "DO_CONTROL_VIDEO",
        "DO_DIGICAM_CONFIGURE", "DO_DIGICAM_CONTROL", "DO_GIMBAL_MANAGER_CONFIGURE", "DO_GIMBAL_MANAGER_PITCHYAW",
        "DO_MOUNT_CONFIGURE", "DO_MOUNT_CONTROL", "DO_MOUNT_CONTROL_QUAT", "DO_SET_CAM_TRIGG_DIST",
        "DO_SET_CAM_TRIGG_INTERVAL", "DO_TRIGGER_CONTROL", "GIMBAL_AXIS_CALIBRATION_STATUS", "GIMBAL_FULL_RESET",
        "GIMBAL_REQUEST_AXIS_CALIBRATION", "GIMBAL_RESET", "IMAGE_START_CAPTURE", "IMAGE_STOP_CAPTURE",
        "OBLIQUE_SURVEY", "PANORAMA_CREATE", "REQUEST_CAMERA_IMAGE_CAPTURE", "RESET_CAMERA_SETTINGS",
        "SET_CAMERA_FOCUS", "SET_CAMERA_MODE", "SET_CAMERA_SOURCE", "SET_CAMERA_ZOOM", "SET_STORAGE_USAGE",
        "VIDEO_START_CAPTURE", "VIDEO_START_STREAMING", "VIDEO_STOP_CAPTURE", "VIDEO_STOP_STREAMING")),
    (Rule(P, "payload, relay, lights, gear: not a motor output"), (
        "AIRFRAME_CONFIGURATION", "DO_ADSB_OUT_IDENT", "DO_GRIPPER", "DO_ILLUMINATOR_CONFIGURE", "DO_REPEAT_RELAY",
        "DO_SET_RELAY", "DO_SPRAYER", "DO_WINCH", "ILLUMINATOR_ON_OFF")),
    (Rule(P, "safety switch: arming is still judged"), (
        "DO_SET_SAFETY_SWITCH_STATE",)),
    (Rule(P, "requests, checks and logging: move nothing"), (
        "ARM_AUTHORIZATION_REQUEST", "CONTROL_HIGH_LATENCY", "DO_SEND_BANNER", "GET_HOME_POSITION",
        "GET_MESSAGE_INTERVAL", "LOGGING_START", "LOGGING_STOP", "POWER_OFF_INITIATED",
        "REQUEST_AUTOPILOT_CAPABILITIES", "REQUEST_CAMERA_CAPTURE_STATUS", "REQUEST_CAMERA_INFORMATION",
        "REQUEST_CAMERA_SETTINGS", "REQUEST_FLIGHT_INFORMATION", "REQUEST_MESSAGE", "REQUEST_PROTOCOL_VERSION",
        "REQUEST_STORAGE_INFORMATION", "REQUEST_VIDEO_STREAM_INFORMATION", "REQUEST_VIDEO_STREAM_STATUS",
        "RUN_PREARM_CHECKS", "UAVCAN_GET_NODE_INFO")),
    (Rule(P, "CAN monitor: frames toward the bus are denied"), (
        "CAN_FORWARD",)),
)


def _expand(groups: tuple[tuple[Rule, tuple[str, ...]], ...]) -> dict[str, Rule]:
    """name -> Rule. A name listed twice is an error (the tests name it)."""
    table: dict[str, Rule] = {}
    for rule, names in groups:
        for name in names:
            if name in table:
                raise ValueError(f"policy: {name} listed twice")
            table[name] = rule
    return table


MESSAGES: dict[str, Rule] = _expand(MESSAGE_GROUPS)
"""Message name (as in the XML) -> Rule, for every message of the dialect."""

COMMANDS: dict[str, Rule] = _expand(COMMAND_GROUPS)
"""MAV_CMD name without the "MAV_CMD_" prefix -> Rule, for every command of the dialect."""

#: Message names `gateway.trusted_sources` may let through from one source: the TRUSTABLE_RULES rows.
TRUSTABLE_MESSAGES: frozenset[str] = frozenset(name for rule, names in MESSAGE_GROUPS if rule in TRUSTABLE_RULES
                                               for name in names)

#: The dialect's message ids and MAV_CMD numbers, by name (what the tables are checked against).
DIALECT_MESSAGES: dict[str, int] = {info.name: msgid for msgid, info in _FRAME_MESSAGES.items()}
DIALECT_COMMANDS: dict[str, int] = {entry.name[len("MAV_CMD_"):]: number
                                    for number, entry in _dialect.enums["MAV_CMD"].items()
                                    if not entry.name.endswith("_ENUM_END")}

_BY_MSGID: dict[int, Rule] = {msgid: MESSAGES.get(name, NOT_LISTED) for name, msgid in DIALECT_MESSAGES.items()}
_BY_COMMAND: dict[int, Rule] = {number: COMMANDS.get(name, NOT_LISTED) for name, number in DIALECT_COMMANDS.items()}


#: The messages that carry a MAV_CMD: the runner decodes them and judges the command by its row in COMMANDS.
COMMAND_MSGIDS: frozenset[int] = frozenset({DIALECT_MESSAGES["COMMAND_LONG"], DIALECT_MESSAGES["COMMAND_INT"]})


def message_rule(msgid: int) -> Rule | None:
    """The rule for a message id; None if the dialect does not know the id (the runner then applies
    `unknown_messages: drop | pass`). A dialect message the table does not list is denied."""
    return _BY_MSGID.get(msgid)


def command_rule(command: int) -> Rule:
    """The rule for a MAV_CMD number (COMMAND_LONG / COMMAND_INT); unknown numbers are denied."""
    return _BY_COMMAND.get(command, UNKNOWN_COMMAND)


def guard_of(name: str) -> str | None:
    """The guard that judges the message or command `name` (a message name, else a MAV_CMD name without
    "MAV_CMD_"), as a `GuardEvent.source` starts with it; None when no guard row lists it."""
    rule = MESSAGES.get(name) or COMMANDS.get(name)
    return rule.guard if rule is not None and rule.policy is Policy.GUARD else None


def message_ids(policy: Policy) -> frozenset[int]:
    """Every message id of the dialect whose rule has this policy."""
    return frozenset(msgid for msgid, rule in _BY_MSGID.items() if rule.policy is policy)


def _policy_cell(rule: Rule) -> str:
    return f"{rule.policy.value} (`{rule.guard}`)" if rule.policy is Policy.GUARD else rule.policy.value


def _table(title: str, groups: tuple[tuple[Rule, tuple[str, ...]], ...], total: int) -> list[str]:
    by_rule: dict[Rule, list[str]] = {}
    for rule, names in groups:
        by_rule.setdefault(rule, []).extend(names)
    counts = {p: sum(len(n) for r, n in by_rule.items() if r.policy is p) for p in POLICY_ORDER}
    summary = ", ".join(f"{counts[p]} {p.value}" for p in POLICY_ORDER)
    lines = [f"{title} ({total}: {summary}):", "", "| policy | why | names |", "| --- | --- | --- |"]
    for policy in POLICY_ORDER:
        for rule, names in by_rule.items():
            if rule.policy is policy:
                cell = ", ".join(f"`{n}`" for n in sorted(names))
                lines.append(f"| {_policy_cell(rule)} | {rule.why} | {cell} |")
    return lines


def markdown_table() -> str:
    """The tables as Markdown, grouped by policy (guard, deny, deny_armed, pass), for docs/policy.md."""
    lines = _table("Messages toward the vehicle", MESSAGE_GROUPS, len(MESSAGES))
    lines.append("")
    lines += _table("Commands (`MAV_CMD_*` in `COMMAND_LONG` / `COMMAND_INT`)", COMMAND_GROUPS, len(COMMANDS))
    return "\n".join(lines) + "\n"
