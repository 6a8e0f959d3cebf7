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
# -0.10 dB. The max is now the encoder: one count of 2^18 is 7.2 mN m of spring torque and the rate
# estimate turns counts into tau_m chatter (the true spring torque's max error is 0.029 N m; with
# exact states the extrapolation reaches ~0.005 N m). Bounds: ~35 % over the worst of them.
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
