# Simulated tilt-rotor bicopter: the paper's model (Table I) and the authors' Simulink parameters.
# Loaded by sim_vehicle.model.load_sim_config(). Every key is required (but vehicle.gravity_mps2: g, 9.81 m/s^2 in
# Table I, is the project's one constant, gateway.safety.barriers.GRAVITY_MPS2, unless given); unknown keys are rejected.
# Frames: body x forward, y right, z down; inertial NED with origin at home (on the ground).

vehicle:
  mass_kg: 0.296                 # m, kg (Table I)
  air_density_kgpm3: 1.2682      # rho, kg/m^3 (Table I)
  ref_area_m2: 0.25              # S, m^2 (Table I)
  drag_coefficient: 0.32         # C_D, dimensionless (Table I); drag = -0.5 rho S C_D |v_air| v_air, N
  thrust_factor: 2.98e-6         # b, N s^2/rad^2 (Table I): rotor thrust = b Omega^2
  drag_factor: 1.14e-7           # d, N m s^2/rad^2 (Table I): rotor reaction torque = d Omega^2
  arm_length_m: 0.225            # a, m (Table I): rotor 1 at y = -a (left), rotor 2 at y = +a (right)
  rotor_height_m: 0.0225         # h, m (Table I): rotors at z = -h, above the centre of mass
  inertia_kgm2:                  # inertia tensor about the CoM in body axes, kg m^2 (authors' Simulink model)
    ixx: 0.0049
    iyy: 0.0049
    izz: 0.0088
    ixy: 0.0                     # tensor element I[0][1] (= I[1][0])
    ixz: -0.003675               # tensor element I[0][2] (= I[2][0]) as in the authors' model; set 0 to decouple
    iyz: 0.0                     # tensor element I[1][2] (= I[2][1])
  omega_max_rad_s: 1103.64       # rotor speed limit, rad/s (10,539 RPM): 2 b omega_max^2 = 2.5 m g, hover thrust 0.4
  omega_min_rad_s: 0.0           # minimum rotor speed, rad/s (0: rotors may stop)
  tilt_max_deg: 30.0             # rotor tilt limit, degrees (+-)
  motor_time_constant_s: 0.0     # first-order rotor speed lag, s (0 = none)
  servo_time_constant_s: 0.0     # first-order tilt servo lag, s (0 = none)

home:                            # geodetic position of the NED origin (PX4 SITL default)
  lat_deg: 47.397742             # degrees
  lon_deg: 8.545594              # degrees
  alt_amsl_m: 488.0              # metres above mean sea level

telemetry_rates_hz:              # default stream rates, Hz, by MAVLink message name (SET_MESSAGE_INTERVAL overrides)
  HEARTBEAT: 1.0
  SYS_STATUS: 1.0
  EXTENDED_SYS_STATE: 1.0
  ATTITUDE: 50.0
  ATTITUDE_QUATERNION: 50.0
  LOCAL_POSITION_NED: 50.0
  GLOBAL_POSITION_INT: 10.0
  GPS_RAW_INT: 5.0
  HOME_POSITION: 0.5

world:                           # the world around the vehicle (sim_vehicle/world.py); every effect 0 = the ideal loop
  telemetry_latency_s: 0.0       # s, fixed delay of every frame the vehicle sends
  telemetry_jitter_s: 0.0        # s, extra delay uniform in [0, this] (order kept)
  telemetry_loss: 0.0            # probability that a frame the vehicle sends is lost
  command_latency_s: 0.0         # s, the same for every datagram the vehicle receives
  command_jitter_s: 0.0
  command_loss: 0.0
  height_noise_m: 0.0            # m, standard deviation of the reported height's error (clipped at 3 sigma)
  vertical_speed_noise_mps: 0.0  # m/s, of the reported vertical speed's error
  attitude_noise_rad: 0.0        # rad, of the reported roll, pitch, yaw errors
  noise_correlation_s: 0.0       # s, correlation time of those errors (0: white)
  updraft_mps: 0.0               # m/s, steady upward wind
  gust_mps: 0.0                  # m/s, standard deviation of the vertical gust (first-order coloured noise)
  gust_correlation_s: 1.0        # s, its correlation time
  seed: 0                        # of the world's random draws (a run is reproducible)
