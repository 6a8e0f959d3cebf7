"""Judge a recording: metrics from its frames, pass/fail per limit of its profile, optional plot.

Everything comes from the recording alone: the profile and the DBC are read from its attachments, so
any run can be re-judged later, even after the profile or the DBC in the repo changed.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench.errors import RecordingError
from bench.profiles import Limit, Profile, load_profile_text
from bench.protocol import Codec
from bench.recording.reader import Recording, read_recording
from bench.recording.writer import RunWriter
from bench.report.metrics import compute_metrics
from bench.report.plots import plot_run
from bench.report.series import RunSeries, extract_series

PROFILE_ATTACHMENT = "profile.yaml"
DBC_ATTACHMENT = "sea_bench.dbc"
TIMING_EVENT = "timing"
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

    @property
    def passed(self) -> bool:
        """True when every limit holds (a run without limits passes)."""
        return all(r.passed for r in self.results)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form (``bench sim --json`` / ``bench report --json``)."""
        return {
            "profile": self.profile,
            "passed": self.passed,
            "metrics": {k: _jsonable(v) for k, v in self.metrics.items()},
            "limits": [
                {"metric": r.limit.metric, "op": r.limit.op, "limit": r.limit.value,
                 "value": _jsonable(r.value), "passed": r.passed}
                for r in self.results
            ],
        }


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
    """Per-tick series of a recording."""
    lockstep = rec.run.get("mode") in ("offline", "lockstep")
    return extract_series(
        rec,
        codec,
        rate_hz=profile.controller.rate_hz,
        k_nm_per_rad=profile.controller.model.k_nm_per_rad,
        counts_per_rev=profile.rig.encoders.counts_per_rev,
        duration_s=profile.duration_s,
        setpoint_period_ticks=profile.setpoint_decimation if lockstep else None,
        feedforward_period_ticks=profile.setpoint_decimation if profile.controller.feedforward else None,
    )


def judge_recording(path: str | Path, *, png: str | Path | None = None, profile: Profile | None = None) -> Report:
    """Judge one recording against its profile's limits; write the plot to ``png`` if given.

    ``profile``: judge against this profile (its signal and limits) instead of the attached one, e.g.
    to check that a run recorded with a modified profile did follow the shipped one."""
    return judge_run(read_recording(path), png=png, profile=profile)


def judge_run(rec: Recording, *, png: str | Path | None = None, profile: Profile | None = None) -> Report:
    """Judge a recording (read from a file, or the frames a run just recorded)."""
    profile = profile or recording_profile(rec)
    codec = recording_codec(rec)
    series = recording_series(rec, profile, codec)
    metrics = compute_metrics(series, profile.setpoint.signal, duration_s=profile.duration_s,
                              setpoint_period_ticks=profile.setpoint_decimation, dt_s=profile.controller.dt_s)
    for _t, ev in rec.events:
        if ev.get("kind") == TIMING_EVENT:
            metrics.update({k: v for k, v in ev.items() if k != "kind"})
    # frames refused by the nodes (their last heartbeats) and corrupt frames seen on the bus
    node_rejected = sum((series.rejected_by_node or {}).values())
    metrics["rejected_frames"] = max(node_rejected, series.bad_frames)
    metrics["bad_frames_on_bus"] = series.bad_frames
    metrics["mode"] = rec.run.get("mode", "unknown")
    # the share of the profile's duration the recording covers (a cut-off or aborted run falls short)
    metrics["coverage"] = min(1.0, len(series.t_s) / profile.n_ticks) if profile.n_ticks else 0.0
    if png is not None:
        plot_run(series, png, title=f"{profile.name} ({metrics['mode']}, 1/eps = {profile.controller.eps_inv:g})")
    return judge_metrics(metrics, profile.limits_for(metrics["mode"]) + (COVERAGE_LIMIT,), profile.name)


def judge_and_close(writer: RunWriter, metadata: dict, attachments: dict, *,
                    png: str | Path | None = None) -> Report:
    """Judge what ``writer`` recorded (kept in memory), write the report into ``/metrics``, close the file."""
    rec = Recording(writer.path or Path("<stream>"), writer.kept_frames or [], writer.kept_events, metadata,
                    {k: v[1] for k, v in attachments.items()}, None)
    report = None
    try:
        report = judge_run(rec, png=png)
    finally:
        writer.close(report.as_dict() if report is not None else None)
    return report


def report_json(report: Report) -> str:
    """The report as indented JSON text."""
    return json.dumps(report.as_dict(), indent=2, sort_keys=True)
