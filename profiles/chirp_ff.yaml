# The chirp of Fig. 4 (profiles/chirp.yaml) with the tau_d derivative feedforward that the paper
# says "would necessarily be added" to track more complex signals (Sect. VI, Implementation):
# the driver uses e_dot = k theta_dot - tau_d_dot and mu + tau_d_ddot (TorqueSetpoint carries both).
name: chirp_ff
description: >-
  Locked output, 2 N m logarithmic chirp from 0.5 Hz to 20 Hz over 4 s, 1/eps = 900,
  with tau_d_dot / tau_d_ddot feedforward.
duration_s: 4.0
rig:
  kind: locked
  J_kgm2: 0.025
  b_nms: 1.0
  k_nm_per_rad: 300.0
controller:
  eps_inv: 900.0
  tau_max: 30.0
  feedforward: true
  rate_hz: 5000.0
setpoint:
  rate_hz: 1000.0
  signal: {type: chirp, amplitude_nm: 2.0, f0_hz: 0.5, f1_hz: 20.0, t0_s: 0.0, t1_s: 4.0, method: logarithmic}
# Limits: measured offline rms 0.023 N m, max 0.103 N m, min gain -0.10 dB (1-2 ticks of delay:
# max 0.109 / 0.106). The residual max comes from the 1 kHz setpoint stream (tau_d held 1 ms
# between setpoints, 2 N m * 2 pi * 20 Hz * 1 ms ~ 0.25 N m of step per setpoint at 20 Hz).
limits:
  bandwidth_hz: ">= 20"
  max_error_nm: "<= 0.15"
  rms_error_nm: "<= 0.04"
# Watchdogs for runs over the bus on a shared host. The driver's own default is 3 control periods
# (0.6 ms) for encoder loss; on this project's 2-vCPU CI machine a pinned, busy-polling loop with
# nothing else running is still descheduled by the hypervisor for 1-8 ms several times a second
# (measured: benchmarks/bench_realtime.py: its floor line), and the bench itself was seen to stall > 20 ms,
# so shipped profiles allow 20 ms / 50 ms. Offline and lockstep results do not depend on these.
timeouts:
  setpoint_s: 0.05
  encoder_s: 0.02
  command_s: 0.02
