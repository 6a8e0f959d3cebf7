# yaml-language-server: $schema=./profile.schema.json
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
# Limits: measured offline with the paper's constant-tau_d controller (46): max 1.34 N m,
# rms 0.287 N m, min gain -1.95 dB (0..2 ticks of delay: max 1.35, rms 0.29). The error is a phase
# lag, not an amplitude loss: the min-norm QP only enforces V decay at gamma/eps = 330 s^-1
# (gamma = 1/(1+sqrt3)), so tau_s lags tau_d by ~5 ms, ~40 deg at 20 Hz, while |T| stays
# above -3 dB through 20 Hz ("no deterioration", Fig. 4). See chirp_ff for the feedforward.
# Peaking and phase (regression bounds, the paper gives neither): the gain peaks at +0.76..0.93 dB
# and tau_s lags 36.5-36.8 deg while the chirp sweeps 17-20 Hz (0..2 ticks of delay; 36.2 deg for
# the same chirp over 2 s); a +1.5 dB bound rejects a resonant loop (a 15 Hz, zeta 0.2 resonance
# peaks at +5.8 dB and still reads "20 Hz"), and the phase band identifies the controller: a rate
# estimate low-passed at 10 Hz lags only 8 deg (and tracks this chirp with a smaller error), 1/eps
# halved lags 60 deg.
limits:
  bandwidth_hz: ">= 20"
  max_error_nm: "<= 1.6"
  rms_error_nm: "<= 0.35"
  gain_max_db: "<= 1.5"
  phase_lag_top_deg: {min: 30, max: 45}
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
      the healthy run never commands more than 6.5 N m, below a third of tau_max (10 N m): the
      mutated run is tick for tick the same run, so no limit can tell them apart
