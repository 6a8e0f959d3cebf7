# Paper Sect. VI, Fig. 4: "Chirp signals were tested through 20 Hz with no deterioration
# of torque tracking ability" (locked output, 1/eps = 900).
name: chirp
description: >-
  Locked output, 2 N m logarithmic chirp from 0.5 Hz to 20 Hz over 4 s, 1/eps = 900,
  no feedforward.
duration_s: 4.0
rig:
  kind: locked
  J_kgm2: 0.025
  b_nms: 1.0
  k_nm_per_rad: 300.0
controller:
  eps_inv: 900.0
  tau_max: 30.0
  feedforward: false
  rate_hz: 5000.0
setpoint:
  rate_hz: 1000.0
  signal: {type: chirp, amplitude_nm: 2.0, f0_hz: 0.5, f1_hz: 20.0, t0_s: 0.0, t1_s: 4.0, method: logarithmic}
# Pass/fail limits: placeholders plausible for the paper; to be re-tuned by whoever
# integrates the offline simulator. Keep all limits here, in this one block.
limits:
  bandwidth_hz: ">= 20"
  max_error_nm: "<= 1.0"
