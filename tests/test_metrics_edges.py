"""The judge's metrics at their edges, on series made by hand: empty and NaN inputs, band and window
boundaries, which samples each metric reads, and each metric's exact value where it is simple enough
to derive here.

(Main behaviour: tests/test_report.py. These pin the edges mutation testing found unchecked:
docs/mutation.md.)"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from bench.profiles import Chirp, Step
from bench.report.metrics import (chirp_metrics, compute_metrics, setpoint_metrics, step_effort_metrics,
                                  step_metrics, tracking_gain)
from bench.report.series import RunSeries
from test_report import series as report_series

def series(t, tau_d, tau_s, tau_m=None, saturated=None, truth=None, sp_index=None, sp_values=None) -> RunSeries:
    """tests/test_report.py's hand-made series, with the received setpoint stream too."""
    return dataclasses.replace(
        report_series(t, tau_d, tau_s, tau_m, saturated, truth),
        setpoint_index=None if sp_index is None else np.asarray(sp_index, np.int64),
        setpoint_tau_d_nm=None if sp_values is None else np.asarray(sp_values, float))


CHIRP = Chirp(amplitude_nm=2.0, f0_hz=0.5, f1_hz=20.0, t1_s=4.0, t0_s=0.0, method="logarithmic")
FS = 1000.0


def chirp_run(gain: float = 1.0, n: int = 4000):
    t = np.arange(n) / FS
    u = np.asarray(CHIRP.evaluate(t)[0], float)
    return t, u, gain * u


# ------------------------------------------------------------------ error statistics
def test_error_metrics_of_a_run_without_samples_are_nan():
    m = compute_metrics(series([0.0, 1.0], [math.nan, math.nan], [1.0, 2.0]), None)
    assert m["samples"] == 0 and math.isnan(m["rms_error_nm"]) and math.isnan(m["max_error_nm"])
    assert "p95_error_nm" not in m


def test_true_error_metrics_read_the_truth_series_and_have_no_p95():
    m = compute_metrics(series([0, 1], [0, 0], [0, 0], truth=([0, 1], [0.5, -1.5], [0.0, 0.5])), None)
    assert m["max_true_error_nm"] == pytest.approx(2.0)
    assert m["rms_true_error_nm"] == pytest.approx(math.sqrt((0.25 + 4.0) / 2))
    assert "p95_true_error_nm" not in m and "fraction_below_0p1_true_nm" not in m
    assert "max_true_error_nm" not in compute_metrics(series([0, 1], [0, 0], [0, 0]), None)


def test_infinite_errors_are_left_out_of_the_statistics():
    m = compute_metrics(series([0, 1, 2], [0.0, 0.0, 0.0], [0.5, math.inf, -0.25]), None)
    assert m["max_error_nm"] == pytest.approx(0.5) and m["samples"] == 3


# ------------------------------------------------------------------ steps
T = np.round(np.arange(11) * 0.1, 10)


def test_step_of_zero_amplitude_or_without_samples_after_it_has_no_metrics():
    for m in (step_metrics(T, T, 0.2, 5.0, 5.0), step_metrics(T, T, 2.0, 0.0, 10.0)):
        assert math.isnan(m["settling_time_s"]) and math.isnan(m["overshoot_pct"])


def test_step_band_is_two_percent_inclusive():
    y = np.where(T >= 0.2, 50.0, 0.0)
    y[5] = 51.0  # exactly on the band's edge (2 % of 50 N m = 1 N m): inside
    assert step_metrics(T, y, 0.2, 0.0, 50.0)["settling_time_s"] == 0.0
    y[5] = 51.001
    assert step_metrics(T, y, 0.2, 0.0, 50.0)["settling_time_s"] == pytest.approx(0.4)


def test_a_step_of_1_nm_is_judged():
    y = np.where(T >= 0.2, 1.0, 0.0)
    assert step_metrics(T, y, 0.2, 0.0, 1.0) == {"settling_time_s": 0.0, "overshoot_pct": 0.0}


def test_step_settling_from_an_offset_start_and_overshoot_of_a_step_down():
    y = np.array([4.0, 4.0, 4.0, 7.0, 6.2, 5.9, 6.0, 6.0, 6.0, 6.0, 6.0])  # 4 -> 6 N m at 0.2
    m = step_metrics(T, y, 0.2, 4.0, 6.0)
    assert m["settling_time_s"] == pytest.approx(0.4) and m["overshoot_pct"] == pytest.approx(50.0)
    m = step_metrics(T, 10.0 - y, 0.2, 6.0, 4.0)
    assert m["settling_time_s"] == pytest.approx(0.4) and m["overshoot_pct"] == pytest.approx(50.0)


def test_step_samples_before_the_step_are_not_judged():
    y = np.where(T >= 0.3, 10.0, 0.0)
    y[0] = 50.0  # before the step: no overshoot, no late settling
    assert step_metrics(T, y, 0.3, 0.0, 10.0) == {"settling_time_s": 0.0, "overshoot_pct": 0.0}


def test_step_effort_windows_split_at_settling():
    t = np.round(np.arange(10) * 0.1, 10)
    tau_m = np.array([0.0, 0.0, 5.0, 1.0, 3.0, 1.0, 3.0, math.nan, 3.0, 3.0])
    m = step_effort_metrics(t, tau_m, 0.0, 0.3)  # transient [0, 0.3): 0, 0, 5; steady from 0.3
    assert m["zero_effort_transient_fraction"] == pytest.approx(2 / 3)
    assert m["tau_m_chatter_rms_nm"] == pytest.approx(float(np.std([1.0, 3.0, 1.0, 3.0, 3.0, 3.0])))
    m = step_effort_metrics(t, tau_m, 0.0, 0.0)  # settled at once: no transient
    assert math.isnan(m["zero_effort_transient_fraction"])
    m = step_effort_metrics(t, tau_m, 0.0, 0.8)  # two steady samples: 3, 3 (nan is not a command)
    assert m["tau_m_chatter_rms_nm"] == 0.0 and m["zero_effort_transient_fraction"] == pytest.approx(2 / 7)
    m = step_effort_metrics(t, tau_m, 0.0, 0.9)  # one steady sample only: no chatter figure
    assert math.isnan(m["tau_m_chatter_rms_nm"])
    m = step_effort_metrics(t, tau_m, 0.0, math.nan)
    assert math.isnan(m["tau_m_chatter_rms_nm"]) and math.isnan(m["zero_effort_transient_fraction"])


def test_step_profile_counts_effort_from_the_step_and_saturation_where_commanded():
    t = np.round(np.arange(6) * 0.1, 10)
    y = np.array([0.0, 0.0, 10.0, 10.0, 10.0, 10.0])
    tau_m = [0.0, 0.0, 30.0, 0.0, math.nan, 1.0]
    m = compute_metrics(series(t, np.where(t >= 0.2, 10.0, 0.0), y, tau_m, [1, 0, 1, 0, 0, 1]),
                        Step(amplitude_nm=10.0, t0_s=0.2, offset_nm=0.0))
    assert m["zero_effort_fraction"] == pytest.approx(1 / 3)  # from 0.2: 30, 0, 1 (nan not commanded)
    assert m["saturated_fraction"] == pytest.approx(3 / 5) and m["ticks_without_command"] == 1
    assert m["settling_time_s"] == 0.0


def test_step_with_an_offset_judges_the_step_from_the_offset():
    t = np.round(np.arange(6) * 0.1, 10)
    y = np.array([2.0, 2.0, 12.5, 12.0, 12.0, 12.0])
    m = compute_metrics(series(t, np.where(t >= 0.2, 12.0, 2.0), y), Step(amplitude_nm=10.0, t0_s=0.2, offset_nm=2.0))
    assert m["overshoot_pct"] == pytest.approx(5.0) and m["settling_time_s"] == pytest.approx(0.1)


def test_without_a_signal_effort_is_counted_from_the_start():
    m = compute_metrics(series([0, 1, 2, 3], [0, 0, 0, 0], [0, 0, 0, 0], [0.0, 1.0, 0.0, 0.0]), None)
    assert m["zero_effort_fraction"] == pytest.approx(3 / 4)
    assert "bandwidth_hz" not in m and "settling_time_s" not in m


def test_no_commands_at_all_gives_nan_effort_and_saturation():
    m = compute_metrics(series([0, 1], [0, 0], [0, 0], [math.nan, math.nan]), None)
    assert math.isnan(m["zero_effort_fraction"]) and math.isnan(m["saturated_fraction"])
    assert m["ticks_without_command"] == 2


# ------------------------------------------------------------------ frequency response
def test_tracking_gain_of_a_pure_gain_is_that_gain_in_every_band():
    t, u, y = chirp_run(0.5)
    fc, h = tracking_gain(t, u, y, 0.5, 20.0)
    edges = np.geomspace(0.5, 20.0, 25)
    centres = np.sqrt(edges[:-1] * edges[1:])
    assert 16 < fc.size <= 24 and np.all(np.isin(np.round(fc, 9), np.round(centres, 9)))
    assert fc[-1] == pytest.approx(centres[-1])  # the top band is always there
    assert fc[0] == pytest.approx(centres[0])  # the 0.5 Hz bin, on the first band's lower edge, is in it
    assert np.allclose(h, 0.5, atol=1e-9)


def test_tracking_gain_skips_bands_narrower_than_the_resolution():
    t, u, y = chirp_run()
    n4 = tracking_gain(t, u, y, 0.5, 20.0)[0].size
    t, u, y = chirp_run(n=1000)  # 1 s: 1 Hz resolution, more of the low bands hold no frequency bin
    fc, _h = tracking_gain(t, u, y, 0.5, 20.0)
    assert 0 < fc.size < n4 and fc[0] > 0.9


def test_tracking_gain_needs_one_percent_of_the_reference_energy_in_a_band():
    t, u, y = chirp_run()
    for scale, excited in ((0.1 * 1.0001, True), (0.1 * 0.999, False)):  # energy ratio = scale^2
        _fc, h = tracking_gain(t, scale * u, scale * y, 0.5, 20.0, u_ref=u)
        assert bool(np.isfinite(h).all()) is excited and bool(np.isnan(h).all()) is not excited
    _fc, h = tracking_gain(t, 0 * u, y, 0.5, 20.0)  # no input at all: no gain either
    assert np.isnan(h).all()


def test_chirp_metrics_of_a_pure_gain():
    t, u, y = chirp_run(0.8)
    m = chirp_metrics(t, u, y, CHIRP)
    assert m["gain_max_db"] == pytest.approx(20 * math.log10(0.8)) == pytest.approx(m["gain_min_db"])
    assert m["bandwidth_hz"] == 20.0 and m["bandwidth_lower_bound"] is True
    assert m["phase_lag_top_deg"] == pytest.approx(0.0, abs=1e-6)
    m = chirp_metrics(t, u, 0.7 * u, CHIRP)  # -3.1 dB everywhere: the lowest band is the bandwidth
    assert m["bandwidth_hz"] == pytest.approx(math.sqrt(0.5 * 0.5 * 40 ** (1 / 24))) and not m["bandwidth_lower_bound"]


def test_chirp_metrics_need_16_samples_in_the_sweep():
    t, u, y = chirp_run()
    m = chirp_metrics(t[:15], u[:15], y[:15], CHIRP)
    assert all(math.isnan(m[k]) for k in ("bandwidth_hz", "gain_min_db", "gain_max_db", "phase_lag_top_deg"))
    assert m["bandwidth_lower_bound"] is False


def test_chirp_metrics_read_only_the_sweep_window():
    sig = Chirp(amplitude_nm=2.0, f0_hz=0.5, f1_hz=20.0, t1_s=4.0, t0_s=1.0, method="logarithmic")
    t = np.arange(5000) / FS
    u = np.asarray(sig.evaluate(t)[0], float)
    y = u.copy()
    y[t < 1.0] = 100.0  # before the sweep: not read
    y[t > 4.0] = -100.0  # after it: not read
    m = chirp_metrics(t, u, y, sig)
    assert m["gain_max_db"] == pytest.approx(0.0, abs=1e-9) and m["bandwidth_lower_bound"] is True


def test_top_band_lag_wraps_into_plus_minus_180_degrees():
    t, u, _y = chirp_run()
    m = chirp_metrics(t, u, -u, CHIRP)  # inverted: 180 degrees, reported as -180
    assert m["phase_lag_top_deg"] == pytest.approx(-180.0, abs=1e-6)


def test_chirp_metrics_are_computed_on_samples_with_a_setpoint_only():
    t, u, y = chirp_run(0.9)
    u2 = u.copy()
    u2[:10] = math.nan  # no setpoint yet: left out
    m = compute_metrics(series(t, u2, y), CHIRP)
    assert m["gain_max_db"] == pytest.approx(20 * math.log10(0.9), abs=1e-3)


# ------------------------------------------------------------------ setpoint fidelity
def test_setpoint_metrics_need_an_index_and_a_setpoint_period():
    s = series(np.arange(10) * 0.01, np.zeros(10), np.zeros(10))
    assert setpoint_metrics(s, CHIRP, 5, 0.01, 10) == {}
    s = series(np.arange(10) * 0.01, np.zeros(10), np.zeros(10), sp_index=[0], sp_values=[0.0])
    assert setpoint_metrics(s, CHIRP, 5, 0.01, 0) == {}
    assert "setpoint_fidelity_max_nm" not in compute_metrics(s, CHIRP)  # no period given: not checked


def test_setpoints_outside_the_run_are_not_judged_and_duplicates_count_once():
    sig = Step(amplitude_nm=10.0, t0_s=0.02)
    s = series(np.arange(10) * 0.01, np.zeros(10), np.zeros(10),
               sp_index=[-1, 0, 0, 1, 2, 2], sp_values=[99.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    m = setpoint_metrics(s, sig, 5, 0.01, 10)  # 2 setpoints: k = 0 (t 0) and 1 (t 0.05)
    assert m["setpoints_missing"] == 0 and m["setpoints_missing_fraction"] == 0.0
    assert m["setpoint_fidelity_max_nm"] == pytest.approx(10.0)  # k = 1 is at t = 0.05: 10 N m expected
    s = series(np.arange(10) * 0.01, np.zeros(10), np.zeros(10), sp_index=[5, -2], sp_values=[1.0, 1.0])
    m = setpoint_metrics(s, sig, 5, 0.01, 10)
    assert math.isnan(m["setpoint_fidelity_max_nm"]) and m["setpoints_missing"] == 2
    assert m["setpoints_missing_fraction"] == 1.0


def test_setpoint_fidelity_compares_with_the_signal_clipped_to_the_frame():
    sig = Step(amplitude_nm=40.0, t0_s=0.0)  # beyond the TauD field: the bench sends 32.767
    s = series(np.arange(4) * 0.01, np.zeros(4), np.zeros(4), sp_index=[0, 1], sp_values=[32.767, 32.767])
    m = setpoint_metrics(s, sig, 2, 0.01, 4)
    assert m["setpoint_fidelity_max_nm"] == pytest.approx(0.0, abs=1e-12)
    neg = Step(amplitude_nm=-40.0, t0_s=0.0)
    s = series(np.arange(4) * 0.01, np.zeros(4), np.zeros(4), sp_index=[0, 1], sp_values=[-32.767, -32.767])
    assert setpoint_metrics(s, neg, 2, 0.01, 4)["setpoint_fidelity_max_nm"] == pytest.approx(0.0, abs=1e-12)


def test_setpoint_count_rounds_up_a_partial_period():
    s = series(np.arange(11) * 0.01, np.zeros(11), np.zeros(11), sp_index=[0, 1], sp_values=[0.0, 0.0])
    m = setpoint_metrics(s, Step(amplitude_nm=0.0, t0_s=0.0), 5, 0.01, 11)  # 11 ticks: 3 setpoints
    assert m["setpoints_missing"] == 1 and m["setpoints_missing_fraction"] == pytest.approx(1 / 3)


def test_compute_metrics_checks_setpoints_over_the_duration_given():
    s = series(np.arange(10) * 0.01, np.zeros(10), np.zeros(10), sp_index=[0, 1], sp_values=[0.0, 0.0])
    sig = Step(amplitude_nm=0.0, t0_s=0.0)
    m = compute_metrics(s, sig, duration_s=0.1, setpoint_period_ticks=5, dt_s=0.01)
    assert m["setpoints_missing"] == 0
    m = compute_metrics(s, sig, duration_s=0.2, setpoint_period_ticks=5, dt_s=0.01)
    assert m["setpoints_missing"] == 2


# ------------------------------------------------------------------ bands, windows and edges of the sweep
def test_a_band_without_input_is_nan_and_the_bands_after_it_are_still_measured():
    t, u, _y = chirp_run()
    s = np.sin(2 * math.pi * 1.0 * t)  # energy around 1 Hz only; the profile's chirp everywhere
    fc, h = tracking_gain(t, s, s, 0.5, 20.0, u_ref=u)
    measured = np.isfinite(h)
    assert fc.size == tracking_gain(t, u, u, 0.5, 20.0)[0].size  # every band is there
    assert np.isnan(h[0]) and measured.any()  # a band without input, then measured ones
    assert np.allclose(np.abs(h[measured]), 1.0) and np.all(np.abs(np.log(fc[measured])) < math.log(1.5))


def test_a_reference_without_energy_in_a_band_gives_no_gain_there():
    t, u, y = chirp_run()
    _fc, h = tracking_gain(t, u, y, 0.5, 20.0, u_ref=np.zeros_like(u))
    assert np.isnan(h).all()


def test_a_tiny_chirp_is_still_measured_against_itself():
    t, u, _y = chirp_run()
    _fc, h = tracking_gain(t, 1e-4 * u, 1e-4 * u, 0.5, 20.0, u_ref=1e-4 * u)  # band energies below 1
    assert np.allclose(h, 1.0)


def test_a_stream_with_less_than_1_percent_of_the_profiles_energy_has_no_bandwidth():
    t, u, _y = chirp_run()
    m = chirp_metrics(t, 0.05 * u, 0.05 * u, CHIRP)  # 0.25 % of the energy: a broken stream
    assert math.isnan(m["bandwidth_hz"]) and math.isnan(m["gain_max_db"])
    assert chirp_metrics(t, 0.2 * u, 0.2 * u, CHIRP)["bandwidth_hz"] == 20.0  # 4 %: measured


def test_phase_lag_is_reported_whenever_the_top_band_is_excited():
    t, _u, _y = chirp_run()
    top = np.sin(2 * math.pi * 18.5 * t)  # the bands below: no input
    m = chirp_metrics(t, top, top, CHIRP)
    assert math.isnan(m["bandwidth_hz"]) and m["phase_lag_top_deg"] == pytest.approx(0.0, abs=1e-6)


def test_phase_lag_of_a_chirp_of_amplitude_1():
    one = Chirp(amplitude_nm=1.0, f0_hz=0.5, f1_hz=20.0, t1_s=4.0, t0_s=0.0, method="logarithmic")
    t = np.arange(4000) / FS
    u = np.asarray(one.evaluate(t)[0], float)
    assert chirp_metrics(t, u, u, one)["phase_lag_top_deg"] == pytest.approx(0.0, abs=1e-6)


def test_phase_lag_of_a_delay_is_read_at_the_top_bands_centre():
    t, u, _y = chirp_run()
    d = 5
    y = np.concatenate([np.zeros(d), u[:-d]])
    centre = math.sqrt(20.0 * 20.0 / 40 ** (1 / 24))  # 18.52 Hz
    assert chirp_metrics(t, u, y, CHIRP)["phase_lag_top_deg"] == pytest.approx(360 * centre * d / FS, abs=0.3)


def _cut_at(f_hz: float):
    n = int(4.0 * math.log(f_hz / 0.5) / math.log(40.0) * FS)
    t, u, y = chirp_run(n=n)
    return t, u, y, float(CHIRP.instantaneous_freq_hz(t[-1]))


def test_a_record_that_reached_the_top_bands_lower_edge_has_every_band():
    t, u, y, f_end = _cut_at(17.18)
    edge = 20.0 / 40 ** (1 / 24)  # 17.15 Hz
    assert edge < f_end < edge * 1.003
    assert chirp_metrics(t, u, y, CHIRP)["bandwidth_hz"] == 20.0
    t, u, y, f_end = _cut_at(16.5)  # short of it: the top band is unmeasured
    assert f_end < edge and math.isnan(chirp_metrics(t, u, y, CHIRP)["bandwidth_hz"])


def _spiked(index: int):
    sig = Chirp(amplitude_nm=2.0, f0_hz=0.5, f1_hz=20.0, t1_s=4.0, t0_s=1.0, method="logarithmic")
    t = np.arange(5001) / FS
    u = np.asarray(sig.evaluate(t)[0], float)
    y = u.copy()
    y[index] += 50.0
    return chirp_metrics(t, u, y, sig)["gain_max_db"]


def test_the_sweep_window_includes_its_two_ends():
    assert abs(_spiked(1000)) > 1e-7 and abs(_spiked(4000)) > 1e-7  # t = 1.0 and 4.0 s: judged
    assert abs(_spiked(999)) < 1e-9 and abs(_spiked(4001)) < 1e-9  # just outside: not read


class _NoT0:
    """A chirp-like signal without ``t0_s`` (the judge takes any object with the chirp's fields)."""

    def __init__(self, c: Chirp) -> None:
        self._c = c
        self.f0_hz, self.f1_hz, self.t1_s = c.f0_hz, c.f1_hz, c.t1_s
        self.amplitude_nm, self.offset_nm = c.amplitude_nm, c.offset_nm

    def evaluate(self, t):
        return self._c.evaluate(t)

    def instantaneous_freq_hz(self, t):
        return self._c.instantaneous_freq_hz(t)


def test_a_signal_without_t0_sweeps_from_time_zero():
    t, u, y = chirp_run()
    y = y.copy()
    y[200] += 50.0  # at 0.2 s: inside a sweep that starts at 0
    m = chirp_metrics(t, u, y, _NoT0(CHIRP))
    assert m == chirp_metrics(t, u, y, CHIRP) and abs(m["gain_max_db"]) > 1e-7


# ------------------------------------------------------------------ what compute_metrics reads
def test_setpoint_checks_need_period_step_and_duration_together():
    s = series(np.arange(10) * 0.01, np.zeros(10), np.zeros(10), sp_index=[0, 1], sp_values=[0.0, 0.0])
    sig = Step(amplitude_nm=0.0, t0_s=0.0)
    for kw in ({"duration_s": 0.1}, {"setpoint_period_ticks": 5}, {"dt_s": 0.01},
               {"duration_s": 0.1, "dt_s": 0.01}, {"setpoint_period_ticks": 5, "duration_s": 0.1}):
        assert "setpoints_missing" not in compute_metrics(s, sig, **kw), kw


def test_effort_of_a_non_step_signal_is_counted_from_time_zero_whatever_its_t0():
    sig = Chirp(amplitude_nm=2.0, f0_hz=5.0, f1_hz=20.0, t1_s=1.0, t0_s=0.5)
    m = compute_metrics(series([0.0, 0.25, 0.5, 0.75], [0.0] * 4, [0.0] * 4, [0.0, 0.0, 1.0, 1.0]), sig)
    assert m["zero_effort_fraction"] == 0.5


class _BareStep:
    """A step-like signal with only type and amplitude (no t0_s, no offset_nm): a step at 0 from 0."""

    type = "step"
    amplitude_nm = 10.0

    def evaluate(self, t):
        return Step(amplitude_nm=10.0).evaluate(t)


def test_a_step_signal_without_t0_or_offset_steps_at_zero_from_zero():
    t = np.round(np.arange(6) * 0.1, 10)
    y = np.array([5.0, 11.0, 10.0, 10.0, 10.0, 10.0])
    tau_m = [0.0, 1.0, 0.0, 0.0, 0.0, 0.0]
    m = compute_metrics(series(t, np.full(6, 10.0), y, tau_m), _BareStep())
    ref = compute_metrics(series(t, np.full(6, 10.0), y, tau_m), Step(amplitude_nm=10.0, t0_s=0.0, offset_nm=0.0))
    assert m == ref
    assert m["settling_time_s"] == pytest.approx(0.2) and m["overshoot_pct"] == pytest.approx(10.0)
    assert m["zero_effort_fraction"] == pytest.approx(5 / 6)


def test_top_band_lag_is_fitted_over_the_whole_top_band_of_the_24():
    # y lags u by 90 degrees above 17.25 Hz (the top band of 25) and follows it below: the ~7 samples
    # between 17.15 Hz (the top band's lower edge) and 17.25 Hz pull the fitted lag below 90 degrees
    t, u, _y = chirp_run()
    f = np.asarray(CHIRP.instantaneous_freq_hz(t))
    tau, tau_dot, _ = CHIRP.evaluate(t)
    lagged = -np.asarray(tau_dot) / (2.0 * math.pi * f)  # a sin(phi - 90 deg) = -a cos(phi)
    y = np.where(f >= 20.0 / 40 ** (1 / 25), lagged, u)
    assert np.sum((f >= 20.0 / 40 ** (1 / 24)) & (f < 20.0 / 40 ** (1 / 25))) >= 5
    lag = chirp_metrics(t, u, y, CHIRP)["phase_lag_top_deg"]
    assert 80.0 < lag < 89.0


@pytest.mark.parametrize("f_lo, f_hi, bands", [(16.0, 16.5, 1), (15.5, 16.0, 0)], ids=["on_lower_edge", "on_upper_edge"])
def test_a_band_holds_a_bin_on_its_lower_edge_but_not_one_on_its_upper_edge(f_lo, f_hi, bands):
    # 1024 samples at 1024 Hz: the bins are exactly 0, 1, 2, ... Hz, and a band's ends are its f_lo, f_hi
    t = np.arange(1024) / 1024.0
    u = np.sin(2 * math.pi * 16.0 * t)
    fc, h = tracking_gain(t, u, 2.0 * u, f_lo, f_hi, n_bands=1)
    assert fc.size == bands
    if bands:
        assert abs(h[0]) == pytest.approx(2.0)
