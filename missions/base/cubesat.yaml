# Shared defaults for small CubeSats. A mission file lists this in its `defaults:` and
# overrides what differs. Not a mission on its own (it has no hardware).
control:
  K: "1e-4 N*m"
  P: "2e-3 N*m*s"
  max_slew_rate: "1 deg/s"
  desat_gain: "0.003 1/s"
disturbances:
  gravity_gradient: true
  residual_dipole: true
episode:
  duration: "182.5 day"
  decision_interval: "300 s"
twin:
  engine: native
  fidelity: fast
