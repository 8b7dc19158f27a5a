# A 6U CubeSat with four reaction wheels in a pyramid, an Earth-observation payload, a TLE for
# its orbit, and a bus computer that names its telemetry differently from LIME (lower-case keys,
# MRP attitude straight from the estimator, a coulomb counter instead of voltage-based SOC).
# Nothing in the code knows about it: this file is all it takes.
defaults:
  - base/cubesat@_here_
  - _self_

name: sixu
description: 6U Earth observer, 4-wheel pyramid, deployable wings, coulomb-counting EPS.

spacecraft:
  mass: "12 kg"
  dimensions: "[0.226, 0.1, 0.366] m"
  residual_dipole_B: "[0.005, 0.005, -0.004] A*m**2"

solar_panels:
  - {name: wing_port, area: "0.12 m**2", efficiency: 0.30, normal_B: [0, 0, -1]}
  - {name: wing_starboard, area: "0.12 m**2", efficiency: 0.30, normal_B: [0, 0, -1]}
  - {name: body_plus_y, area: "0.03 m**2", efficiency: 0.30, normal_B: [0, 1, 0]}

reaction_wheels:   # pyramid, 45 deg from the z axis
  - {name: rw_a, axis_B: [0.7071, 0, 0.7071], inertia: "4.8e-5 kg*m**2", max_speed: "5000 rpm", max_torque: "2 mN*m", base_power: "0.25 W", efficiency: 0.5}
  - {name: rw_b, axis_B: [0, 0.7071, 0.7071], inertia: "4.8e-5 kg*m**2", max_speed: "5000 rpm", max_torque: "2 mN*m", base_power: "0.25 W", efficiency: 0.5}
  - {name: rw_c, axis_B: [-0.7071, 0, 0.7071], inertia: "4.8e-5 kg*m**2", max_speed: "5000 rpm", max_torque: "2 mN*m", base_power: "0.25 W", efficiency: 0.5}
  - {name: rw_d, axis_B: [0, -0.7071, 0.7071], inertia: "4.8e-5 kg*m**2", max_speed: "5000 rpm", max_torque: "2 mN*m", base_power: "0.25 W", efficiency: 0.5}

magnetorquers:
  - {name: mtq_x, axis_B: [1, 0, 0], max_dipole: "0.4 A*m**2", power: "0.5 W"}
  - {name: mtq_y, axis_B: [0, 1, 0], max_dipole: "0.4 A*m**2", power: "0.5 W"}
  - {name: mtq_z, axis_B: [0, 0, 1], max_dipole: "0.4 A*m**2", power: "0.5 W"}

battery:
  capacity: "40 W*h"
  initial_charge: {low: 0.5, high: 0.95}
  charge_efficiency: 0.95
  discharge_efficiency: 0.97
  soc_curve: [0.0, 0.2, 0.5, 0.8, 1.0]
  ocv_curve: ["12.0 V", "13.6 V", "14.8 V", "15.8 V", "16.8 V"]
  internal_resistance: "80 mohm"
  nominal_voltage: "14.8 V"

loads:
  base: "7 W"
  adcs: "1 W"
  payload: "9 W"
  desaturation: "1 W"

orbit:
  # ISS-like orbit, as a TLE (the epoch comes from the TLE itself). Its elements are SGP4's:
  # the twin's start is SGP4's state at the TLE's epoch, rotated from TEME to J2000.
  tle:
    - "1 25544U 98067A   21079.50000000  .00001264  00000-0  31621-4 0  9994"
    - "2 25544  51.6443 208.9163 0003083 281.4546 196.8665 15.48919393274329"
  min_altitude: "250 km"

actions:
  - {name: drift, kind: drift}
  - {name: charge, kind: charge, panel: wing_port}
  - {name: desaturate, kind: desaturate, pointing: nadir}
  - {name: image, kind: payload, authority: recommend}

observation:
  features:
    - sigma_BN
    - {name: omega_BN_B, scale: "1 deg/s"}
    - battery_charge_fraction
    - wheel_speed_fraction
    - sun_B

reward:
  rationale: >-
    The productive mode is imaging; survival and a failure penalty dominate so that imaging is
    only worth it with margin, and thin margins cost before they fail.
  terms:
    - {kind: survival, weight: 1.0}
    - {kind: failure, weight: -2.0}
    - {kind: mode_time, action: image, weight: 0.5}
    - {kind: battery_low, threshold: 0.25, weight: -0.5}
    - {kind: wheel_high, threshold: 0.75, weight: -0.5}

telemetry:
  columns:
    met_s:            {quantity: time, unit: s, feeds: time}
    adcs_mrp_1:       {quantity: dimensionless, feeds: "sigma_BN[0]", valid_range: [-1, 1]}
    adcs_mrp_2:       {quantity: dimensionless, feeds: "sigma_BN[1]", valid_range: [-1, 1]}
    adcs_mrp_3:       {quantity: dimensionless, feeds: "sigma_BN[2]", valid_range: [-1, 1]}
    gyro_x_mrad_s:    {quantity: angular_velocity, unit: mrad/s, feeds: "omega_BN_B[0]"}
    gyro_y_mrad_s:    {quantity: angular_velocity, unit: mrad/s, feeds: "omega_BN_B[1]"}
    gyro_z_mrad_s:    {quantity: angular_velocity, unit: mrad/s, feeds: "omega_BN_B[2]"}
    rw_a_rad_s:       {quantity: angular_velocity, unit: rad/s, feeds: "wheel_speed[0]"}
    rw_b_rad_s:       {quantity: angular_velocity, unit: rad/s, feeds: "wheel_speed[1]"}
    rw_c_rad_s:       {quantity: angular_velocity, unit: rad/s, feeds: "wheel_speed[2]"}
    rw_d_rad_s:       {quantity: angular_velocity, unit: rad/s, feeds: "wheel_speed[3]"}
    eps_stored_wh:    {quantity: energy, unit: W*h, feeds: battery_charge, valid_range: [0, 45]}
    css_sun_x:        {quantity: dimensionless, feeds: "sun_B[0]", valid_range: [-1, 1]}
    css_sun_y:        {quantity: dimensionless, feeds: "sun_B[1]", valid_range: [-1, 1]}
    css_sun_z:        {quantity: dimensionless, feeds: "sun_B[2]", valid_range: [-1, 1]}
    gps_x_m:          {quantity: length, unit: m, feeds: "r_BN_N[0]"}
    gps_y_m:          {quantity: length, unit: m, feeds: "r_BN_N[1]"}
    gps_z_m:          {quantity: length, unit: m, feeds: "r_BN_N[2]"}
    gps_vx_m_s:       {quantity: velocity, unit: m/s, feeds: "v_BN_N[0]"}
    gps_vy_m_s:       {quantity: velocity, unit: m/s, feeds: "v_BN_N[1]"}
    gps_vz_m_s:       {quantity: velocity, unit: m/s, feeds: "v_BN_N[2]"}
