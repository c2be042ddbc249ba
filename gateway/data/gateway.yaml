# altguard gateway defaults. Heights are metres above home, positive up (the code converts to NED once).
# Defaults fit the bundled simulator (hover thrust 0.4) and the paper (ceiling 10 m, margin 1 m).

safety:
  profile: default            # default: safe over the shipped envelope with nothing declared (the keys marked
                              # [profile] below take the profile's values when left out; declare a tighter
                              # envelope to get a less conservative filter) | paper: the paper's filter exactly
                              # (every [profile] option off)
  enabled: true
  ceiling_height_m: 10.0      # the obstacle / legal limit
  margin_m: 1.0               # D: the vehicle stays at least this far below the ceiling
  floor_height_m: null        # optional floor barrier (active only when airborne and not landing)
  floor_margin_m: 0.5
  barrier: quadratic          # quadratic (paper eq. 23) | linear
  alpha: 30.0                 # HOCBF gains: beta^2 >= 4 alpha (paper: 30 and 11)
  beta: 11.0
  thrust_min: 0.0             # normalised thrust limits of the vehicle
  thrust_max: 1.0
  robust_delta_mps2: 0.0      # bound on unmodelled vertical acceleration beyond the declared bounds below
  velocity_gamma: 1.0         # first-order barrier gain for vertical velocity setpoints, 1/s
  flight_guard_decel_mps2: 5.0  # flight guard: the vehicle's own control stops a climb no faster than this (m/s^2),
  flight_guard_accel_mps2: 2.0  #   and may accelerate up this much over the telemetry's age + command path (m/s^2;
                                #   or the vehicle's MPC_ACC_UP_MAX / WPNAV_ACCEL_Z if larger);
  flight_guard_velocity_gain: 1.4  # its vertical velocity loop's gain (1/s), to size the stopping velocity setpoint
  # [profile] values of `default` (paper: false / 0 for every one):
  # braking_aware: true           # subtract the stopping distance under brake_accel_mps2 from the barrier
  # brake_accel_mps2: 5.0
  # latency_prediction: true      # judge the state predicted by its measured age + the command latency
  # command_latency_s: 0.05       # s: bound on the delay from the decision to the thrust acting (link + motors),
  #                               #   used when larger than the measured TIMESYNC one-way latency + actuator_lag_s
  # actuator_lag_s: 0.05          # s: motor/servo lag, added to the measured one-way latency
  # height_error_m: 0.05          # m: bound on the reported height's error (noise)
  # vertical_speed_error_mps: 0.1  # m/s: bound on the reported vertical speed's error
  # declared_mass_error: 0.2      # the vehicle up to this fraction lighter than configured,
  # declared_thrust_factor_error: 0.2  # its rotors up to this fraction stronger,
  # declared_updraft_mps: 3.0     # steady upward wind (m/s), plus
  # declared_gust_mps: 1.0        # vertical gusts (m/s), felt through drag at
  # declared_horizontal_speed_mps: 0.0  # horizontal airspeed up to this (m/s), with
  # declared_drag_per_mass_per_m: 0.1714  # 0.5 rho S C_D / m (1/m; bundled simulator: 0.1714)
  # adaptive: true                # once the hover thrust is estimated online (gateway.hover_thrust's estimator),
  #                               #   judge with the estimate: mass/thrust errors become adaptive_hover_error,
  #                               #   the declared wind only its variation about the steady updraft
  # adaptive_hover_error: 0.05    # bound on the converged estimate's relative error
  # position_margin_m: 0.25       # position targets are clamped this far inside the safe band (paper: 0.5)
  # adaptive_alpha: 100.0         # the HOCBF gains once adapted (paper: 0, alpha and beta as they are): p1 = p2 = 10
  # adaptive_beta: 20.0           #   1/s, closer and faster with the adapted margin
  # flight_guard: true            # the vehicle flying itself (AUTO, hold, GUIDED/OFFBOARD position targets) and
  #                               #   predicted past the boundary: the gateway takes the vertical channel (a velocity
  #                               #   setpoint, OFFBOARD / GUIDED) until it has stopped (gateway.guards.flight_guard)

gateway:
  state_timeout: 0.2          # s: the vehicle state is fresh only while z, vz, roll, pitch are younger than this
  command_timeout: 0.5        # s: client silent this long: the held command turns neutral (still filtered and
                              # sent at filter_rate_hz) and the vehicle is asked for its hold mode
  filter_rate_hz: 100         # Hz: re-emitter rate
  fallback: brake             # without fresh state: brake (stop the worst-case climb from the last known height and
                              # speed below the boundary, down to thrust_min, and switch to HOLD) | hover (hover
                              # thrust, barrier-limited when the state allows: a climb keeps its speed) | hold (hover,
                              # and switch to HOLD)
  monitor_only: false         # true: change nothing, log and count what the filter would have done
  statustext_min_interval: 1.0  # s: at most one STATUSTEXT of each kind per interval
  release_delay: 1.0          # s: inactive this long before "stopped limiting" is reported
  hover_thrust: 0.4           # normalised thrust that holds a level vehicle (bundled simulator: MPC_THR_HOVER 0.4),
                              # or auto: read MPC_THR_HOVER / MOT_THST_HOVER from the vehicle, refine it online
  thrust_semantics: thrust    # meaning of SET_ATTITUDE_TARGET.thrust: thrust (PX4; ArduPilot with GUID_OPTIONS
                              # bit 3) | climb_rate (ArduPilot GUIDED otherwise: 0.5 holds altitude); the
                              # vehicle's own reading (PX4, or ArduPilot's GUID_OPTIONS) wins once known
  climb_rate_up_mps: 2.5      # climb_rate: m/s at thrust 1 and 0 (ArduPilot WPNAV_SPEED_UP/DN defaults) and
  climb_rate_down_mps: 1.5    #   the vehicle's vertical acceleration limit, m/s^2 (WPNAV_ACCEL_Z default);
  climb_rate_accel_mps2: 1.0  #   replaced by the vehicle's WPNAV_SPEED_UP/DN, WPNAV_ACCEL_Z once read
  commands: clamp             # NAV_TAKEOFF / DO_REPOSITION / DO_CHANGE_ALTITUDE and takeoff-height PARAM_SET
                              # beyond the band (safe band shrunk by position_margin): clamp | deny (COMMAND_ACK DENIED)
  mission: clamp              # mission items beyond the band: clamp | reject (upload refused with MISSION_ACK)
  unknown_messages: drop      # GCS frames of a message id the dialect does not know: drop (counted) | pass
  actuators: deny_while_armed # motor tests, actuator/servo outputs, forced arming: deny_while_armed | deny
  message_rates_hz:           # requested from the vehicle with MAV_CMD_SET_MESSAGE_INTERVAL once it is seen
    LOCAL_POSITION_NED: 50
    ATTITUDE: 50
    HOME_POSITION: 1
    EXTENDED_SYS_STATE: 5
    GLOBAL_POSITION_INT: 10
    HEARTBEAT: 1                # mode and arming (no GCS may slow or stop it through the gateway)
    ATTITUDE_TARGET: 20         # the thrust the vehicle commands: its hover thrust is learnt from it
  trusted_sources: []         # denied readings let through from one source each (config only, no AG_* param):
                              #   - {message: VISION_POSITION_ESTIMATE, link: gcs1, address: 127.0.0.1}
                              # message: an external estimate or sensor reading the policy table denies;
                              # link (gcs, gcs0, ...) and/or address (IP[:port]); optional sysid, compid

params:                       # the AG_* parameters GCSs set live (component 191; table in docs/parameters.md)
  relax: signed               # who may relax a limit by PARAM_SET: signed (MAVLink 2 signed links only) | any | never;
                              # tightening is always allowed; persisted values that relax this file are ignored
  max_ceiling_m: 120.0        # m: the highest AG_CEIL_H (and AG_FLOOR_H) this file or a PARAM_SET may give

links:                        # the links' peers (gateway.mavlink.vehicle_peer), counted on the status line (peers:)
  vehicle: null               # link URL to the vehicle when --vehicle is not given (null: udpin:0.0.0.0:14540)
  gcs: []                     # link URLs to GCSs when no --gcs is given (empty: [udpin:0.0.0.0:14550])
  vehicle_peer: null          # HOST:PORT of the vehicle on a udpin vehicle link: its only peer from the start; null:
                              # the first source whose frames include an autopilot HEARTBEAT. Other vehicle-port
                              # sources are dropped (foreign); a udpout/tcp/serial vehicle link has its one peer
  vehicle_switch_s: 5.0       # s: a new source with the vehicle's system id replaces a vehicle peer silent this long
  peer_idle_s: 10.0           # s: a udpin GCS peer that sends nothing this long is forgotten
  max_peers: 16               # peers per udpin/tcpin link; a new one replaces a one-read peer, else the longest idle
  rate_limit_hz: 2000         # frames/s each GCS peer may send (token bucket; 0: no limit); beyond: rate-limited
  rate_burst: 1000            # frames a GCS peer may send at once

logs:                         # the files under --log-dir (flight CSV, guards' CSV, tlog): gateway.logfiles
  max_log_mb: 200             # MB: a file reaching this moves to NAME.old (replacing an older one) and begins again
  keep_logs: 20               # runs kept in the log directory: older runs' files are deleted at start (0: keep all)
  min_free_mb: 100            # MB: logging stops (one STATUSTEXT, LOG STOPPED on the status line) below this free
  armed_only: false           # true: record only while the vehicle is armed
