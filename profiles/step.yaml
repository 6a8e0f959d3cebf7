# yaml-language-server: $schema=./profile.schema.json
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
  # 30 N m: the 5 N m step saturates briefly (~2 ms). For the Fig. 3 sweep bench.paper uses
  # --set controller.tau_max=20: at 30 N m the rise is saturation-limited for 1/eps = 1100 and 900
  # alike and their 2 % settling times tie (11.8 / 11.6 ms); at 12-20 N m they are strictly
  # ordered 1100 < 900 < 700 (12.8 / 16.6 / 32.6 ms at 20 N m).
  tau_max: 30.0
  feedforward: false
  rate_hz: 5000.0
setpoint:
  rate_hz: 1000.0
  signal: {type: step, amplitude_nm: 5.0, t0_s: 0.05, offset_nm: 0.0}
# Limits: measured offline (bench sim) at 1/eps = 900, and with controller.transport_delay_ticks=1
# and 2 (realtime latency): settling 11.6 / 13.2 / 15.6 ms, overshoot 1.4 / 3.8 / 6.3 %, rms
# 0.56 N m (it includes the 5 N m jump itself). Fig. 2 (the QP exerts no effort while the natural
# dynamics meet the CLF condition) is measured where it is claimed, over the transient from the step
# to settling: tau_m is exactly 0 on 81 / 64 / 50 % of those ticks (with a third of the torque limit,
# the saturated rise leaves 33 %). Holding 5 N m afterwards, tau_m chatters (encoder quantisation
# through the rate estimate; exact states give a constant 5 N m): rms 2.35 / 1.88 / 1.85 N m about
# its mean. These are regression bounds (the paper gives no number for either).
limits:
  settling_time_s: "<= 0.025"
  overshoot_pct: "<= 10"
  rms_error_nm: "<= 0.75"
  zero_effort_transient_fraction: ">= 0.4"
  tau_m_chatter_rms_nm: "<= 3.0"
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
