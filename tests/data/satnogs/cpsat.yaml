# A test mission for CPSat's beacons (tests/data/satnogs/README.md). Its telemetry section is
# CPSat's: the column names and units of its BCN beacon, mapped from the satnogs-decoders
# Cpsat decoder's fields. Its hardware is a generic 3U (placeholders, not CPSat's): it checks,
# bundles and replays; it is not trained.
name: cpsat-beacons
description: Test mission over CPSat's beacons (generic 3U hardware, CPSat's telemetry).

spacecraft: {mass: "4 kg", dimensions: "[0.1, 0.1, 0.34] m"}
solar_panels:
  - {name: body_minus_z, area: "0.03 m**2", efficiency: 0.28, normal_B: [0, 0, -1]}
reaction_wheels:
  - {name: rw_x, axis_B: [1, 0, 0], inertia: "1.6e-5 kg*m**2", max_speed: "6000 rpm",
     max_torque: "1 mN*m", base_power: "0.2 W"}
  - {name: rw_y, axis_B: [0, 1, 0], inertia: "1.6e-5 kg*m**2", max_speed: "6000 rpm",
     max_torque: "1 mN*m", base_power: "0.2 W"}
  - {name: rw_z, axis_B: [0, 0, 1], inertia: "1.6e-5 kg*m**2", max_speed: "6000 rpm",
     max_torque: "1 mN*m", base_power: "0.2 W"}
magnetorquers:
  - {name: mtq_x, axis_B: [1, 0, 0], max_dipole: "0.2 A*m**2", power: "0.3 W"}
  - {name: mtq_y, axis_B: [0, 1, 0], max_dipole: "0.2 A*m**2", power: "0.3 W"}
  - {name: mtq_z, axis_B: [0, 0, 1], max_dipole: "0.2 A*m**2", power: "0.3 W"}
battery:
  capacity: "20 W*h"
  initial_charge: {low: 0.75, high: 1.0}
  soc_curve: [0.0, 0.1, 0.3, 0.5, 0.7, 0.9, 1.0]
  ocv_curve: ["6.0 V", "6.8 V", "7.2 V", "7.4 V", "7.7 V", "8.0 V", "8.4 V"]
  internal_resistance: "0.15 ohm"
orbit:
  epoch: "2026-10-07T00:00:00Z"   # mission time counts from here (the beacons' day)
  altitude: "500 km"
  inclination: "97.4 deg"
actions:
  - {name: drift, kind: drift}
  - {name: charge, kind: charge, panel: body_minus_z}
  - {name: desaturate, kind: desaturate, pointing: sun}
observation:
  features:
    - {name: omega_BN_B, scale: "5 deg/s"}
    - wheel_speed_fraction
    - sun_B

telemetry:
  columns:
    T_RX:       {quantity: time, unit: s, feeds: time}
    GYRO_X:     {quantity: angular_velocity, unit: deg/s, feeds: "omega_BN_B[0]"}
    GYRO_Y:     {quantity: angular_velocity, unit: deg/s, feeds: "omega_BN_B[1]"}
    GYRO_Z:     {quantity: angular_velocity, unit: deg/s, feeds: "omega_BN_B[2]"}
    RW_X:       {quantity: angular_velocity, unit: rpm, feeds: "wheel_speed[0]"}
    RW_Y:       {quantity: angular_velocity, unit: rpm, feeds: "wheel_speed[1]"}
    RW_Z:       {quantity: angular_velocity, unit: rpm, feeds: "wheel_speed[2]"}
    SUN_X:      {quantity: dimensionless, feeds: "sun_B[0]", valid_range: [-1, 1]}
    SUN_Y:      {quantity: dimensionless, feeds: "sun_B[1]", valid_range: [-1, 1]}
    SUN_Z:      {quantity: dimensionless, feeds: "sun_B[2]", valid_range: [-1, 1]}
    BATT_V:     {quantity: voltage, unit: V, feeds: battery_voltage, valid_range: [5, 9]}
  sources:
    satnogs:
      decoder: Cpsat
      norad_id: 98194
      # CPSat's own clock (spacecraft_seconds_raw) reads 2016-10-07 as Unix time on frames
      # received on 2026-10-07: take the receiving station's time instead.
      station_time: T_RX
      fields:
        m02_gyro_w_x: GYRO_X          # mode 2: the IMU's rates [deg/s]
        m02_gyro_w_y: GYRO_Y
        m02_gyro_w_z: GYRO_Z
        m02_rw_wheel_vel_x: RW_X       # mode 2: wheel speeds, signed counts taken as rpm
        m02_rw_wheel_vel_y: RW_Y
        m02_rw_wheel_vel_z: RW_Z
        m07_beacon_sat_u_sun_0: SUN_X  # mode 7: the ADCS's Sun unit vector
        m07_beacon_sat_u_sun_1: SUN_Y
        m07_beacon_sat_u_sun_2: SUN_Z
        m01_v_battery_voltage: BATT_V  # modes 1, 2 and 5 each carry the battery voltage
        m02_v_battery_voltage: BATT_V
        m05_battery_output_voltage: BATT_V
