"""Report: metrics with known answers on synthetic series, limits, plots, series extraction."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from bench.profiles import Chirp, Limit, Step, load_profile
from bench.protocol import Codec, frames
from bench.recording.frame import RawFrame
from bench.recording.reader import Recording, read_recording
from bench.recording.writer import RunWriter
from bench.report.judge import judge_metrics, judge_recording
from bench.report.metrics import compute_metrics, step_metrics
from bench.report.plots import plot_run
from bench.report.series import RunSeries, extract_series
from bench.sim.offline import simulate

CODEC = Codec.load()
Z = np.zeros(0)


def series(t, tau_d, tau_s, tau_m=None, saturated=None, truth=None) -> RunSeries:
    t = np.asarray(t, float)
    n = t.size
    tau_m = np.zeros(n) if tau_m is None else np.asarray(tau_m, float)
    sat = np.zeros(n, bool) if saturated is None else np.asarray(saturated, bool)
    tt, ts, td = (Z, Z, Z) if truth is None else (np.asarray(x, float) for x in truth)
    return RunSeries(t_s=t, tau_d_nm=np.asarray(tau_d, float), tau_s_nm=np.asarray(tau_s, float), tau_m_nm=tau_m,
                     active=np.zeros(n, bool), saturated=sat, truth_t_s=tt, truth_tau_s_nm=ts, truth_tau_d_nm=td,
                     truth_tau_ext_nm=np.zeros(tt.size), telemetry_t_s=Z, telemetry_tau_s_nm=Z, telemetry_v=Z,
                     commands_without_encoder=0, source="encoders")


# ------------------------------------------------------------------ step metrics by hand
T = np.round(np.arange(11) * 0.1, 10)  # 0.0 .. 1.0 s
#            t: 0.0  0.1  0.2  0.3  0.4   0.5   0.6  0.7   0.8   0.9   1.0
Y_UP = np.array([0.0, 0.0, 0.0, 5.0, 11.0, 10.5, 9.9, 10.1, 10.0, 10.0, 10.0])


def test_step_settling_and_overshoot_by_hand():
    m = step_metrics(T, Y_UP, 0.2, 0.0, 10.0)
    # 2 % band = +-0.2 around 10: last sample outside is 10.5 at t = 0.5, back inside at t = 0.6
    assert m["settling_time_s"] == pytest.approx(0.6 - 0.2)
    assert m["overshoot_pct"] == pytest.approx(10.0)  # peak 11 on a 10 N m step


def test_step_down_mirrors_step_up():
    m = step_metrics(T, 10.0 - Y_UP, 0.2, 10.0, 0.0)
    assert m["settling_time_s"] == pytest.approx(0.4)
    assert m["overshoot_pct"] == pytest.approx(10.0)


def test_step_without_overshoot_and_never_settling():
    y = np.array([0, 0, 0, 2, 4, 6, 8, 9, 9.5, 9.7, 9.79])
    m = step_metrics(T, y, 0.2, 0.0, 10.0)
    assert m["overshoot_pct"] == 0.0
    assert math.isnan(m["settling_time_s"])  # 9.79 is still outside the band at the end
    m = step_metrics(T, np.where(T >= 0.2, 10.0, 0.0), 0.2, 0.0, 10.0)
    assert m == {"settling_time_s": 0.0, "overshoot_pct": 0.0}


def test_compute_metrics_step_profile_quantities():
    sig = Step(amplitude_nm=10.0, t0_s=0.2)
    tau_d = np.where(T >= 0.2, 10.0, 0.0)
    tau_m = [0.0, 0.0, 30.0, 30.0, 0.0, -1.0, 0.0, 0.5, 0.0, 0.0, math.nan]
    sat = [0, 0, 1, 1, 0, 0, 0, 0, 0, 0, 0]
    m = compute_metrics(series(T, tau_d, Y_UP, tau_m, sat), sig)
    err = np.abs(Y_UP - tau_d)
    assert m["samples"] == 11
    assert m["rms_error_nm"] == pytest.approx(math.sqrt(np.mean(err**2)))
    assert m["max_error_nm"] == pytest.approx(10.0)
    assert m["settling_time_s"] == pytest.approx(0.4) and m["overshoot_pct"] == pytest.approx(10.0)
    # from the step on (t >= 0.2): 8 ticks with a command (30, 30, 0, -1, 0, 0.5, 0, 0), 4 of them exactly 0
    assert m["zero_effort_fraction"] == pytest.approx(4 / 8)
    assert m["saturated_fraction"] == pytest.approx(2 / 10)
    assert m["ticks_without_command"] == 1
    assert m["fraction_below_0p1_nm"] == pytest.approx(np.mean(err < 0.1))


def test_fraction_below_0p1_and_nan_setpoints_excluded():
    tau_s = [0.05, 0.2, -0.05, 0.1, -0.3, 0.0, 7.0]
    tau_d = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, math.nan]  # last tick had no setpoint: not a sample
    m = compute_metrics(series(np.arange(7) * 1e-3, tau_d, tau_s), None)
    assert m["samples"] == 6
    assert m["fraction_below_0p1_nm"] == pytest.approx(3 / 6)  # 0.05, -0.05, 0.0 (0.1 is not < 0.1)
    assert m["max_error_nm"] == pytest.approx(0.3)
    assert m["rms_error_nm"] == pytest.approx(math.sqrt((0.0025 * 2 + 0.04 + 0.01 + 0.09) / 6))
    assert m["p95_error_nm"] == pytest.approx(np.percentile([0.05, 0.2, 0.05, 0.1, 0.3, 0.0], 95))


def test_true_error_metrics_from_truth():
    m = compute_metrics(series([0, 1], [0, 0], [0, 0], truth=([0, 1, 2], [1.0, 0.0, -2.0], [0.0, 0.0, 0.0])), None)
    assert m["max_true_error_nm"] == pytest.approx(2.0)
    assert m["rms_true_error_nm"] == pytest.approx(math.sqrt(5 / 3))


# ------------------------------------------------------------------ bandwidth
def _lag_series(fc_hz: float, fs: float = 1000.0):
    sig = Chirp(amplitude_nm=2.0, f0_hz=0.5, f1_hz=20.0, t1_s=4.0, t0_s=0.0, method="logarithmic")
    t = np.arange(int(4.0 * fs)) / fs
    u = np.asarray(sig.evaluate(t)[0], float)
    a = math.exp(-2 * math.pi * fc_hz / fs)  # exact discretisation of 1 / (1 + s / (2 pi fc))
    y = np.empty_like(u)
    acc = 0.0
    for i, v in enumerate(u):
        y[i] = acc
        acc = a * acc + (1 - a) * v
    return sig, series(t, u, y)


@pytest.mark.parametrize("fc", [3.0, 6.0, 10.0])
def test_bandwidth_of_first_order_lag(fc):
    sig, s = _lag_series(fc)
    m = compute_metrics(s, sig)
    assert m["bandwidth_lower_bound"] is False
    # band centres are log-spaced (ratio 40**(1/24) ~ 1.17): the first band below -3 dB is within one band
    assert 0.9 * fc <= m["bandwidth_hz"] <= 1.2 * fc
    assert m["gain_min_db"] < -3.0


def test_bandwidth_lower_bound_when_gain_never_drops():
    sig, s = _lag_series(200.0)
    m = compute_metrics(s, sig)
    assert m["bandwidth_hz"] == 20.0 and m["bandwidth_lower_bound"] is True
    assert m["gain_min_db"] > -3.0


def test_bandwidth_of_perfect_tracking_is_unity_gain():
    sig, s = _lag_series(10.0)
    perfect = series(s.t_s, s.tau_d_nm, s.tau_d_nm)
    m = compute_metrics(perfect, sig)
    assert m["gain_min_db"] == pytest.approx(0.0, abs=1e-9)


# ------------------------------------------------------------------ limits
def test_limits_judged_and_nan_fails():
    limits = (Limit("rms_error_nm", "<=", 0.1), Limit("bandwidth_hz", ">=", 20.0),
              Limit("settling_time_s", "<=", 0.05), Limit("overshoot_pct", "<", 10.0),
              Limit("max_error_nm", "<=", 1.0), Limit("rejected_frames", "==", 0.0))
    metrics = {"rms_error_nm": 0.05, "bandwidth_hz": 19.9, "settling_time_s": math.nan,
               "overshoot_pct": None, "rejected_frames": 0}
    rep = judge_metrics(metrics, limits, "p")
    assert [r.passed for r in rep.results] == [True, False, False, False, False, True]
    assert not rep.passed
    d = rep.as_dict()
    assert d["limits"][2]["value"] is None and d["passed"] is False
    assert judge_metrics({"rms_error_nm": 0.1}, limits[:1], "p").passed  # bound inclusive
    assert judge_metrics({}, (), "p").passed


@pytest.mark.parametrize("op, value, x, ok", [("<=", 1, 1, True), ("<", 1, 1, False), (">=", 1, 1, True),
                                              (">", 1, 1, False), ("==", 1, 1, True), ("==", 1, 1.0001, False),
                                              ("<=", 1, math.nan, False), (">=", 1, math.inf, True)])
def test_limit_check(op, value, x, ok):
    assert Limit("m", op, float(value)).check(x) is ok


# ------------------------------------------------------------------ plots
def test_plot_run_writes_png(tmp_path):
    t = np.arange(50) * 1e-3
    s = series(t, np.ones(50), np.linspace(0, 1, 50), np.linspace(1, 0, 50))
    out = plot_run(s, tmp_path / "run.png", title="x")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ------------------------------------------------------------------ series from frames
def _frames_with_setpoints(sp_counters: list[int], sp_values: list[float]) -> list[RawFrame]:
    out, t = [], 0
    for n, (c, v) in enumerate(zip(sp_counters, sp_values)):
        for fid, data in (frames.torque_setpoint(CODEC, v, 0.0, 0.0, c),
                          frames.encoder_feedback(CODEC, n, 0, 0, n % 16),
                          frames.motor_command(CODEC, 0.5, n, n % 16)):
            out.append(RawFrame(t, fid, data))
            t += 1
    return out


def _series_of(frs):
    rec = Recording(Path("mem.mcap"), frs, [], {}, {}, None)
    return extract_series(rec, CODEC, rate_hz=5000.0, k_nm_per_rad=300.0, counts_per_rev=2**18)


def test_series_uses_setpoint_in_effect_and_skips_corrupt_frames():
    frs = _frames_with_setpoints([0, 1, 2, 3], [1.0, 2.0, 3.0, 4.0])
    fid, data = frs[3].arbitration_id, frs[3].data  # setpoint 2.0: corrupt it
    frs[3] = RawFrame(frs[3].log_time_ns, fid, bytes([data[0] ^ 0xFF]) + data[1:])
    s = _series_of(frs)
    assert list(s.tau_d_nm) == [1.0, 1.0, 3.0, 4.0]
    assert list(s.tau_m_nm) == [0.5] * 4
    assert list(s.t_s) == pytest.approx([0.0, 2e-4, 4e-4, 6e-4])


def test_series_ignores_setpoints_the_driver_rejected():
    frs = _frames_with_setpoints([0, 0, 1], [1.0, 9.0, 2.0])  # the 9.0 repeats counter 0: REPEATED
    assert list(_series_of(frs).tau_d_nm) == [1.0, 1.0, 2.0]


def test_judge_counts_bad_frames_in_the_recording(tmp_path):
    prof = load_profile("step", overrides=["duration_s=0.05"])
    src = simulate(prof, tmp_path / "a.mcap").path
    rec = read_recording(src)
    enc_id = CODEC.frame_id("EncoderFeedback", 1)
    damaged = tmp_path / "b.mcap"
    with RunWriter(damaged, codec=CODEC, metadata=rec.metadata,
                   attachments={k: ("application/octet-stream", v) for k, v in rec.attachments.items()}) as w:
        n_enc = 0
        for f in rec.frames:
            w.frame(f.log_time_ns, f.arbitration_id, f.data)
            n_enc += f.arbitration_id == enc_id
            if f.arbitration_id == enc_id and n_enc % 50 == 0:
                w.frame(f.log_time_ns, f.arbitration_id, bytes([f.data[0] ^ 1]) + f.data[1:])
        injected = w.frames_written - len(rec.frames)
    assert injected > 0
    m = judge_recording(damaged).metrics
    assert m["bad_frames"] >= injected and m["stale_commands"] == 0


# ------------------------------------------------------------------ chirps that must not pass
CHIRP_LIMITS = load_profile("chirp").limits


def _chirp_limit_results(m):
    rep = judge_metrics(m, tuple(lim for lim in CHIRP_LIMITS if lim.metric in ("bandwidth_hz", "gain_max_db")), "c")
    return {r.limit.metric: r.passed for r in rep.results}


def test_chirp_without_input_energy_has_no_bandwidth_and_fails():
    sig, s = _lag_series(200.0)
    flat = series(s.t_s, np.zeros(s.t_s.size), np.zeros(s.t_s.size))  # the setpoint stream stayed at 0
    m = compute_metrics(flat, sig)
    assert math.isnan(m["bandwidth_hz"]) and m["bandwidth_lower_bound"] is False
    assert math.isnan(m["gain_max_db"]) and math.isnan(m["phase_lag_top_deg"])
    assert _chirp_limit_results(m) == {"bandwidth_hz": False, "gain_max_db": False}
    # the profile's own signal with no amplitude: nothing to measure either (the reference is empty)
    zero = Chirp(amplitude_nm=0.0, f0_hz=0.5, f1_hz=20.0, t1_s=4.0, t0_s=0.0, method="logarithmic")
    assert math.isnan(compute_metrics(flat, zero)["bandwidth_hz"])


def test_chirp_cut_short_has_no_bandwidth():
    sig, s = _lag_series(200.0)
    half = s.t_s < 2.0  # the sweep only reached ~3 Hz
    cut = series(s.t_s[half], s.tau_d_nm[half], s.tau_s_nm[half])
    assert math.isnan(compute_metrics(cut, sig)["bandwidth_hz"])


def _second_order(u: np.ndarray, fs: float, fn_hz: float, zeta: float) -> np.ndarray:
    """y'' + 2 zeta wn y' + wn^2 y = wn^2 u, integrated finely (10 substeps per sample, u held)."""
    wn = 2 * math.pi * fn_hz
    h = 1.0 / fs / 10
    y = np.empty_like(u)
    x0 = x1 = 0.0
    for i, v in enumerate(u):
        y[i] = x0
        for _ in range(10):
            a = wn * wn * (v - x0) - 2 * zeta * wn * x1
            x1 += h * a
            x0 += h * x1
    return y


def test_resonant_loop_reads_full_bandwidth_but_fails_on_peaking():
    sig, s = _lag_series(200.0)
    y = _second_order(s.tau_d_nm, 1000.0, 15.0, 0.2)
    m = compute_metrics(series(s.t_s, s.tau_d_nm, y), sig)
    peak_db = -20 * math.log10(2 * 0.2 * math.sqrt(1 - 0.2**2))  # +8.1 dB at the resonance
    assert m["bandwidth_hz"] == 20.0 and m["bandwidth_lower_bound"] is True  # the old verdict: "20 Hz"
    assert 4.0 < m["gain_max_db"] <= peak_db + 0.5  # band-averaged: below the sharp peak, far above 1.5
    assert _chirp_limit_results(m) == {"bandwidth_hz": True, "gain_max_db": False}


@pytest.mark.parametrize("delay_ms", [0.0, 2.0, 5.0])
def test_top_band_phase_lag_of_a_pure_delay(delay_ms):
    sig, s = _lag_series(200.0)
    fs = 1000.0
    d = int(round(delay_ms * fs / 1000))
    y = np.concatenate([np.zeros(d), s.tau_d_nm[: s.t_s.size - d]])
    m = compute_metrics(series(s.t_s, s.tau_d_nm, y), sig)
    # the top band is [20 / 40**(1/24), 20] Hz = [17.1, 20] Hz: a delay lags 360 f delay there
    assert 360 * 17.1 * delay_ms / 1000 - 0.5 <= m["phase_lag_top_deg"] <= 360 * 20 * delay_ms / 1000 + 0.5


# ------------------------------------------------------------------ Fig. 2 metrics where they are claimed
def test_step_transient_zero_effort_and_steady_state_chatter_by_hand():
    t = np.round(np.arange(12) * 0.1, 10)
    y = np.array([0, 0, 0, 5, 9, 10.5, 10, 10, 10, 10, 10, 10.0])  # settles at 0.6 (2 % band: 9.8..10.2)
    tau_m = np.array([0, 0, 30, 0, 0, 0, -2, 4, -2, 4, -2, 4.0])
    m = compute_metrics(series(t, np.where(t >= 0.2, 10.0, 0.0), y, tau_m), Step(amplitude_nm=10.0, t0_s=0.2))
    assert m["settling_time_s"] == pytest.approx(0.4)
    # transient t in [0.2, 0.6): 30, 0, 0, 0 -> 3 of 4 zero
    assert m["zero_effort_transient_fraction"] == pytest.approx(3 / 4)
    # steady state t >= 0.6: -2, 4, -2, 4, -2, 4 -> mean 1, rms about it 3
    assert m["tau_m_chatter_rms_nm"] == pytest.approx(3.0)
    never = compute_metrics(series(t, np.where(t >= 0.2, 10.0, 0.0), np.zeros(12), tau_m), Step(10.0, 0.2))
    assert math.isnan(never["zero_effort_transient_fraction"]) and math.isnan(never["tau_m_chatter_rms_nm"])


# ------------------------------------------------------------------ setpoint fidelity
def _sp_series(index, values, n_ticks=20):
    s = series(np.arange(n_ticks) * 2e-4, np.zeros(n_ticks), np.zeros(n_ticks))
    return RunSeries(**{**s.__dict__, "setpoint_index": np.asarray(index), "setpoint_tau_d_nm": np.asarray(values, float)})


def test_setpoint_fidelity_and_missing_by_hand():
    sig = Chirp(amplitude_nm=2.0, f0_hz=5.0, f1_hz=20.0, t1_s=1.0)
    k = np.arange(4)
    good = np.round(np.asarray(sig.evaluate(k * 5 * 2e-4)[0]), 3)  # setpoint k at t = k * m * dt, 1 mN m
    kw = dict(duration_s=20 * 2e-4, setpoint_period_ticks=5, dt_s=2e-4)
    m = compute_metrics(_sp_series(k, good), sig, **kw)
    assert m["setpoint_fidelity_max_nm"] <= 0.0005 and m["setpoints_missing"] == 0
    m = compute_metrics(_sp_series(k, np.full(4, good[0])), sig, **kw)  # flat: off by the signal's swing
    assert m["setpoint_fidelity_max_nm"] == pytest.approx(np.max(np.abs(good - good[0])), abs=5e-4)
    assert m["setpoint_fidelity_max_nm"] > 0.1
    m = compute_metrics(_sp_series([0, 2], good[[0, 2]]), sig, **kw)  # 1 and 3 never arrived
    assert m["setpoints_missing"] == 2 and m["setpoints_missing_fraction"] == 0.5
    assert m["setpoint_fidelity_max_nm"] <= 0.0005
    m = compute_metrics(_sp_series([], []), sig, **kw)
    assert math.isnan(m["setpoint_fidelity_max_nm"]) and m["setpoints_missing"] == 4
    rep = judge_metrics(m, load_profile("sine").limits, "x")
    assert {r.limit.metric for r in rep.results if not r.passed} >= {"setpoint_fidelity_max_nm", "setpoints_missing"}


def test_series_numbers_setpoints_by_their_alive_counter():
    frs = _frames_with_setpoints([0, 1, 3, 4, 6], [1.0, 2.0, 4.0, 5.0, 7.0])  # 2 and 5 lost on the bus
    s = _series_of(frs)
    assert list(s.setpoint_index) == [0, 1, 3, 4, 6]
    assert list(s.setpoint_tau_d_nm) == [1.0, 2.0, 4.0, 5.0, 7.0]
    # 3 lost in a row: the driver refuses the next one (out of sequence), the index still counts them
    s = _series_of(_frames_with_setpoints([0, 1, 5, 6], [1.0, 2.0, 6.0, 7.0]))
    assert list(s.setpoint_index) == [0, 1, 6] and list(s.setpoint_tau_d_nm) == [1.0, 2.0, 7.0]


def test_flat_run_rejudged_against_the_shipped_profile_fails(tmp_path):
    """bench sim sine --set setpoint.signal.amplitude_nm=0 tracks its own (flat) stream perfectly; judged
    against the shipped sine, its setpoints are 3 N m off the signal."""
    flat = load_profile("sine", ["duration_s=0.3", "setpoint.signal.amplitude_nm=0"])
    path = simulate(flat, tmp_path / "flat.mcap").path
    assert judge_recording(path).passed
    shipped = load_profile("sine", ["duration_s=0.3"])
    rep = judge_recording(path, profile=shipped)
    failed = {r.limit.metric for r in rep.results if not r.passed}
    assert failed == {"setpoint_fidelity_max_nm"}
    assert rep.metrics["setpoint_fidelity_max_nm"] == pytest.approx(3.0 * math.sin(2 * math.pi * 0.25), abs=1e-3)
