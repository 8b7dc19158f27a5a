# The 3U CubeSat of tests/data/basilisk/ (BSK-RL 1.3.8, Basilisk 2.12.1) as a mission,
# every value from params_cubesat3u.json: benchmarks/twin_fidelity.py runs the twin on it and
# compares with the Basilisk traces. The orbit is the trace's osculating start (a = 6871 km at the
# ascending node); the twin turns it into Brouwer mean elements. Differences on purpose: gravity
# is point mass + J2 here (GGM03S degree 10 there), the Sun is the low-precision almanac (SPICE
# there), the field is the IGRF-13 tilted dipole (BSK-RL's centred dipole there, g10 = -30926 nT;
# the benchmark's --trace-field shows what it costs), and Drift applies no wheel torque here
# (Basilisk keeps the last command).
name: reference_3u
description: BSK-RL reference 3U CubeSat (fidelity benchmark), 60 s decisions.

spacecraft:
  mass: "4 kg"
  dimensions: "[0.1, 0.1, 0.34] m"
  inertia: "[0.006666666666666668, 0.04186666666666667, 0.04186666666666667] kg*m**2"

solar_panels:
  - {name: minus_z, area: "0.06 m**2", efficiency: 0.28, normal_B: [0, 0, -1]}

reaction_wheels:
  - {name: rw_x, axis_B: [1, 0, 0], inertia: "1.6e-5 kg*m**2", max_speed: "6000 rpm",
     max_torque: "1 mN*m", base_power: "0.2 W", efficiency: 0.5}
  - {name: rw_y, axis_B: [0, 1, 0], inertia: "1.6e-5 kg*m**2", max_speed: "6000 rpm",
     max_torque: "1 mN*m", base_power: "0.2 W", efficiency: 0.5}
  - {name: rw_z, axis_B: [0, 0, 1], inertia: "1.6e-5 kg*m**2", max_speed: "6000 rpm",
     max_torque: "1 mN*m", base_power: "0.2 W", efficiency: 0.5}

magnetorquers:
  - {name: mtq_x, axis_B: [1, 0, 0], max_dipole: "0.2 A*m**2", power: "0 W"}
  - {name: mtq_y, axis_B: [0, 1, 0], max_dipole: "0.2 A*m**2", power: "0 W"}
  - {name: mtq_z, axis_B: [0, 0, 1], max_dipole: "0.2 A*m**2", power: "0 W"}

battery:
  capacity: "20 W*h"
  initial_charge: {low: 0.5, high: 0.5}

loads:
  base: "5 W"
  adcs: "0 W"
  payload: "0 W"
  desaturation: "1.5 W"

orbit:
  epoch: "2021-03-20T12:00:00Z"
  elements: osculating
  semi_major_axis: "6871 km"
  eccentricity: 0.0
  inclination: "51.6 deg"
  raan: "0 deg"
  arg_perigee: "0 deg"
  true_anomaly: "0 deg"
  min_altitude: "200 km"

control:
  K: "1e-4 N*m"
  P: "2e-3 N*m*s"
  max_slew_rate: "1 deg/s"
  desat_gain: "0.003 1/s"

disturbances:
  constant_torque_B: "[1e-6, -5e-7, 8e-7] N*m"
  gravity_gradient: false
  residual_dipole: false

actions:
  - {name: drift, kind: drift}
  - {name: charge, kind: charge, panel: minus_z}
  - {name: desaturate, kind: desaturate, pointing: sun}

episode:
  duration: "1 day"
  decision_interval: "60 s"
  initial:
    random_orbit_phase: false

twin:
  random_start: false

telemetry:
  columns:
    TIME_S:          {quantity: time, unit: s, feeds: time}
    ADCS_EST_ROLL:   {quantity: angle, unit: deg, feeds: "attitude_rpy[0]", valid_range: [-180, 180]}
    ADCS_EST_PITCH:  {quantity: angle, unit: deg, feeds: "attitude_rpy[1]", valid_range: [-90, 90]}
    ADCS_EST_YAW:    {quantity: angle, unit: deg, feeds: "attitude_rpy[2]", valid_range: [-180, 180]}
    ADCS_RATE_X:     {quantity: angular_velocity, unit: deg/s, feeds: "omega_BN_B[0]", valid_range: [-30, 30]}
    ADCS_RATE_Y:     {quantity: angular_velocity, unit: deg/s, feeds: "omega_BN_B[1]", valid_range: [-30, 30]}
    ADCS_RATE_Z:     {quantity: angular_velocity, unit: deg/s, feeds: "omega_BN_B[2]", valid_range: [-30, 30]}
    GPS_POS_X:       {quantity: length, unit: km, feeds: "r_BN_N[0]", valid_range: [-8000, 8000]}
    GPS_POS_Y:       {quantity: length, unit: km, feeds: "r_BN_N[1]", valid_range: [-8000, 8000]}
    GPS_POS_Z:       {quantity: length, unit: km, feeds: "r_BN_N[2]", valid_range: [-8000, 8000]}
    GPS_VEL_X:       {quantity: velocity, unit: km/s, feeds: "v_BN_N[0]", valid_range: [-9, 9]}
    GPS_VEL_Y:       {quantity: velocity, unit: km/s, feeds: "v_BN_N[1]", valid_range: [-9, 9]}
    GPS_VEL_Z:       {quantity: velocity, unit: km/s, feeds: "v_BN_N[2]", valid_range: [-9, 9]}
    RW1_SPEED:       {quantity: angular_velocity, unit: rpm, feeds: "wheel_speed[0]", valid_range: [-7000, 7000]}
    RW2_SPEED:       {quantity: angular_velocity, unit: rpm, feeds: "wheel_speed[1]", valid_range: [-7000, 7000]}
    RW3_SPEED:       {quantity: angular_velocity, unit: rpm, feeds: "wheel_speed[2]", valid_range: [-7000, 7000]}
    EPS_BATT_V:      {quantity: voltage, unit: V, feeds: battery_voltage, valid_range: [5, 9]}
    EPS_BATT_I:      {quantity: current, unit: mA, feeds: battery_current, valid_range: [0, 5000]}
    EPS_BATT_DIR:    {quantity: dimensionless, unit: "", feeds: battery_current_direction, valid_range: [-1, 1]}

