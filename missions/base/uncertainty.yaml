# Randomised physics for a robustness run: what a team does not know exactly about its
# spacecraft, drawn afresh for every episode (training and validation) from the episode's seed.
# Compose it into a mission with a Hydra override, e.g.
#   pipeline check missions/lime.yaml +base@_here_=uncertainty
# or list `base/uncertainty@_here_` in a copy of the mission's `defaults:`. Column names under
# `sensors:` are lime's; another mission names its own columns.
uncertainty:
  panel_efficiency: {normal: {mean: 1.0, std: 0.03}}
  panel_degradation: {uniform: {low: "0 %/year", high: "3 %/year"}}
  battery_capacity: {uniform: {low: 0.85, high: 1.0}}
  battery_resistance: {uniform: {low: 1.0, high: 1.5}}
  inertia: {normal: {mean: 1.0, std: 0.05}}
  residual_dipole: {normal: {mean: "0 A*m**2", std: "0.005 A*m**2"}}
  disturbance_torque: {uniform: {low: 0.5, high: 2.0}}
  sensors:
    EPS_BATT_V: {noise: "0.01 V", bias: {normal: {mean: "0 V", std: "0.02 V"}}}
    RW1_SPEED: {noise: "5 rpm"}
    RW2_SPEED: {noise: "5 rpm"}
    RW3_SPEED: {noise: "5 rpm"}
    ADCS_RATE_X: {noise: "0.01 deg/s", bias: {normal: {mean: "0 deg/s", std: "0.005 deg/s"}}}
    ADCS_RATE_Y: {noise: "0.01 deg/s", bias: {normal: {mean: "0 deg/s", std: "0.005 deg/s"}}}
    ADCS_RATE_Z: {noise: "0.01 deg/s", bias: {normal: {mean: "0 deg/s", std: "0.005 deg/s"}}}
  faults:
    wheel_stops: {probability: 0.05, within: "10 day"}
    rod_fails: {probability: 0.05, within: "10 day"}
