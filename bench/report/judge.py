"""Judge a recording: metrics from its frames, pass/fail per limit of its profile, optional plot.

Everything comes from the recording alone: the profile and the DBC are read from its attachments, so
any run can be re-judged later, even after the profile or the DBC in the repo changed.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench.errors import ProtocolError, RecordingError
from bench.profiles import Limit, Profile, load_profile_text
from bench.protocol import Codec
from bench.recording.amend import add_metrics
from bench.recording.loop_topics import LOOP_TOPIC, LoopTopicWriter, bucket_ticks
from bench.recording.metadata import DBC_ATTACHMENT, PROFILE_ATTACHMENT
from bench.recording.reader import Recording, StreamedFrames, stream_recording
from bench.recording.writer import CAPTURE_TOPIC, RAW_TOPIC, RunWriter
from bench.report.accumulate import MetricsAccumulator, SeriesTotals
from bench.report.metrics import compute_metrics
from bench.report.plots import PlotSeries, plot_run
from bench.report.series import CHUNK_TICKS, LAG_TICKS, RunSeries, iter_series, join_series

TIMING_EVENT = "timing"
#: realtime runs (see bench/runner/run.py): a loop gap of a node (``process``, ``t_run_s`` from the
#: profile's start, ``duration_s``); the plant's missed ticks (``ranges`` of [first tick, count]);
#: how many setpoints were sent before the profile's own (``skip_setpoints``); a run that broke its
#: real-time contract in a way that ended it (``reason``)
STALL_EVENT = "host_stall"
MISSES_EVENT = "deadline_misses"
PROFILE_START_EVENT = "profile_start"
INVALID_EVENT = "run_invalid"
#: how many stalls a report lists (the longest; the recording has every one as an event)
STALLS_LISTED = 50
#: runs whose verdict needs the rig to have kept real time; offline and lockstep never do
REALTIME_MODES = ("realtime", "attached")
#: Implicit on every run: a recording that misses part of the profile (cut off, aborted) cannot pass.
#: (A realtime run may skip a few ticks when the host stalls the plant: that is measured, not a cut.)
COVERAGE_LIMIT = Limit("coverage", ">=", 0.95)


@dataclass(frozen=True)
class LimitResult:
    """One limit, the measured value, and whether it held."""

    limit: Limit
    value: float
    passed: bool


@dataclass(frozen=True)
class Report:
    """Metrics and verdicts of one run."""

    profile: str
    metrics: dict[str, Any]
    results: tuple[LimitResult, ...]
    #: the run's real-time contract (realtime and attached runs), see :func:`realtime_verdict`
    budget: tuple[LimitResult, ...] = ()
    invalid_reason: str | None = None

    @property
    def passed(self) -> bool:
        """True when every limit holds (a run without limits passes)."""
        return all(r.passed for r in self.results)

    @property
    def valid(self) -> bool:
        """False when the rig broke its real-time contract: the limits say nothing then."""
        return self.invalid_reason is None

    @property
    def verdict(self) -> str:
        """``PASS``, ``FAIL`` or ``INVALID`` (a realtime run that did not keep real time)."""
        if not self.valid:
            return "INVALID"
        return "PASS" if self.passed else "FAIL"

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form (``bench sim --json`` / ``bench report --json``)."""
        return {
            "profile": self.profile,
            "verdict": self.verdict,
            "passed": self.passed,
            "invalid_reason": self.invalid_reason,
            "metrics": {k: _jsonable(v) for k, v in self.metrics.items()},
            "limits": [_limit_dict(r) for r in self.results],
            "realtime_budget": [_limit_dict(r) for r in self.budget],
        }


def _limit_dict(r: LimitResult) -> dict[str, Any]:
    return {"metric": r.limit.metric, "op": r.limit.op, "limit": r.limit.value,
            "value": _jsonable(r.value), "passed": r.passed}


def _jsonable(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def judge_metrics(metrics: dict[str, Any], limits: tuple[Limit, ...], profile: str) -> Report:
    """Apply the limits to the metrics (a metric that is missing or NaN fails its limit)."""
    results = []
    for lim in limits:
        val = metrics.get(lim.metric, math.nan)
        val = math.nan if val is None else float(val)
        results.append(LimitResult(lim, val, lim.check(val)))
    return Report(profile, metrics, tuple(results))


def recording_profile(rec: Recording) -> Profile:
    """The profile a recording was made with (from its attachment)."""
    blob = rec.attachments.get(PROFILE_ATTACHMENT)
    if blob is None:
        raise RecordingError(f"{rec.path}: no {PROFILE_ATTACHMENT} attachment; not a bench recording")
    return load_profile_text(_text(rec, PROFILE_ATTACHMENT, blob), source=f"{rec.path}:{PROFILE_ATTACHMENT}")


def recording_codec(rec: Recording) -> Codec:
    """The codec of the DBC a recording was made with (from its attachment)."""
    blob = rec.attachments.get(DBC_ATTACHMENT)
    if blob is None:
        raise RecordingError(f"{rec.path}: no {DBC_ATTACHMENT} attachment; not a bench recording")
    return Codec.from_string(_text(rec, DBC_ATTACHMENT, blob), source=f"{rec.path}:{DBC_ATTACHMENT}")


def _text(rec: Recording, name: str, blob: bytes) -> str:
    try:
        return blob.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise RecordingError(f"{rec.path}: attachment {name} is not UTF-8 text ({exc.reason} at byte {exc.start})") from exc


def recording_series(rec: Recording, profile: Profile, codec: Codec) -> RunSeries:
    """Per-tick series of a recording (the whole run in memory; the judge walks :func:`recording_chunks`)."""
    return join_series(list(recording_chunks(rec, profile, codec)))


def recording_chunks(rec: Recording, profile: Profile, codec: Codec, *, chunk_ticks: int = CHUNK_TICKS,
                     lag_ticks: int = LAG_TICKS) -> Iterator[RunSeries]:
    """The recording's per-tick series in chunks of at most ``chunk_ticks`` samples (:func:`iter_series`)."""
    lockstep = rec.run.get("mode") in ("offline", "lockstep")
    return iter_series(
        rec.frames,
        codec,
        rate_hz=profile.controller.rate_hz,
        k_nm_per_rad=profile.controller.model.k_nm_per_rad,
        counts_per_rev=profile.rig.encoders.counts_per_rev,
        duration_s=profile.duration_s,
        setpoint_period_ticks=profile.setpoint_decimation if lockstep else None,
        feedforward_period_ticks=profile.setpoint_decimation if profile.controller.feedforward else None,
        chunk_ticks=chunk_ticks,
        lag_ticks=lag_ticks,
    )


#: called with each chunk of the judged series, in order, while a recording is judged (e.g. to write
#: per-tick topics from it)
ChunkHook = Callable[[RunSeries], None]


def judge_recording(path: str | Path, *, png: str | Path | None = None, profile: Profile | None = None,
                    on_chunk: ChunkHook | None = None) -> Report:
    """Judge one recording against its profile's limits; write the plot to ``png`` if given.

    ``profile``: judge against this profile (its signal and limits) instead of the attached one, e.g.
    to check that a run recorded with a modified profile did follow the shipped one."""
    return judge_run(stream_recording(path), png=png, profile=profile, on_chunk=on_chunk)


def judge_run(rec: Recording, *, png: str | Path | None = None, profile: Profile | None = None,
              on_chunk: ChunkHook | None = None, chunk_ticks: int = CHUNK_TICKS,
              lag_ticks: int = LAG_TICKS) -> Report:
    """Judge a recording (read from a file, or the frames a run just recorded), its series walked in
    chunks: memory stays flat with the run's length (:mod:`bench.report.accumulate`). ``on_chunk``
    sees every chunk of the series; the plot decimates a run longer than ``PLOT_SAMPLES`` samples."""
    profile = profile or recording_profile(rec)
    codec = recording_codec(rec)
    acc = MetricsAccumulator(profile.setpoint.signal, duration_s=profile.duration_s,
                             setpoint_period_ticks=profile.setpoint_decimation, dt_s=profile.controller.dt_s,
                             n_ticks_bound=profile.n_ticks)
    plot = PlotSeries() if png is not None else None
    for chunk in recording_chunks(rec, profile, codec, chunk_ticks=chunk_ticks, lag_ticks=lag_ticks):
        acc.add(chunk)
        if plot is not None:
            plot.add(chunk)
        if on_chunk is not None:
            on_chunk(chunk)
    timing: dict[str, Any] = {}
    for _t, ev in rec.events:
        if ev.get("kind") == TIMING_EVENT:
            timing.update({k: v for k, v in ev.items() if k != "kind"})
    report = finish_report(acc.result(), acc.totals, profile, mode=rec.run.get("mode", "unknown"), timing=timing)
    metrics = report.metrics
    if plot is not None:
        plot_run(plot.series(), png,
                 title=f"{profile.name} ({metrics['mode']}, 1/eps = {profile.controller.eps_inv:g})")
    if metrics["mode"] not in REALTIME_MODES:
        return report
    metrics.update(realtime_figures(rec, acc.totals, profile))
    budget, reason = realtime_verdict(metrics, profile, rec.events)
    return Report(report.profile, metrics, report.results, budget, reason)


def judge_series(series: RunSeries, profile: Profile, *, mode: str,
                 timing: dict[str, Any] | None = None) -> Report:
    """A run's metrics from its whole series and the verdict on its profile's limits (the coverage
    limit included): the batch's finishing step (:mod:`bench.sim.batch`), and the reference the
    chunked judge (:func:`judge_run`) equals.

    ``timing``: the run's timing figures (the ``timing`` event of a recording), merged into the metrics.
    """
    metrics = compute_metrics(series, profile.setpoint.signal, duration_s=profile.duration_s,
                              setpoint_period_ticks=profile.setpoint_decimation, dt_s=profile.controller.dt_s)
    totals = SeriesTotals(int(len(series.t_s)), series.tick0, series.order_misses, series.bad_frames,
                          series.rejected_by_node)
    return finish_report(metrics, totals, profile, mode=mode, timing=timing)


def finish_report(metrics: dict[str, Any], totals: SeriesTotals, profile: Profile, *, mode: str,
                  timing: dict[str, Any] | None = None) -> Report:
    """The metrics with the run's timing, frame counts, mode and coverage, judged on the limits."""
    metrics.update(timing or {})
    metrics.update(frame_counts(totals, metrics))
    metrics["mode"] = mode
    # the share of the profile's duration the recording covers (a cut-off or aborted run falls short)
    metrics["coverage"] = min(1.0, totals.n_samples / profile.n_ticks) if profile.n_ticks else 0.0
    return judge_metrics(metrics, profile.limits + (COVERAGE_LIMIT,), profile.name)


def frame_counts(series: SeriesTotals | RunSeries, timing: dict[str, Any]) -> dict[str, Any]:
    """``bad_frames``: frames refused as corrupt (E2E, length, sequence, decoding, values) by a node or
    seen corrupt on the bus: 0 in a clean run. ``stale_commands``: intact motor commands that came
    after their tick (a realtime run's late answers). The children's own split (in the timing event)
    is used when the run has one; otherwise the nodes' last heartbeats (RejectedFrames, both kinds)."""
    node_rejected = sum((series.rejected_by_node or {}).values())
    stale = timing.get("stale_commands")
    if "driver_bad_frames" in timing and "plant_bad_frames" in timing:
        node_bad = int(timing["plant_bad_frames"]) + int(timing["driver_bad_frames"])
    else:
        node_bad = node_rejected - int(stale or 0)
    return {"bad_frames": max(node_bad, series.bad_frames), "bad_frames_on_bus": series.bad_frames,
            "stale_commands": int(stale or 0)}


def realtime_figures(rec: Recording, series: SeriesTotals, profile: Profile) -> dict[str, Any]:
    """The run's real-time figures over its judged window, from the recording's events.

    ``deadline_miss_pct``: share of the judged ticks whose command the plant had not received when
    the next tick began (the plant's own accounting; without it, as heard on the bus: the command
    recorded after the next tick's encoder frame). ``host_stalls`` / ``host_stall_s`` /
    ``host_stall_pct`` / ``longest_host_stall_s``: loop gaps of the rig's processes longer than one
    period, from the profile's start to the end of the stream (count and time summed over the
    processes; the share is that of the most stalled process).
    """
    n = int(series.n_samples)
    out: dict[str, Any] = {}
    ranges = None
    window_s = math.nan
    stalls = []
    for _t, ev in rec.events:
        kind = ev.get("kind")
        if kind == MISSES_EVENT:
            ranges = ev.get("ranges") or []
        elif kind == STALL_EVENT:
            stalls.append(ev)
        elif kind == TIMING_EVENT and ev.get("stream_s") is not None:
            window_s = float(ev["stream_s"])
    if ranges is not None and n:
        lo = series.tick0
        missed = sum(max(0, min(a + c, lo + n) - max(a, lo)) for a, c in ranges)
        out["deadline_miss_pct"] = 100.0 * missed / n
        out["deadline_source"] = "plant"
    elif n > 1:
        out["deadline_miss_pct"] = 100.0 * series.order_misses / (n - 1)
        out["deadline_source"] = "bus"
    if not math.isfinite(window_s):
        window_s = profile.duration_s
    judged = [ev for ev in stalls if float(ev["t_run_s"]) + float(ev["duration_s"]) > 0.0
              and float(ev["t_run_s"]) < window_s]
    total = sum(float(ev["duration_s"]) for ev in judged)
    per_process: dict[str, float] = {}
    for ev in judged:
        per_process[str(ev.get("process"))] = per_process.get(str(ev.get("process")), 0.0) + float(ev["duration_s"])
    out["host_stalls"] = len(judged)
    out["host_stall_s"] = total
    # the share of the window the most stalled process lost
    out["host_stall_pct"] = (100.0 * max(per_process.values(), default=0.0) / window_s if window_s > 0
                             else math.nan)
    # each stall with its time and process (the longest STALLS_LISTED, in time order; all are events)
    longest = sorted(judged, key=lambda ev: float(ev["duration_s"]), reverse=True)[:STALLS_LISTED]
    out["stalls"] = [{"process": ev.get("process"), "t_run_s": float(ev["t_run_s"]),
                      "duration_s": float(ev["duration_s"])} for ev in sorted(longest, key=lambda ev: ev["t_run_s"])]
    worst = longest[0] if longest else None
    out["longest_host_stall_s"] = float(worst["duration_s"]) if worst is not None else 0.0
    if worst is not None:
        out["worst_host_stall"] = {"process": worst.get("process"), "t_run_s": float(worst["t_run_s"]),
                                   "duration_s": float(worst["duration_s"])}
    return out


def describe_stall(stall: dict[str, Any] | None) -> str:
    """``motor-driver stalled 4.2 ms at t = 1.234 s`` (or that there was none)."""
    if not stall:
        return "no host stall"
    return (f"{stall.get('process', '?')} stalled {1e3 * float(stall['duration_s']):.1f} ms at "
            f"t = {float(stall['t_run_s']):.3f} s")


def realtime_verdict(metrics: dict[str, Any], profile: Profile,
                     events: list[tuple[int, dict[str, Any]]] = ()) -> tuple[tuple[LimitResult, ...], str | None]:
    """The profile's real-time budget applied to a realtime run's figures, and why the run is INVALID
    (None: it kept real time). A figure the run could not measure (an attached rig's stalls) is not
    judged; a ``run_invalid`` event (a watchdog that tripped because the rig stalled) is final."""
    results = []
    for lim in profile.realtime_budget:
        val = metrics.get(lim.metric)
        if val is None:
            continue
        results.append(LimitResult(lim, float(val), lim.check(val)))
    worst = describe_stall(metrics.get("worst_host_stall"))
    for _t, ev in events:
        if ev.get("kind") == INVALID_EVENT:
            return tuple(results), str(ev.get("reason", "the rig broke its real-time contract"))
    broken = [r for r in results if not r.passed]
    if not broken:
        return tuple(results), None
    what = "; ".join(f"{r.limit.metric} {_fmt(r.value)} (budget {r.limit.op} {r.limit.value:g})" for r in broken)
    return tuple(results), f"real-time contract broken: {what}; worst: {worst}"


def _fmt(v: float) -> str:
    return f"{v:.4g}"


def judge_and_close(writer: RunWriter, metadata: dict, attachments: dict, *,
                    png: str | Path | None = None, on_chunk: ChunkHook | None = None) -> Report:
    """Judge what ``writer`` recorded, read back from its file (flushed, still open: nothing of the
    run is kept in memory), write the judged ticks as ``/loop/tick`` and the report into ``/metrics``,
    close the file."""
    report = None
    try:
        if writer.path is None:
            raise RecordingError("judge_and_close: the writer records to a stream, not a file: nothing to read back")
        writer.flush()
        topic = CAPTURE_TOPIC if writer.capture_frames else RAW_TOPIC
        rec = Recording(writer.path, StreamedFrames(writer.path, topic), writer.kept_events, metadata,  # type: ignore[arg-type]
                        {k: v[1] for k, v in attachments.items()}, None)
        # the loop topic's rows are kept until the judge has read the file: written now, they would
        # land in the file the judge is reading
        report, loop = _judge_with_loop_rows(rec, png, on_chunk)
        loop.drain_into(writer.mcap_writer)
    finally:
        writer.close(report.as_dict() if report is not None else None)
    return report


def judge_and_amend(path: str | Path, *, png: str | Path | None = None, with_metrics: bool = True) -> Report:
    """Judge a finished recording, then rewrite it with the report in ``/metrics`` (unless not
    ``with_metrics``: a recovered recording) and the judged ticks as ``/loop/tick`` (a bus run: its
    recording is finished first, judged after)."""
    report, loop = _judge_with_loop_rows(stream_recording(path), png, None)
    add_metrics(path, report.as_dict() if with_metrics else None, more=loop.drain_into,
                replace_topics=(LOOP_TOPIC,))
    return report


def _judge_with_loop_rows(rec: Recording, png: str | Path | None,
                          on_chunk: ChunkHook | None) -> tuple[Report, LoopTopicWriter]:
    """Judge ``rec`` chunk by chunk, keeping the ``/loop/tick`` rows of its judged ticks (decimated:
    bounded whatever the run's length) for the caller to write."""
    profile = recording_profile(rec)
    rate_hz = profile.controller.rate_hz
    loop = LoopTopicWriter(None, bucket=bucket_ticks(rate_hz, n_ticks=profile.n_ticks), time_scale=_pace(rec, rate_hz))
    first = [True]

    def hook(chunk: RunSeries) -> None:
        if first[0] and len(chunk.t_s):
            first[0] = False
            if chunk.log_ns is None:  # a series from the driver's telemetry: its ticks from the first one's time
                loop.t0_ns = first_tick_ns(rec, chunk)
        loop.write(chunk)
        if on_chunk is not None:
            on_chunk(chunk)

    report = judge_run(rec, png=png, profile=profile, on_chunk=hook)
    loop.finish()
    return report, loop


def _pace(rec: Recording, rate_hz: float) -> float:
    """Seconds of the recording's clock per second of tick time, for a series without its samples'
    log times: 1, but for a lockstep run (which ticks at its own pace) its mean pace."""
    if rec.run.get("mode") != "lockstep":
        return 1.0
    achieved = next((ev.get("achieved_rate_hz") for _t, ev in rec.events if ev.get("kind") == TIMING_EVENT), None)
    return rate_hz / float(achieved) if achieved and float(achieved) > 0 else 1.0


def first_tick_ns(rec: Recording, series: RunSeries) -> int:
    """Log time of the first judged tick: the first EncoderFeedback frame of tick ``series.tick0``
    after the run's first setpoint (a run without encoder frames: that setpoint's)."""
    codec = recording_codec(rec)
    seq = series.tick0 & 0xFFFF
    t_setpoint = None
    for fr in rec.frames:
        try:
            name = codec.identify(fr.arbitration_id)[0]
        except ProtocolError:
            continue
        if t_setpoint is None:
            t_setpoint = fr.log_time_ns if name == "TorqueSetpoint" else None
        elif name == "EncoderFeedback" and series.source == "encoders":
            try:
                if int(codec.decode(fr.arbitration_id, fr.data).signals["Seq"]) == seq:
                    return fr.log_time_ns
            except ProtocolError:
                continue
        elif series.source != "encoders":
            break
    return t_setpoint or 0


def report_json(report: Report) -> str:
    """The report as indented JSON text."""
    return json.dumps(report.as_dict(), indent=2, sort_keys=True)
