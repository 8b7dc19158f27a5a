# A 2U CubeSat whose bus computer reports its telemetry the way its hardware does: the ADCS a
# scalar-first quaternion and gyro rates in deg/s, the wheel drivers raw int16 counts of 0.5 rpm,
# the EPS the battery in mV with a signed current in mA (positive discharging) and its own state
# of charge in percent, two temperatures (one a raw ADC count), a magnetometer mounted turned
# about z, a three-state eclipse flag, and GPS time. Written from scratch, as a new team would:
# nothing in the code knows about it.
# Hardware: a 2U structure (10 x 10 x 22.7 cm, 2.4 kg), body-mounted triple-junction cells (two
# 30.18 cm^2 cells of 29.5 % per long face), three small wheels of 1.7 mN*m*s at 6500 rpm and
# 0.23 mN*m, 0.2 A*m^2 torque rods, a 2S1P 18650 pack of 2.6 A*h (the cell datasheet's
# capacity) at 7.2 V nominal, in a 525 km sun-synchronous orbit (10:30 descending node).
defaults:
  - base/cubesat@_here_
  - _self_

name: twou
description: 2U technology demonstrator, body-mounted cells, 3 small wheels, raw-count telemetry.

spacecraft:
  mass: "2.4 kg"
  dimensions: "[0.1, 0.1, 0.227] m"
  residual_dipole_B: "[0.002, -0.001, 0.003] A*m**2"

solar_panels:
  - {name: plus_x, area: "0.006036 m**2", efficiency: 0.295, normal_B: [1, 0, 0]}
  - {name: minus_x, area: "0.006036 m**2", efficiency: 0.295, normal_B: [-1, 0, 0]}
  - {name: plus_y, area: "0.006036 m**2", efficiency: 0.295, normal_B: [0, 1, 0]}
  - {name: minus_y, area: "0.006036 m**2", efficiency: 0.295, normal_B: [0, -1, 0]}

reaction_wheels:
  - {name: rw_x, axis_B: [1, 0, 0], inertia: "2.5e-6 kg*m**2", max_speed: "6500 rpm",
     max_torque: "0.23 mN*m", base_power: "0.05 W", efficiency: 0.4}
  - {name: rw_y, axis_B: [0, 1, 0], inertia: "2.5e-6 kg*m**2", max_speed: "6500 rpm",
     max_torque: "0.23 mN*m", base_power: "0.05 W", efficiency: 0.4}
  - {name: rw_z, axis_B: [0, 0, 1], inertia: "2.5e-6 kg*m**2", max_speed: "6500 rpm",
     max_torque: "0.23 mN*m", base_power: "0.05 W", efficiency: 0.4}

magnetorquers:
  - {name: mtq_x, axis_B: [1, 0, 0], max_dipole: "0.2 A*m**2", power: "0.2 W"}
  - {name: mtq_y, axis_B: [0, 1, 0], max_dipole: "0.2 A*m**2", power: "0.2 W"}
  - {name: mtq_z, axis_B: [0, 0, 1], max_dipole: "0.2 A*m**2", power: "0.2 W"}

battery:
  capacity: "2.6 A*h"         # at nominal_voltage: 18.7 W*h
  nominal_voltage: "7.2 V"
  initial_charge: {low: 0.6, high: 0.95}
  charge_efficiency: 0.95
  discharge_efficiency: 0.97
  soc_curve: [0.0, 0.1, 0.5, 0.9, 1.0]
  ocv_curve: ["6.0 V", "6.9 V", "7.4 V", "8.0 V", "8.4 V"]
  internal_resistance: "0.12 ohm"

loads:
  base: "0.75 W"
  adcs: "0.3 W"
  payload: "0 W"
  desaturation: "0.6 W"

orbit:
  epoch: "2025-06-01T00:00:00Z"
  semi_major_axis: "6903 km"
  eccentricity: 0.001
  inclination: "97.5 deg"
  raan: "250 deg"
  arg_perigee: "90 deg"
  true_anomaly: "0 deg"
  min_altitude: "250 km"

actions:
  - {name: drift, kind: drift}
  - {name: charge, kind: charge, panel: plus_y}
  - {name: desaturate, kind: desaturate, pointing: sun}

observation:
  features:
    - sigma_BN
    - {name: omega_BN_B, scale: "1 deg/s"}
    - battery_charge_fraction
    - wheel_speed_fraction
    - eclipse

telemetry:
  clock: {system: gps, scale: s}        # GPS seconds since 1980-01-06
  attitude:
    quaternion: {order: scalar_first, product: hamilton, direction: body_to_reference, frame: J2000}
  mounting:
    magnetometer: {axes: ["+y", "-x", "+z"]}   # the magnetometer board is turned 90 deg about z
  columns:
    obc_gps_time:  {quantity: time, feeds: time}
    adcs_q_s:      {quantity: dimensionless, feeds: "quaternion[0]", valid_range: [-1, 1]}
    adcs_q_x:      {quantity: dimensionless, feeds: "quaternion[1]", valid_range: [-1, 1]}
    adcs_q_y:      {quantity: dimensionless, feeds: "quaternion[2]", valid_range: [-1, 1]}
    adcs_q_z:      {quantity: dimensionless, feeds: "quaternion[3]", valid_range: [-1, 1]}
    adcs_gyro_x:   {quantity: angular_velocity, unit: deg/s, feeds: "omega_BN_B[0]", valid_range: [-40, 40]}
    adcs_gyro_y:   {quantity: angular_velocity, unit: deg/s, feeds: "omega_BN_B[1]", valid_range: [-40, 40]}
    adcs_gyro_z:   {quantity: angular_velocity, unit: deg/s, feeds: "omega_BN_B[2]", valid_range: [-40, 40]}
    rw_x_count:    {quantity: angular_velocity, unit: rpm, decode: int16, scale: 0.5, feeds: "wheel_speed[0]", valid_range: [-7000, 7000]}
    rw_y_count:    {quantity: angular_velocity, unit: rpm, decode: int16, scale: 0.5, feeds: "wheel_speed[1]", valid_range: [-7000, 7000]}
    rw_z_count:    {quantity: angular_velocity, unit: rpm, decode: int16, scale: 0.5, feeds: "wheel_speed[2]", valid_range: [-7000, 7000]}
    eps_vbat_mv:   {quantity: voltage, unit: mV, feeds: battery_voltage, valid_range: [5500, 8600]}
    eps_ibat_ma:   {quantity: current, unit: mA, sign: discharging_positive, feeds: battery_current, valid_range: [-3000, 3000]}
    eps_soc_pct:   {quantity: dimensionless, unit: "%", feeds: battery_soc, valid_range: [0, 100]}
    eps_tbat_raw:  {quantity: temperature, unit: degC, decode: uint16, scale: 0.372434, offset: -273.15,
                    feeds: housekeeping, valid_range: [-40, 85], simulated: "12 degC"}
    obc_temp:      {quantity: temperature, unit: degC, feeds: housekeeping, valid_range: [-40, 85],
                    max_age: "600 s", simulated: "21.5 degC"}
    mag_x_nt:      {quantity: magnetic_field, unit: nT, feeds: "B_B[0]", valid_range: [-65000, 65000]}
    mag_y_nt:      {quantity: magnetic_field, unit: nT, feeds: "B_B[1]", valid_range: [-65000, 65000]}
    mag_z_nt:      {quantity: magnetic_field, unit: nT, feeds: "B_B[2]", valid_range: [-65000, 65000]}
    adcs_eclipse:  {quantity: dimensionless, feeds: eclipse, states: {0: sunlit, 1: eclipse, -1: unknown}}

downlink:
  telemetry_precision: {temperature: "0.05 K", magnetic_field: "10 nT"}
  column_precision: {rw_x_count: "1 rpm", rw_y_count: "1 rpm", rw_z_count: "1 rpm"}
