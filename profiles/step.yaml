# Paper Sect. VI, Fig. 3: step response on a locked output. The Fig. 3 sweep over
# 1/eps = 1100, 900, 700 is run with `--set controller.eps_inv=1100` etc. (no separate files).
name: step
description: >-
  Locked output, 0 -> 5 N m step at t = 0.05 s, RES-CLF QP with 1/eps = 900 and a
  30 N m motor torque saturation (paper Fig. 3).
duration_s: 0.3
rig:
  kind: locked
  J_kgm2: 0.025
  b_nms: 1.0
  k_nm_per_rad: 300.0
  substeps: 4
  encoders: {counts_per_rev: 262144, motor_noise_counts: 0.0, joint_noise_counts: 0.0, seed: 0}
controller:
  eps_inv: 900.0
  tau_max: 30.0
  feedforward: false
  rate_hz: 5000.0
setpoint:
  rate_hz: 1000.0
  signal: {type: step, amplitude_nm: 5.0, t0_s: 0.05, offset_nm: 0.0}
# Pass/fail limits: placeholders plausible for the paper; to be re-tuned by whoever
# integrates the offline simulator. Keep all limits here, in this one block.
limits:
  settling_time_s: "<= 0.05"
  overshoot_pct: "<= 10"
  rms_error_nm: "<= 1.0"
