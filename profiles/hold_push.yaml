# yaml-language-server: $schema=./profile.schema.json
# Paper Sect. VI, Fig. 5 (bottom): steady-state torque on the weighted link while a human
# actively perturbs the output link; "error of less than 0.2 N m throughout operation".
name: hold_push
description: >-
  Weighted link, constant 2 N m for 4 s with explicit half-sine and trapezoid pushes
  and a hand grabbing and wiggling the link.
duration_s: 4.0
rig:
  kind: weighted_link
  J_kgm2: 0.025
  b_nms: 1.0
  k_nm_per_rad: 300.0
  link_mass_kg: 4.536
  link_length_m: 0.3048
  initial_spring_torque_nm: 2.0
controller:
  eps_inv: 900.0
  tau_max: 30.0
  feedforward: false
  rate_hz: 5000.0
setpoint:
  rate_hz: 1000.0
  signal: {type: constant, value_nm: 2.0}
disturbances:
  - {type: push, t_s: 0.5, peak_nm: 2.0, duration_s: 0.2, shape: half_sine}
  - {type: push, t_s: 1.2, peak_nm: -1.5, duration_s: 0.4, shape: trapezoid, ramp_s: 0.1}
  - {type: push, t_s: 1.9, peak_nm: 3.0, duration_s: 0.15, shape: half_sine}
  - {type: grab, t_start_s: 2.5, t_end_s: 3.5, stiffness_nm_per_rad: 20.0, damping_nms: 0.5,
     hand_amplitude_rad: 0.1, hand_freq_hz: 1.5, hand_offset_rad: 0.0}
# Limits: measured offline max 0.037 N m, 100 % of ticks below 0.1 N m (same with 1-2 ticks
# of transport delay); the paper's bound is 0.2 N m, kept here at 0.1 (~2.7x margin).
limits:
  max_error_nm: "<= 0.1"
  fraction_below_0p1_nm: ">= 0.99"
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
      the healthy run never commands more than 6.07 N m, below a third of tau_max (10 N m): the
      mutated run is tick for tick the same run, so no limit can tell them apart
  - mutant: setpoints_flat
    reason: >-
      the signal is a constant 2 N m: setpoint 0 held for the whole run is the profile's own stream
  - mutant: setpoints_late_20ms
    reason: >-
      the signal is a constant 2 N m: the stream 20 ms late is the profile's own stream
