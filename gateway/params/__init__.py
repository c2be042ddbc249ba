"""The gateway's settings as a MAVLink PARAM server, and the one table of its AG_* parameters.

The table (`PARAMS`). Every AG_* parameter is one field of `GatewayConfig` (`safety.*` or `gateway.*`)
with a unit, a sane range, the direction that relaxes safety and a meaning. The range is checked by the
config's own validation (`check_ranges`, called by `gateway.config`), so the YAML file, the persisted
overrides and a PARAM_SET are held to the same numbers. `tools/param_table.py` renders the table into
docs/parameters.md.

Authority. A PARAM_SET that relaxes safety (the parameter's `relax` direction: disabling the filter,
monitor-only, a higher ceiling, smaller margins, ...) is refused unless it came over an authenticated link
(MAVLink 2 signing) or the config allows it: `params.relax: signed` (default: authenticated links only),
`any`, or `never`. Tightening is always allowed. A refused set is answered with a PARAM_VALUE carrying
the unchanged value (so MAVProxy and MAVSDK see it did not take) and a STATUSTEXT saying why.

The config file is the floor. Persisted overrides (the param file) that would relax the config file's
value, or that are not AG_* parameters, are ignored at load with a warning (`load_overrides`: a log
line; `ParamServer.start_reply`: STATUSTEXT); an accepted relaxing set is applied live but not
persisted. Any relaxation in force (a value more permissive than the config file's) is the "relaxed
state": `ParamServer.relaxed` names the parameters, `ParamServer.relaxed_status` is the status-line
text, and `ParamServer.announcement` is the STATUSTEXT WARNING to repeat every
`RELAXED_ANNOUNCE_PERIOD_S`.

The PARAM protocol. The gateway's component (sysid of the vehicle, compid 191) answers
PARAM_REQUEST_LIST, PARAM_REQUEST_READ and PARAM_SET for the parameters in `PARAMS`. A set builds the new
config with the same validation as the config file, so a value the file would refuse is refused here too:
the answer is a PARAM_VALUE with the old value and a STATUSTEXT saying why. An accepted value is applied
live (`config_setter(new_config)`) and persisted to a YAML overrides file (`persist_path`) that
`load_overrides` applies at the next start.

Encoding. Every parameter is sent as MAV_PARAM_TYPE_REAL32 (9), including enumerations and booleans,
whose values are the integers 0.0, 1.0, ... as floats. The reason: GCSs choose how to decode integer
parameter types per *vehicle*, not per component. MAVProxy (1.8.75, `handle_px4_param_value`) decodes
INT32/UINT8 bytewise when the system's autopilot is PX4 and as a C cast otherwise, and QGC likewise
follows the autopilot's encoding; an integer-typed parameter of the gateway would therefore read wrong
under one of the two autopilots. REAL32 is decoded identically by every GCS and pymavlink. A PARAM_SET
that arrives with an integer type anyway is accepted in either encoding: an integral float value is taken
as a C cast (ArduPilot style), any other value is read bytewise (PX4 style). Whatever the type, a value
whose four bytes read as a float are not finite (NaN, inf: also an INT32 whose bytes are a NaN, which
bytewise would read as about 2.1e9) is refused.

Special values (MAVLink parameters are floats, so these are numbers):
* `AG_FLOOR_H` < 0: no floor (`safety.floor_height_m: null`); read back as -1.
* `AG_HOVER_THR` = 0: automatic hover thrust (`gateway.hover_thrust: auto`: read MPC_THR_HOVER /
  MOT_THST_HOVER from the vehicle).

Dependent values. Some checks involve two parameters, and each set is validated against the values in
force, so the order matters:
* `AG_ALPHA` / `AG_BETA` (beta^2 >= 4 alpha): to raise alpha, raise beta first; to lower beta, lower
  alpha first. Example, 30/11 -> 60/16: set AG_BETA 16, then AG_ALPHA 60 (raising alpha relaxes).
* `AG_MARGIN` < `AG_CEIL_H`: raise the ceiling before the margin, lower the margin before the ceiling.
* `AG_THR_MIN` < `AG_THR_MAX`; floor + floor margin below ceiling - margin (with room for twice the
  position margin): move the limit that makes room first.
* The faster HOCBF root (from `AG_ALPHA`, `AG_BETA`) at most `AG_FILT_RATE`.

From MAVProxy (1.8.75): parameters are kept per (system, component), and `param set` goes to the
current target, so address component 191 first: `vehicle 1:191` (sets target_system/target_component on
every link), `param fetch` (needed once: `param set` refuses a name it has not fetched; MAVLink-FTP is
NAKed by the gateway, so the PARAM protocol is used at once), `param set AG_CEIL_H 8`, `param show AG_*`;
`vehicle 1:1` goes back to the autopilot. A refused value is echoed with the old value, which MAVProxy
retries twice and then reports as "Failed to set ... (invalid returned value ...)", after the reason in
STATUSTEXT ("AP: altguard: AG_ALPHA 40 rejected: ..."). `set target_component 191` works too but takes
effect on the next message from that component.

The package: `table` (the table as data, the range checks), `overrides` (the overrides file),
`server` (the PARAM server); the PARAM value encoding is the wire layer's (gateway.mavlink.param_value).

Messages (MAVLink common): PARAM_REQUEST_READ 20, PARAM_REQUEST_LIST 21, PARAM_VALUE 22, PARAM_SET 23.
A request is ours when its target_system is the gateway's system (or 0, or the system is not known yet)
and its target_component is 191 or 0 (broadcast). Unknown names and out-of-range indices get no answer,
as PX4 does; with target_component 0 the autopilot answers those itself.
"""

from gateway.mavlink.param_value import (MAV_PARAM_TYPE_INT8, MAV_PARAM_TYPE_INT16, MAV_PARAM_TYPE_INT32,
                                         MAV_PARAM_TYPE_REAL32, MAV_PARAM_TYPE_UINT8, MAV_PARAM_TYPE_UINT16,
                                         MAV_PARAM_TYPE_UINT32, decimal_short, decode_set_value, float32)
from gateway.params.overrides import apply_changes, load_overrides, read_overrides, split_overrides, write_overrides
from gateway.params.server import (HANDLED_MSGIDS, MAX_TEXT, RELAXED_ANNOUNCE_PERIOD_S, ParamReply, ParamServer,
                                   request_target)
from gateway.params.table import (AUTO, CHANGE, DOWN, MAX_CEILING_KEY, PARAMS, RELAX_MODES, UP, ParamSpec,
                                  check_config, check_ranges, config_value, markdown_table, relaxations,
                                  relaxed_text, spec_for)

__all__ = ["AUTO", "CHANGE", "DOWN", "HANDLED_MSGIDS", "MAV_PARAM_TYPE_INT8", "MAV_PARAM_TYPE_INT16",
           "MAV_PARAM_TYPE_INT32", "MAV_PARAM_TYPE_REAL32", "MAV_PARAM_TYPE_UINT8", "MAV_PARAM_TYPE_UINT16",
           "MAV_PARAM_TYPE_UINT32", "MAX_CEILING_KEY", "MAX_TEXT", "PARAMS", "RELAXED_ANNOUNCE_PERIOD_S",
           "RELAX_MODES", "UP", "ParamReply", "ParamServer", "ParamSpec", "apply_changes", "check_config",
           "check_ranges", "config_value", "decimal_short", "decode_set_value", "float32", "load_overrides",
           "markdown_table", "read_overrides", "relaxations", "relaxed_text", "request_target", "spec_for",
           "split_overrides", "write_overrides"]
