# yaml-language-server: $schema=./profile.schema.json
# Paper Sect. VI, Fig. 4 (top): sine tracking on a locked output, 1/eps = 900.
name: sine
description: >-
  Locked output, 3 N m amplitude 1 Hz sine for 2 s, 1/eps = 900, no feedforward
  (the paper's controller treats tau_d as constant, eq. (46)).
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
  signal: {type: sine, amplitude_nm: 3.0, freq_hz: 1.0, offset_nm: 0.0}
# Limits: measured offline rms 0.052 / max 0.106 N m (0.052 / 0.108 with 1 tick of transport
# delay); the error is the constant-tau_d controller's lag, ~ tau_d_dot / (gamma/eps) (3 N m * 2 pi
# * 1 Hz / 330 s^-1). ~40 % margin.
limits:
  rms_error_nm: "<= 0.08"
  max_error_nm: "<= 0.15"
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
      the healthy run never commands more than 5.61 N m, below a third of tau_max (10 N m): the
      mutated run is tick for tick the same run, so no limit can tell them apart
