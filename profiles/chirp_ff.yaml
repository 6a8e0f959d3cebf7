# yaml-language-server: $schema=./profile.schema.json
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
# Between the 1 kHz setpoints the driver extrapolates tau_d + tau_d_dot s + tau_d_ddot s^2 / 2
# (s = time since the setpoint's time; holding tau_d for 1 ms cost up to 2 N m * 2 pi * 20 Hz * 1 ms
# ~ 0.25 N m at 20 Hz, a 0.103 N m max error). Measured offline, 0 / 1 / 2 ticks of delay:
# rms 0.0129 / 0.0130 / 0.0132 N m, max 0.032 / 0.032 / 0.037 N m, peak gain +0.05..0.08 dB, min gain
# -0.10 dB. Bounds: ~35 % over the worst of them.
# Why not <= 0.01 N m (issue 13's target): max |error| of the same loop with parts of the driver's
# measurement replaced by the plant's exact state (tests/test_chirp_ff_floor.py;
# "true" = the plant's spring torque, "read" = k theta from the counts, what the judge sees):
#   exact angle and rate, tau_d extrapolated           0.0054 true (0.107 holding tau_d)
#   exact angle, the driver's rate estimate (its lag)  0.0200
#   encoder counts, exact rate                         0.0083 true, 0.0110 read (one count = 7.2 mN m)
#   encoder counts and the rate estimate (shipped)     0.0290 true, 0.0316 read
#   the same with 5 kHz setpoints                      0.0289 true (the extrapolation is not the floor)
# So the floor is the rate estimate of the quantised angle: a count step is a 0.086 rad/s rate spike
# (25.7 N m/s of e_dot), tau_m chatters tick to tick by 1.07 N m rms (0.18 with exact states), and the loop moves
# the spring up to 4 counts off. The cutoff does not help (max read 0.028..0.042 for 400..1500 Hz,
# non-monotone with the delay), nor does estimating the rate of the error e = k theta - tau_d instead
# of theta (tau_d_dot is known; 0.024..0.038 read over cutoffs and delays). A model-based rate observer (steady-state Kalman filter on the
# controller's J, b, k and the commanded torque) reaches 0.0108 read (0.0094 when it also gives the
# angle), but is not robust to the model: with model J x2 the max is 0.26 N m (0.030 with the shipped
# estimator), so it is not adopted here: a choice of design, not a tuning.
limits:
  bandwidth_hz: ">= 20"
  max_error_nm: "<= 0.05"
  rms_error_nm: "<= 0.018"
  gain_max_db: "<= 0.5"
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
# Mutants (bench mutants) this profile cannot catch, reviewed: every other mutant must FAIL here.
mutant_exemptions:
  - mutant: tau_max_one_third
    reason: >-
      the healthy run never commands more than 4.37 N m, below a third of tau_max (10 N m): the
      mutated run is tick for tick the same run, so no limit can tell them apart
