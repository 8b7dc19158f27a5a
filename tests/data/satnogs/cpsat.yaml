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
    - sigma_BN
    - {name: omega_BN_B, scale: "5 deg/s"}
    - battery_charge_fraction
    - wheel_speed_fraction
    - sun_B     # (eclipse is read, not observed: CPSat's ADCS reports -1, unknown)

telemetry:
  # CPSat's own clock (spacecraft_seconds_raw) reads 2016-10-07 as Unix time on frames received
  # on 2026-10-07: the mission takes the receiving station's time instead.
  clock: {system: utc, epoch: "2026-10-07T00:00:00Z", scale: s, source: station}
  attitude:
    quaternion: {order: scalar_first, product: hamilton, direction: body_to_reference, frame: J2000}
  # CPSat's beacon modes each carry a subset; a value stays usable for max_age (the modes
  # rotate every 20 s, a full round in about 10 minutes)
  columns:
    T_RX:       {quantity: time, feeds: time}
    Q_W:        {quantity: dimensionless, feeds: "quaternion[0]", valid_range: [-1, 1], max_age: "600 s"}
    Q_X:        {quantity: dimensionless, feeds: "quaternion[1]", valid_range: [-1, 1], max_age: "600 s"}
    Q_Y:        {quantity: dimensionless, feeds: "quaternion[2]", valid_range: [-1, 1], max_age: "600 s"}
    Q_Z:        {quantity: dimensionless, feeds: "quaternion[3]", valid_range: [-1, 1], max_age: "600 s"}
    GYRO_X:     {quantity: angular_velocity, unit: deg/s, feeds: "omega_BN_B[0]", max_age: "600 s"}
    GYRO_Y:     {quantity: angular_velocity, unit: deg/s, feeds: "omega_BN_B[1]", max_age: "600 s"}
    GYRO_Z:     {quantity: angular_velocity, unit: deg/s, feeds: "omega_BN_B[2]", max_age: "600 s"}
    RW_X:       {quantity: angular_velocity, unit: rpm, feeds: "wheel_speed[0]", max_age: "600 s"}
    RW_Y:       {quantity: angular_velocity, unit: rpm, feeds: "wheel_speed[1]", max_age: "600 s"}
    RW_Z:       {quantity: angular_velocity, unit: rpm, feeds: "wheel_speed[2]", max_age: "600 s"}
    SUN_X:      {quantity: dimensionless, feeds: "sun_B[0]", valid_range: [-1, 1], max_age: "600 s"}
    SUN_Y:      {quantity: dimensionless, feeds: "sun_B[1]", valid_range: [-1, 1], max_age: "600 s"}
    SUN_Z:      {quantity: dimensionless, feeds: "sun_B[2]", valid_range: [-1, 1], max_age: "600 s"}
    ECLIPSE:    {quantity: dimensionless, feeds: eclipse, states: {0: sunlit, 1: eclipse, -1: unknown},
                 max_age: "600 s"}
    SOC:        {quantity: dimensionless, unit: "%", feeds: battery_soc, valid_range: [0, 100],
                 max_age: "600 s"}
    BATT_V:     {quantity: voltage, unit: V, feeds: battery_voltage, valid_range: [5, 9], max_age: "600 s"}
    BATT_I:     {quantity: current, unit: mA, feeds: battery_current, valid_range: [0, 3000],
                 max_age: "600 s"}
    # the battery board's direction bit: the decoder gives 0 below a raw 512, else 1; 0 is
    # charging (mode 4's array current, 0.75 A at 8.2 V, exceeds the loads, ~0.4 A in mode 5)
    BATT_DIR:   {quantity: dimensionless, feeds: battery_current_direction,
                 states: {0: charging, 1: discharging}, max_age: "600 s"}
    T_BATT:     {quantity: temperature, unit: degC, feeds: housekeeping, max_age: "600 s"}
  sources:
    satnogs:
      decoder: Cpsat
      norad_id: 98194
      fields:
        m02_adcs_quat_w: Q_W           # mode 2: the ADCS estimate (all zero while it is off)
        m02_adcs_quat_x: Q_X
        m02_adcs_quat_y: Q_Y
        m02_adcs_quat_z: Q_Z
        m02_gyro_w_x: GYRO_X           # mode 2: the IMU's rates [deg/s]
        m02_gyro_w_y: GYRO_Y
        m02_gyro_w_z: GYRO_Z
        m02_rw_wheel_vel_x: RW_X       # mode 2: wheel speeds, signed counts taken as rpm
        m02_rw_wheel_vel_y: RW_Y
        m02_rw_wheel_vel_z: RW_Z
        m02_soc_pct: SOC               # modes 2 and 4 both carry the state of charge
        m04_soc_pct: SOC
        m07_beacon_sat_u_sun_0: SUN_X  # mode 7: the ADCS's Sun unit vector
        m07_beacon_sat_u_sun_1: SUN_Y
        m07_beacon_sat_u_sun_2: SUN_Z
        m07_beacon_is_eclipse: ECLIPSE # -1 while the ADCS does not know
        m01_v_battery_voltage: BATT_V  # modes 1, 2 and 5 each carry the battery voltage
        m02_v_battery_voltage: BATT_V
        m05_battery_output_voltage: BATT_V
        m02_v_battery_current: BATT_I  # modes 2 and 5: the current's magnitude
        m05_battery_current_magnitude: BATT_I
        m05_battery_current_direction: BATT_DIR
        m05_motherboard_temperature: T_BATT
