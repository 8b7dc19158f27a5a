# LIME: a 3U CubeSat with three reaction wheels, three magnetorquers and no thrusters
# (after the macro-action RL study this project grows from). Every dimensioned value carries
# its unit; the pipeline converts to SI. Numbers follow the Basilisk reference traces
# (tests/data/basilisk/) where the two overlap, with the margins shrunk so that survival is a
# real decision problem.
defaults:
  - base/cubesat@_here_
  - _self_

name: lime
description: 3U CubeSat, body-mounted and deployable panels, 3 wheels, 3 torque rods.

spacecraft:
  mass: "4 kg"
  dimensions: "[0.1, 0.1, 0.34] m"
  residual_dipole_B: "[0.002, -0.001, 0.003] A*m**2"

solar_panels:
  - {name: body_minus_z, area: "0.03 m**2", efficiency: 0.28, normal_B: [0, 0, -1]}
  - {name: deployed_minus_z, area: "0.03 m**2", efficiency: 0.28, normal_B: [0, 0, -1]}
  - {name: body_plus_x, area: "0.01 m**2", efficiency: 0.28, normal_B: [1, 0, 0]}

reaction_wheels:
  - {name: rw_x, axis_B: [1, 0, 0], inertia: "1.6e-5 kg*m**2", max_speed: "6000 rpm",
     max_torque: "1 mN*m", base_power: "0.2 W", efficiency: 0.5}
  - {name: rw_y, axis_B: [0, 1, 0], inertia: "1.6e-5 kg*m**2", max_speed: "6000 rpm",
     max_torque: "1 mN*m", base_power: "0.2 W", efficiency: 0.5}
  - {name: rw_z, axis_B: [0, 0, 1], inertia: "1.6e-5 kg*m**2", max_speed: "6000 rpm",
     max_torque: "1 mN*m", base_power: "0.2 W", efficiency: 0.5}

magnetorquers:
  - {name: mtq_x, axis_B: [1, 0, 0], max_dipole: "0.2 A*m**2", power: "0.3 W"}
  - {name: mtq_y, axis_B: [0, 1, 0], max_dipole: "0.2 A*m**2", power: "0.3 W"}
  - {name: mtq_z, axis_B: [0, 0, 1], max_dipole: "0.2 A*m**2", power: "0.3 W"}

# Margins shrunk (as the research did) so survival is a decision problem: 5 W*h carries the
# ~5.6 W drift load through the longest (36 min) eclipse from 75 % charge, but not the
# ~9 W of desaturating (loads + rods), so always-desaturate fails in a long-eclipse season;
# always-drift starves the battery (tumbling panels), always-charge saturates a wheel against
# the constant disturbance torque within hours. See `pipeline baselines missions/lime.yaml`.
battery:
  capacity: "5 W*h"
  initial_charge: {low: 0.75, high: 1.0}
  charge_efficiency: 0.95
  discharge_efficiency: 0.95
  soc_curve: [0.0, 0.1, 0.3, 0.5, 0.7, 0.9, 1.0]
  ocv_curve: ["6.0 V", "6.8 V", "7.2 V", "7.4 V", "7.7 V", "8.0 V", "8.4 V"]
  internal_resistance: "0.15 ohm"
  nominal_voltage: "7.4 V"

loads:
  base: "5 W"
  adcs: "0.5 W"
  payload: "2 W"
  desaturation: "3 W"  # rod drivers, magnetometer and ADCS computer at full rate (see battery)

orbit:
  epoch: "2021-03-20T12:00:00Z"
  # Mean elements: the orbit the default agent was trained on (the twin then read every file's
  # elements as mean). Every engine starts from this mean orbit's osculating state.
  elements: mean
  altitude: "500 km"
  eccentricity: 0.0
  inclination: "51.6 deg"
  raan: "0 deg"
  arg_perigee: "0 deg"
  true_anomaly: "0 deg"
  min_altitude: "200 km"

disturbances:
  constant_torque_B: "[1e-6, -5e-7, 8e-7] N*m"

actions:
  - {name: drift, kind: drift}
  - {name: charge, kind: charge, panel: body_minus_z}
  - {name: desaturate, kind: desaturate, pointing: sun}

episode:
  initial:
    wheel_speed_fraction: {low: -0.3, high: 0.3}
    max_body_rate: "0.05 deg/s"

observation:
  features:
    - sigma_BN
    - {name: omega_BN_B, scale: "5 deg/s"}   # drifting, it tumbles at up to ~6 deg/s
    - {name: r_BN_N, scale: "7000 km"}
    - {name: v_BN_N, scale: "8 km/s"}
    - battery_charge_fraction
    - wheel_speed_fraction
    - sun_B    # the CSS_SUN_* sun sensor: body-frame Sun direction, the zero vector in umbra

reward:
  rationale: >-
    On this twin a lighting-only rule (desaturate whenever sunlit, drift or hold in umbra)
    survives as well as the rule-based policy: desaturating points the panels at the Sun, so it
    charges too, and nothing in physics alone makes an agent read its battery or wheels. What
    an operator wants is said here instead: leave a healthy spacecraft alone. Charging a battery
    above 90 % and desaturating wheels below 30 % each cost (mode_time with battery_above /
    wheels_below, counted on steps that begin healthy); drift costs nothing. Dense penalties
    below 80 % charge and above 50 % wheel speed say in every step, not only at a failure hours
    later, when charging and desaturating pay (the battery swings ~65 % in a 36-minute eclipse,
    so 0.8 bites in every orbit's recovery). An unconditioned intervention or drift bonus
    (weights 0.02-0.5) made PPO drift into battery failures; with the conditioned costs it
    charges when low (p 0.99 at 5 % charge) and desaturates as the wheels rise. What the
    trials taught is in docs/training.md ("What we learned").
  terms:
    - {kind: survival, weight: 1.0}
    - {kind: failure, weight: -2.0}
    - {kind: battery_low, threshold: 0.8, weight: -3.0}
    - {kind: wheel_high, threshold: 0.5, weight: -10.0}
    - {kind: mode_time, action: desaturate, wheels_below: 0.3, weight: -0.3}
    - {kind: mode_time, action: charge, battery_above: 0.9, weight: -1.0}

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
    CSS_SUN_X:       {quantity: dimensionless, unit: "", feeds: "sun_B[0]", valid_range: [-1, 1]}
    CSS_SUN_Y:       {quantity: dimensionless, unit: "", feeds: "sun_B[1]", valid_range: [-1, 1]}
    CSS_SUN_Z:       {quantity: dimensionless, unit: "", feeds: "sun_B[2]", valid_range: [-1, 1]}

# Warm start, then PPO. The actor first clones the rule-based policy (1 M teacher-labelled states
# from the learner's own exploring-start episodes, a fifth of them off the teacher's path; ~1 min;
# the teacher charges a sunlit battery below 15 % before it dumps non-critical wheels), so it reads
# battery and wheels from its first update; the critic then learns its values with the actor frozen
# for 10 updates; 1 M PPO steps improve on it under the reward below (it drifts more and keeps
# the responses; 2 M steps passed the gate on 2 of 4 seeds, 1 M on 3 of 4). From scratch, none
# of 34 tabled trials passed the gate (docs/training.md, "What we learned").
# PPO on 64 batched twins (the compiled twin runs ~12 k env steps/s of training on one core), each
# sample given 10 epochs of 1024-minibatch updates; rewards x100 for the value net; the learning
# rate falls linearly to a tenth (late constant-rate updates kept undoing good policies).
# Training episodes are 10 days with exploring starts (battery 5-100 %, wheels +-90 %, tumbling
# up to 6 deg/s per axis), so the agent has seen the corners the validate stage samples; held-out
# scoring keeps the mission's own starts. Checkpoints every 90 ten-day episodes (~262 k steps),
# each scored on 16 held-out six-month episodes (~18 s each; the twin stage scores the baselines
# on the same); checkpoint 0 is the clone. 30-day scoring could not see what fails over six
# months: every checkpoint scored 16/16, and later, drift-heavier ones lost 2-6 of 16 six-month
# episodes.
train:
  timesteps: 1000000
  n_envs: 64
  n_steps: 128
  batch_size: 1024
  n_epochs: 10
  learning_rate: 3.0e-4
  lr_schedule: linear
  ent_coef: 0.001      # with rewards x100, 0.01 of entropy kept the policy near uniform
  gamma: 0.99          # ~8 h horizon: one eclipse season's orbit is what a decision moves
  reward_scale: 100
  episode_duration: "10 day"
  starts:
    battery_charge: {low: 0.05, high: 1.0}
    wheel_speed_fraction: {low: -0.9, high: 0.9}
    max_body_rate: "6 deg/s"
  warm_start:
    teacher: rule_based
    thresholds: {battery_critical: 0.15}
    states: 1000000
    epochs: 30
    critic_updates: 10
  checkpoint_every_episodes: 90
  eval_episodes: 16
  eval_duration: "182.5 day"
  seeds: [0]

# Validation by sampling (pipeline/validation). Operator features are in percent:
# wheel_saturation = largest |wheel speed| / max safe speed, battery_charge = charge fraction.
# Survival: 20 six-month episodes per policy, the same for each (~2 min of the run; a quick look:
# validate.survival_duration="20 day", ~10 s). The contrast cases' "wheels low" stops at 25 %:
# every wheel at 30 % holds 52 % of one wheel's momentum, past the rule-based policy's own dumping
# level (50 %), which itself charges in only 46 % of the battery-low case up to 50 % wheels and
# avoids dumping in 89 % of the wheels-low case up to 30 % (docs/validation.md).
validate:
  grids:
    - name: saturation_vs_battery
      x: {feature: wheel_saturation, low: "0 %", high: "100 %", points: 21}
      y: {feature: battery_charge, low: "0 %", high: "100 %", points: 21}
  backgrounds_per_cell: 32
  background_episodes: 4
  background_duration: "2 day"
  background_every: 6
  sanity_cases:
    - {name: battery_low_sunlit_charge, expect: charge, lighting: sunlit, min_probability: 0.5,
       region: {battery_charge: {low: "0 %", high: "15 %"}, wheel_saturation: {low: "0 %", high: "25 %"}}}
    - {name: wheels_high_desaturate, expect: desaturate, min_probability: 0.5,
       region: {wheel_saturation: {low: "85 %", high: "100 %"}, battery_charge: {low: "50 %", high: "100 %"}}}
    - {name: wheels_low_not_desaturate, forbid: desaturate, min_probability: 0.5,
       region: {wheel_saturation: {low: "0 %", high: "25 %"}, battery_charge: {low: "50 %", high: "100 %"}}}
    - {name: battery_full_not_charge, forbid: charge, min_probability: 0.5,
       region: {battery_charge: {low: "95 %", high: "100 %"}, wheel_saturation: {low: "0 %", high: "50 %"}}}
  monotone:
    - {name: desaturate_rises_with_wheels, action: desaturate, sweep: wheel_saturation, toward: high,
       margin: 0.3, region: {battery_charge: {low: "60 %", high: "100 %"}}}
    - {name: charge_rises_as_battery_falls, action: charge, sweep: battery_charge, toward: low,
       margin: 0.3, lighting: sunlit, region: {wheel_saturation: {low: "0 %", high: "40 %"}}}
  min_action_change: 0.05
  randomized_min_difference: 0.1
  survival_episodes: 20
  survival_duration: "182.5 day"
  engines: [native]

downlink:
  max_packet_bytes: 4096     # a 6 h window of one tier fits one packet (1024 B: +16 % bytes)
  byte_budget_per_pass: 200000
  pass_interval: "6 h"
  zstd_level: 7              # a little smaller than the default 3 for a little more CPU (benchmarks/downlink.py)
  time_precision: "1 ms"
  # Steps an operator accepts: probabilities to 0.1 %; GPS to 10 m and 1 cm/s (the receiver's
  # own noise is larger); wheel tachometers to 0.1 rpm; the rest as the sensors resolve.
  probability_precision: 1.0e-3
  observation_precision: 1.0e-4
  telemetry_precision: {angle: "0.01 deg", angular_velocity: "0.001 deg/s", length: "10 m",
                        velocity: "1 cm/s", voltage: "1 mV", current: "1 mA"}
  column_precision: {RW1_SPEED: "0.1 rpm", RW2_SPEED: "0.1 rpm", RW3_SPEED: "0.1 rpm"}
  tiers: {decision: 0, observation: 1, telemetry: 2}

# What earns autonomy (pipeline ops status / promote; docs/operations.md). Windows are mission
# time, so an emulated month counts as a month. Drift (the quiet mode) asks least: the
# operators of a month-long phase-5 campaign that agree with every drift meet it; charge and
# desaturate move the attitude and need a clean fortnight and a higher count.
trust:
  outcome_decisions: 6       # a command's outcome: the margins over the next 30 min
  demote_when: {battery_below: 0.2, wheel_above: 0.9, rejection_streak: 3}
  actions:
    drift: {min_reviewed: 200, min_agreement: 0.98,
            max_rejections_last: {count: 0, window: "7 day"},
            min_days_recommend: 28, requires_gate: true}
    charge: {min_reviewed: 500, min_agreement: 0.99,
             max_rejections_last: {count: 0, window: "14 day"},
             min_days_recommend: 30, requires_gate: true}
    desaturate: {min_reviewed: 100, min_agreement: 0.99,
                 max_rejections_last: {count: 0, window: "14 day"},
                 min_days_recommend: 30, requires_gate: true}
