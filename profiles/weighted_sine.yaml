# yaml-language-server: $schema=./profile.schema.json
# Paper Sect. VI, Fig. 5 (top and middle): free output with a 10 lb weight on a 1 ft link
# (unmodelled by the controller), sine tracking while a "human" pushes the link.
name: weighted_sine
description: >-
  Weighted link (4.536 kg at 0.3048 m), 3 N m 1 Hz sine for 4 s with seeded random
  human-like pushes (2-5 N m, 0.1-0.5 s); paper reports error < 0.2 N m.
duration_s: 4.0
rig:
  kind: weighted_link
  J_kgm2: 0.025
  b_nms: 1.0
  k_nm_per_rad: 300.0
  link_mass_kg: 4.536
  link_length_m: 0.3048
  link_inertia_kgm2: 0.0
  joint_damping_nms: 0.05
  joint_coulomb_nm: 0.0
  gravity_mps2: 9.80665
controller:
  eps_inv: 900.0
  tau_max: 30.0
  feedforward: false
  rate_hz: 5000.0
setpoint:
  rate_hz: 1000.0
  signal: {type: sine, amplitude_nm: 3.0, freq_hz: 1.0, offset_nm: 0.0}
disturbances:
  # a person pushing the link: a few N m over 0.1-0.5 s, about 1.5 pushes a second
  - {type: random_pushes, seed: 42, rate_hz: 1.5, peak_nm: [2.0, 5.0], duration_s: [0.1, 0.5],
     shape: half_sine, t_start_s: 0.5, t_end_s: 3.5}
# Limits: the paper's claims (Sect. VI): "error of less than 0.2 N m throughout operation, more
# often ... below 0.1 N m". Measured offline: max 0.156 N m, 75.6 % of ticks below 0.1 N m (0..2
# ticks of delay: max <= 0.161, >= 74.9 %, rms 0.072-0.073 N m). The pushes barely matter (without
# them: 0.157, 73.9 %): the error is the constant-tau_d lag on a 1 Hz sine that drives the pendulum
# (natural frequency 0.9 Hz) into large swings. "More often" is a majority; the regression bounds
# 0.70 (~5 points of margin) and rms 0.08 N m (~10 %) reject a rate estimate low-passed at 10 Hz
# (66.6 %, rms 0.084 N m), which the paper's 0.2 N m alone does not.
limits:
  max_error_nm: "<= 0.2"
  fraction_below_0p1_nm: ">= 0.70"
  rms_error_nm: "<= 0.08"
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
      the healthy run never commands more than 7.41 N m, below a third of tau_max (10 N m): the
      mutated run is tick for tick the same run, so no limit can tell them apart
