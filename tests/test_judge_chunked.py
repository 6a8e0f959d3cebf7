"""The chunked judge (series walked in chunks, metrics accumulated) equals the whole-series judge.

The reference is the whole series in memory (``recording_series``) through ``compute_metrics``, as the
judge worked before it was chunked. Chunks are small (37 samples, commands held back 5 ticks) so that
chunk boundaries fall inside steps, transients and pushes. Tolerance: counts, maxima, verdicts and
the settling time are equal; sums of squares and means (rms, fractions, chatter) are summed per chunk
in another order than numpy's pairwise sum over the whole array, so they may differ in the last few
bits: relative 1e-9.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.profiles import Step, load_profile
from bench.recording.reader import Recording, stream_recording
from bench.report.accumulate import MetricsAccumulator
from bench.report.judge import (REALTIME_MODES, TIMING_EVENT, SeriesTotals, judge_recording, judge_run,
                                judge_series, realtime_figures, realtime_verdict, recording_chunks,
                                recording_codec, recording_profile, recording_series)
from bench.report.metrics import compute_metrics
from bench.report.plots import PlotSeries
from bench.report.series import RunSeries, join_series
from bench.runner.run import RunOptions, run_on_bus
from bench.sim.offline import simulate
from bench.transport import resolve_bus_config

SHIPPED = ("step", "sine", "chirp", "chirp_ff", "square", "weighted_sine", "hold_push")
SMALL = {"chunk_ticks": 37, "lag_ticks": 5}
REL = 1e-9


def _whole_report(rec):
    """The judge as it was: the whole series, then compute_metrics (and the realtime figures)."""
    prof, codec = recording_profile(rec), recording_codec(rec)
    series = recording_series(rec, prof, codec)
    timing = {}
    for _t, ev in rec.events:
        if ev.get("kind") == TIMING_EVENT:
            timing.update({k: v for k, v in ev.items() if k != "kind"})
    report = judge_series(series, prof, mode=rec.run.get("mode", "unknown"), timing=timing)
    if report.metrics["mode"] in REALTIME_MODES:
        totals = SeriesTotals(len(series.t_s), series.tick0, series.order_misses, series.bad_frames,
                              series.rejected_by_node)
        report.metrics.update(realtime_figures(rec, totals, prof))
        _budget, reason = realtime_verdict(report.metrics, prof, rec.events)
        return report, reason
    return report, None


def _same(a, b) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        if a is None or b is None:
            return a is b
        if math.isnan(a) or math.isnan(b):
            return math.isnan(a) and math.isnan(b)
        return math.isclose(a, b, rel_tol=REL, abs_tol=1e-15)
    return a == b


def _assert_same_judgement(rec, **chunking):
    whole, reason = _whole_report(rec)
    chunked = judge_run(rec, **chunking)
    assert list(chunked.metrics) == list(whole.metrics)
    differ = {k: (whole.metrics[k], chunked.metrics[k]) for k in whole.metrics
              if not _same(whole.metrics[k], chunked.metrics[k])}
    assert not differ
    assert chunked.verdict == (whole.verdict if reason is None else "INVALID")
    assert [r.passed for r in chunked.results] == [r.passed for r in whole.results]
    assert chunked.invalid_reason == reason


class _Recordings(dict):
    """Offline recordings of the shipped profiles, each simulated when first asked for."""

    def __init__(self, root):
        super().__init__()
        self.root = root

    def __missing__(self, name):
        self[name] = simulate(load_profile(name), self.root / f"{name}.mcap").path
        return self[name]


@pytest.fixture(scope="module")
def offline_recordings(tmp_path_factory):
    return _Recordings(tmp_path_factory.mktemp("offline"))


@pytest.mark.parametrize("name", SHIPPED)
def test_chunked_judge_equals_the_whole_series_judge_offline(offline_recordings, name):
    rec = stream_recording(offline_recordings[name])
    _assert_same_judgement(rec, **SMALL)
    _assert_same_judgement(rec)  # the default chunking too


def test_the_joined_chunks_are_the_whole_series(offline_recordings):
    rec = stream_recording(offline_recordings["hold_push"])
    prof, codec = recording_profile(rec), recording_codec(rec)
    chunks = list(recording_chunks(rec, prof, codec, **SMALL))
    assert len(chunks) > 100 and max(c.t_s.size for c in chunks) == 37
    whole, joined = recording_series(rec, prof, codec), join_series(chunks)
    for f in RunSeries.__dataclass_fields__:
        a, b = getattr(whole, f), getattr(joined, f)
        assert np.array_equal(a, b, equal_nan=True) if isinstance(a, np.ndarray) else a == b, f


def test_the_chunk_hook_sees_every_sample_once_in_order(offline_recordings):
    seen = []
    report = judge_recording(offline_recordings["step"], on_chunk=lambda c: seen.append(c.t_s))
    t = np.concatenate(seen)
    assert t.size == report.metrics["samples"] and np.all(np.diff(t) > 0)


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_chunked_judge_equals_the_whole_series_judge_on_the_bus(tmp_path, mode):
    prof = load_profile("step")
    out = tmp_path / f"{mode}.mcap"
    outcome = run_on_bus(prof, RunOptions(bus=resolve_bus_config(), output=out, mode=mode))
    assert outcome.aborted is None or mode == "realtime"
    rec = stream_recording(out)
    # a realtime run's commands may come a few ticks late: they are held back the default lag
    _assert_same_judgement(rec, **(SMALL if mode == "lockstep" else {"chunk_ticks": 37}))


# ------------------------------------------------------------ the accumulators on synthetic series

def _series(t, tau_d, tau_s, tau_m=None, sat=None, truth=None, sp=None) -> RunSeries:
    t = np.asarray(t, float)
    tau_m = np.zeros(t.size) if tau_m is None else np.asarray(tau_m, float)
    tr = [np.asarray(x, float) for x in (truth or ([], [], []))]
    return RunSeries(t_s=t, tau_d_nm=np.asarray(tau_d, float), tau_s_nm=np.asarray(tau_s, float), tau_m_nm=tau_m,
                     active=np.zeros(t.size, bool), saturated=np.zeros(t.size, bool) if sat is None else np.asarray(sat, bool),
                     truth_t_s=tr[0], truth_tau_s_nm=tr[1], truth_tau_d_nm=tr[2], truth_tau_ext_nm=np.zeros(tr[0].size),
                     telemetry_t_s=np.zeros(0), telemetry_tau_s_nm=np.zeros(0), telemetry_v=np.zeros(0),
                     commands_without_encoder=0, source="encoders",
                     setpoint_index=None if sp is None else np.asarray(sp[0], np.int64),
                     setpoint_tau_d_nm=None if sp is None else np.asarray(sp[1], float))


_PER_TICK = ("t_s", "tau_d_nm", "tau_s_nm", "tau_m_nm", "active", "saturated")
_ROWS = ("truth_t_s", "truth_tau_s_nm", "truth_tau_d_nm", "truth_tau_ext_nm", "setpoint_index", "setpoint_tau_d_nm")


def _split(s: RunSeries, size: int) -> list[RunSeries]:
    """``s`` cut into chunks of ``size`` samples; truth rows and setpoints cut ``size`` at a time too
    (the last chunk takes the rest)."""
    starts = list(range(0, max(s.t_s.size, 1), size))
    out = []
    for j, i in enumerate(starts):
        last = j == len(starts) - 1
        rows = slice(i, None if last else i + size)
        fields = {f: getattr(s, f)[i:i + size] for f in _PER_TICK}
        fields.update({f: getattr(s, f)[rows] for f in _ROWS if getattr(s, f) is not None})
        out.append(RunSeries(**{**s.__dict__, **fields}))
    return out


def _chunked(s, signal, size, **kw):
    acc = MetricsAccumulator(signal, n_ticks_bound=kw.pop("bound", s.t_s.size), **kw)
    for c in _split(s, size):
        acc.add(c)
    return acc.result()


def _assert_chunked_equals_whole(s, signal, **kw):
    ref = compute_metrics(s, signal, **{k: v for k, v in kw.items() if k != "bound"})
    for size in range(1, s.t_s.size + 2):
        got = _chunked(s, signal, size, **kw)
        assert list(got) == list(ref), size
        assert all(_same(ref[k], got[k]) for k in ref), (size, {k: (ref[k], got[k]) for k in ref if not _same(ref[k], got[k])})


def test_step_metrics_merge_across_every_chunk_boundary():
    # re-enters the band, leaves it again, then settles: the settling time, the zero-effort share over
    # the transient and the chatter afterwards all depend on where the last excursion ends
    t = np.arange(40) * 0.01
    y = np.where(t < 0.1, 0.0, 10.0) + np.where((t > 0.12) & (t < 0.16), 1.0, 0.0) + np.where(t == 0.22, -0.5, 0.0)
    y[np.isclose(t, 0.22)] = 9.5
    tau_m = np.where(np.arange(40) % 3 == 0, 0.0, 1.0 + 0.01 * np.arange(40))
    tau_m[[5, 24, 30]] = math.nan  # not the sample after the last excursion (23): its side is decided last
    _assert_chunked_equals_whole(_series(t, np.where(t >= 0.1, 10.0, 0.0), y, tau_m), Step(amplitude_nm=10.0, t0_s=0.1))


def test_a_step_that_never_settles_and_one_that_never_leaves_the_band():
    t = np.arange(12) * 0.1
    _assert_chunked_equals_whole(_series(t, np.full(12, 10.0), np.where(t < 1.05, 9.0, 5.0)), Step(10.0, 0.2))
    _assert_chunked_equals_whole(_series(t, np.full(12, 10.0), np.full(12, 10.0)), Step(10.0, 0.2))


def test_the_sample_that_ends_the_transient_falls_on_the_side_floating_point_puts_it():
    # t0 = 0.07, settled from t = 0.7: 0.07 + (0.7 - 0.07) > 0.7, so that sample counts as transient
    t = np.arange(12) * 0.1
    y = np.where(t < 0.65, 5.0, 10.0)
    tau_m = np.array([1.0, 0.0, 1.0, 0.0, 1.0, 1.0, 1.0, 0.0, 2.0, 2.5, 2.0, 3.0])
    s = _series(t, np.full(12, 10.0), y, tau_m)
    assert compute_metrics(s, Step(10.0, 0.07))["zero_effort_transient_fraction"] == pytest.approx(3 / 7)  # 0.1-0.7: 0.1, 0.3, 0.7 zero
    _assert_chunked_equals_whole(s, Step(10.0, 0.07))


def test_p95_and_error_figures_equal_whole_series_ones():
    rng = np.random.default_rng(7)
    n = 233
    err = rng.standard_normal(n) * 0.08
    err[[3, 100, 101]] = [2.0, math.inf, math.nan]
    tau_d = np.zeros(n)
    tau_d[50] = math.nan  # no setpoint in effect: not a sample
    sat = rng.random(n) < 0.2
    tau_m = np.where(rng.random(n) < 0.3, math.nan, rng.standard_normal(n))
    truth = (np.arange(20) * 0.05, rng.standard_normal(20), np.zeros(20))
    _assert_chunked_equals_whole(_series(np.arange(n) * 1e-3, tau_d, err, tau_m, sat, truth), None)


def test_p95_is_exact_from_the_largest_share_or_not_given():
    rng = np.random.default_rng(3)
    s = _series(np.arange(500) * 1e-3, np.zeros(500), rng.standard_normal(500))
    ref = compute_metrics(s, None)["p95_error_nm"]
    for size in (1, 7, 499):
        assert _chunked(s, None, size, bound=500)["p95_error_nm"] == pytest.approx(ref, rel=REL)
        assert _chunked(s, None, size, bound=480)["p95_error_nm"] == pytest.approx(ref, rel=REL)  # 26 kept of 500
    # sized for far fewer samples: the values it interpolates were dropped; no figure rather than a wrong one
    assert math.isnan(_chunked(s, None, 7, bound=100)["p95_error_nm"])


def test_setpoint_fidelity_and_missing_setpoints_merge():
    sig = Step(amplitude_nm=1.0, t0_s=0.05)
    k = [0, 1, 1, 3, 5, 7, 40]  # 2, 4, 6 never came, 1 twice, 40 after the profile
    v = [0.0, 0.0, 0.0, 1.0, 1.0, 0.9, 1.0]
    s = _series(np.arange(40) * 0.01, np.zeros(40), np.zeros(40), sp=(k, v))
    kw = {"duration_s": 0.4, "setpoint_period_ticks": 5, "dt_s": 0.01}
    ref = compute_metrics(s, sig, **kw)
    assert ref["setpoints_missing"] == 3
    for size in (1, 2, 3, 40):
        assert _chunked(s, sig, size, **kw) == ref


def _late_and_early_commands(frames, codec):
    """The frames with some motor commands heard late (after up to 3 more ticks' encoder frames) and
    some early (before the encoder frame they answer), as a realtime recorder may hear them."""
    out, held = [], []  # held: [frames still to pass, frame]
    n_cmd = 0
    for fr in frames:
        name = codec.decode(fr.arbitration_id, fr.data).name if fr.arbitration_id < 0x800 else ""
        if name == "MotorCommand":
            n_cmd += 1
            if n_cmd % 7 == 0:
                held.append([1 + n_cmd % 4, fr])  # late by 1-4 encoder frames
                continue
            if n_cmd % 11 == 0 and out and codec.decode(out[-1].arbitration_id, out[-1].data).name == "EncoderFeedback":
                out.insert(len(out) - 1, fr)  # early: before the encoder frame it answers
                continue
        out.append(fr)
        if name == "EncoderFeedback":
            for h in held:
                h[0] -= 1
            out.extend(h[1] for h in held if h[0] <= 0)
            held = [h for h in held if h[0] > 0]
    return out + [h[1] for h in held]


def test_commands_heard_late_or_early_count_the_same_in_chunks(offline_recordings):
    src = stream_recording(offline_recordings["step"])
    codec = recording_codec(src)
    frames = _late_and_early_commands(list(src.frames), codec)
    rec = Recording(src.path, frames, src.events, src.metadata, src.attachments, None, src.topics)
    whole, _ = _whole_report(rec)
    series = recording_series(rec, recording_profile(rec), codec)
    assert series.order_misses > 50 and whole.metrics["ticks_without_command"] == 0  # late, not lost
    _assert_same_judgement(rec, **SMALL)
    chunks = list(recording_chunks(rec, recording_profile(rec), codec, **SMALL))
    assert sum(c.order_misses for c in chunks) == series.order_misses


def test_a_long_plot_is_decimated_keeping_the_largest_error():
    n = 1000
    t = np.arange(n) * 1e-3
    err = 0.01 * np.sin(t * 50)
    err[617] = 3.0  # one spike
    s = _series(t, np.zeros(n), err, truth=(t[::10], np.zeros(100), np.zeros(100)))
    plot = PlotSeries(max_samples=100)
    for c in _split(s, 37):
        plot.add(c)
    out = plot.series()
    assert out.t_s.size <= 200 and plot.stride > 1
    assert np.all(np.diff(out.t_s) > 0) and 0.617 in out.t_s and np.max(out.tau_s_nm) == 3.0
    short = PlotSeries(max_samples=n)
    for c in _split(s, 37):
        short.add(c)
    assert np.array_equal(short.series().t_s, t)  # within its size: the whole series
