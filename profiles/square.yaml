# yaml-language-server: $schema=./profile.schema.json
# Paper Sect. VI, Fig. 4: square wave tracking on a locked output, 1/eps = 900.
name: square
description: >-
  Locked output, +-3 N m 1 Hz square wave (50 % duty) for 2 s, 1/eps = 900.
duration_s: 2.0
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
  signal: {type: square, amplitude_nm: 3.0, freq_hz: 1.0, offset_nm: 0.0, duty: 0.5}
# Limits: the rms (0.459-0.471 N m offline, 0..2 ticks delay) is dominated by the 6 N m jumps
# themselves, so it measures how fast the edges are taken: 0.52 leaves 10 % over the delays and
# rejects a third of the torque limit (0.553: a slower, saturated edge). p95 (0.023 N m) measures
# tracking between edges (2x margin).
limits:
  rms_error_nm: "<= 0.52"
  p95_error_nm: "<= 0.05"
  # setpoint stream: every setpoint of the profile arrived, each within the frame's 1 mN m rounding
  # (0.5 mN m) of the signal regenerated from this profile (a flat, late or lossy stream fails)
  setpoint_fidelity_max_nm: "<= 0.001"
  setpoints_missing: "== 0"
# Watchdogs for runs over the bus on a shared host. The driver's own default is 3 control periods
# (0.6 ms) for encoder loss; on this project's 2-vCPU CI machine a pinned, busy-polling loop with
# nothing else running is still descheduled by the hypervisor for 1-8 ms several times a second
# (measured: benchmarks/bench_realtime.py: its floor line), and the bench itself was seen to stall > 20 ms,
# so shipped profiles allow 20 ms / 50 ms. Offline and lockstep results do not depend on these.
timeouts:
  setpoint_s: 0.05
  encoder_s: 0.02
  command_s: 0.02
