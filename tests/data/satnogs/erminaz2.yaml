# A test mission for ERMINAZ-2's beacons (tests/data/satnogs/README.md). Its telemetry section is
# ERMINAZ-2's: the satnogs-decoders Erminaz2 decoder's fields (named after the mission's XTCE
# database) in their units. Its hardware is a generic placeholder with one Li-ion cell, not
# ERMINAZ-2's: it checks, bundles and replays; it is not trained.
name: erminaz2-beacons
description: Test mission over ERMINAZ-2's beacons (placeholder hardware, ERMINAZ-2's telemetry).

spacecraft: {mass: "2 kg", dimensions: "[0.1, 0.1, 0.227] m"}
solar_panels:
  - {name: body_minus_z, area: "0.02 m**2", efficiency: 0.28, normal_B: [0, 0, -1]}
reaction_wheels:
  - {name: rw_x, axis_B: [1, 0, 0], inertia: "1.6e-5 kg*m**2", max_speed: "6000 rpm",
     max_torque: "1 mN*m", base_power: "0.2 W"}
  - {name: rw_y, axis_B: [0, 1, 0], inertia: "1.6e-5 kg*m**2", max_speed: "6000 rpm",
     max_torque: "1 mN*m", base_power: "0.2 W"}
  - {name: rw_z, axis_B: [0, 0, 1], inertia: "1.6e-5 kg*m**2", max_speed: "6000 rpm",
     max_torque: "1 mN*m", base_power: "0.2 W"}
magnetorquers:
  - {name: mtq_x, axis_B: [1, 0, 0], max_dipole: "0.1 A*m**2", power: "0.2 W"}
  - {name: mtq_y, axis_B: [0, 1, 0], max_dipole: "0.1 A*m**2", power: "0.2 W"}
  - {name: mtq_z, axis_B: [0, 0, 1], max_dipole: "0.1 A*m**2", power: "0.2 W"}
battery:
  capacity: "10 W*h"
  initial_charge: {low: 0.75, high: 1.0}
  soc_curve: [0.0, 0.1, 0.3, 0.5, 0.7, 0.9, 1.0]
  ocv_curve: ["3.0 V", "3.45 V", "3.65 V", "3.75 V", "3.9 V", "4.05 V", "4.2 V"]
  internal_resistance: "0.05 ohm"
orbit:
  epoch: "2026-10-11T00:00:00Z"
  altitude: "520 km"
  inclination: "97.5 deg"
actions:
  - {name: drift, kind: drift}
  - {name: charge, kind: charge, panel: body_minus_z}
  - {name: desaturate, kind: desaturate, pointing: sun}
observation:
  features:
    - sigma_BN
    - {name: omega_BN_B, scale: "5 deg/s"}
    - battery_charge_fraction

telemetry:
  # beacons on the ground: the time is the receiving station's (ERMINAZ-2's uptime counter
  # restarts at each reboot), in s since the mission epoch
  clock: {system: utc, epoch: "2026-10-11T00:00:00Z", scale: s, source: station}
  # the sensor board's rotation vector, scalar first; declared J2000 here to exercise the path
  # (the board's own reference frame is not an inertial one)
  attitude:
    quaternion: {order: scalar_first, product: hamilton, direction: body_to_reference, frame: J2000}
  # the basic telemetry (APID 300) and the sensor board (APID 400) come in separate packets
  columns:
    T_RX:         {quantity: time, feeds: time}
    ROT_REAL:     {quantity: dimensionless, feeds: "quaternion[0]", valid_range: [-1, 1], max_age: "90 s"}
    ROT_I:        {quantity: dimensionless, feeds: "quaternion[1]", valid_range: [-1, 1], max_age: "90 s"}
    ROT_J:        {quantity: dimensionless, feeds: "quaternion[2]", valid_range: [-1, 1], max_age: "90 s"}
    ROT_K:        {quantity: dimensionless, feeds: "quaternion[3]", valid_range: [-1, 1], max_age: "90 s"}
    ANG_VEL_X:    {quantity: angular_velocity, unit: rad/s, feeds: "omega_BN_B[0]", max_age: "90 s"}
    ANG_VEL_Y:    {quantity: angular_velocity, unit: rad/s, feeds: "omega_BN_B[1]", max_age: "90 s"}
    ANG_VEL_Z:    {quantity: angular_velocity, unit: rad/s, feeds: "omega_BN_B[2]", max_age: "90 s"}
    POWER_V:      {quantity: voltage, unit: mV, feeds: battery_voltage, valid_range: [2500, 4500],
                   max_age: "90 s"}
    # the fuel gauge's signed current: positive charges the cell
    POWER_I:      {quantity: current, unit: mA, sign: charging_positive, feeds: battery_current,
                   valid_range: [-3000, 3000], max_age: "90 s"}
    POWER_SOC:    {quantity: dimensionless, unit: "%", feeds: battery_soc, valid_range: [0, 100],
                   max_age: "90 s"}
    POWER_TEMP:   {quantity: temperature, unit: degC, feeds: housekeeping, max_age: "90 s"}
    SB_TEMP:      {quantity: temperature, unit: degC, feeds: housekeeping, max_age: "90 s"}
    MAG_X:        {quantity: magnetic_field, unit: uT, feeds: housekeeping, max_age: "90 s"}
    MAG_Y:        {quantity: magnetic_field, unit: uT, feeds: housekeeping, max_age: "90 s"}
    MAG_Z:        {quantity: magnetic_field, unit: uT, feeds: housekeeping, max_age: "90 s"}
  sources:
    satnogs:
      decoder: Erminaz2
      fields:
        rotation_real: ROT_REAL
        rotation_i: ROT_I
        rotation_j: ROT_J
        rotation_k: ROT_K
        angular_velocity_ang_vel_x: ANG_VEL_X
        angular_velocity_ang_vel_y: ANG_VEL_Y
        angular_velocity_ang_vel_z: ANG_VEL_Z
        power_voltage: POWER_V
        power_current: POWER_I
        power_soc: POWER_SOC
        power_temperature: POWER_TEMP
        sb_temperature: SB_TEMP
        magnetic_field_x: MAG_X
        magnetic_field_y: MAG_Y
        magnetic_field_z: MAG_Z
