"""``bench compare``: every profile with every controller, judged by the profile's limits.

``offline`` runs are the vectorised batch (:func:`bench.sim.batch.run_batch`: bit for bit the recorded
offline run, without writing a recording); ``lockstep`` and ``realtime`` runs go over the bus
(:func:`bench.runner.run.run_on_bus`, recorded under ``runs/``) and keep the runner's verdict rules (a
realtime run that breaks its real-time contract is INVALID, not PASS or FAIL).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench.profiles import Profile
from bench.report.series import RunSeries
from bench.study.controllers import controller_profiles
from bench.study.errors import StudyConfigError

__all__ = ["MODES", "CompareRow", "compare", "compare_exit_code", "compare_table", "rows_json"]

MODES: tuple[str, ...] = ("offline", "lockstep", "realtime")


@dataclass(frozen=True)
class CompareRow:
    """One profile run with one controller."""

    profile: str
    controller: str
    verdict: str
    metrics: dict[str, Any]
    limits: tuple[tuple[str, float, bool], ...]  # (limit text, value, held)
    series: RunSeries | None = None
    recording: str | None = None

    @property
    def passed(self) -> bool:
        return self.verdict == "PASS"

    def as_dict(self) -> dict[str, Any]:
        """``{"profile", "controller", "passed", "verdict", "metrics", "limits"[, "recording"]}``."""
        d = {"profile": self.profile, "controller": self.controller, "passed": self.passed, "verdict": self.verdict,
             "metrics": {k: _jsonable(v) for k, v in self.metrics.items()},
             "limits": [{"limit": s, "value": _jsonable(v), "passed": ok} for s, v, ok in self.limits]}
        if self.recording is not None:
            d["recording"] = self.recording
        return d


def _jsonable(v: Any) -> Any:
    return None if isinstance(v, float) and not math.isfinite(v) else v


def _offline(profile: Profile, controller: str) -> CompareRow:
    from bench.sim.batch import run_batch

    res = run_batch(profile, [{}], keep_series=True)
    rep = res.reports[0]
    verdict = "PASS" if bool(res.passed[0]) else "FAIL"
    return CompareRow(profile.name, controller, verdict, dict(rep.metrics),
                      tuple((str(r.limit), r.value, r.passed) for r in rep.results), res.series(0))


def _on_bus(profile: Profile, controller: str, mode: str, out_dir: Path) -> CompareRow:
    from bench.cli_common import bus_config_from_options
    from bench.recording.reader import stream_recording
    from bench.report.judge import recording_codec, recording_series
    from bench.runner.run import RunOptions, run_on_bus
    from bench.recording.metadata import default_output

    out = default_output(profile, f"{mode}-{controller}", out_dir)
    cfg = bus_config_from_options(None, None, None, False, None, None)
    outcome = run_on_bus(profile, RunOptions(bus=cfg, output=out, mode=mode))
    rep = outcome.report
    series = None
    if rep is not None:
        rec = stream_recording(out)
        series = recording_series(rec, profile, recording_codec(rec))
    return CompareRow(profile.name, controller, outcome.verdict, dict(rep.metrics) if rep else {},
                      tuple((str(r.limit), r.value, r.passed) for r in rep.results) if rep else (), series, str(out))


def compare(profiles: Sequence[Profile], controllers: Sequence[str], *, mode: str = "offline",
            out_dir: str | Path = "runs", progress: Callable[[int, str], None] | None = None) -> list[CompareRow]:
    """Run every profile with every controller (in that order) and judge each run.

    Raises:
        StudyConfigError: an unknown mode or a controller this bench does not have (``--controllers``).
    """
    if mode not in MODES:
        raise StudyConfigError(f"unknown mode {mode!r} (one of {', '.join(MODES)})", field="--mode")
    per_profile = [controller_profiles(p, controllers) for p in profiles]  # validate all before running any
    rows: list[CompareRow] = []
    for by_ctrl in per_profile:
        for name, prof in by_ctrl.items():
            rows.append(_offline(prof, name) if mode == "offline" else _on_bus(prof, name, mode, Path(out_dir)))
            if progress is not None:
                progress(len(rows), f"{prof.name} {name}")
    return rows


def compare_exit_code(rows: Sequence[CompareRow]) -> int:
    """1 if a run failed a limit, else 3 if one did not complete, else 4 if one was INVALID, else 0."""
    verdicts = {r.verdict for r in rows}
    for verdict, code in (("FAIL", 1), ("ABORTED", 3), ("INVALID", 4)):
        if verdict in verdicts:
            return code
    return 0


def _fmt(v: Any) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def compare_table(rows: Sequence[CompareRow]) -> str:
    """Per profile: the verdict and every limited metric (rows) of every controller (columns); ``!``
    marks a failed limit."""
    lines: list[str] = []
    for prof in dict.fromkeys(r.profile for r in rows):
        block = [r for r in rows if r.profile == prof]
        limits = list(dict.fromkeys(s for r in block for s, _v, _ok in r.limits))
        w = max([len(s) for s in limits] + [24])
        lines.append(prof)
        lines.append("  " + "limit".ljust(w) + "".join(r.controller.rjust(14) for r in block))
        lines.append("  " + "verdict".ljust(w) + "".join(r.verdict.rjust(14) for r in block))
        for lim in limits:
            cells = []
            for r in block:
                got = {s: (v, ok) for s, v, ok in r.limits}
                v, ok = got.get(lim, (None, True))
                cells.append((_fmt(v) + ("" if ok else " !")).rjust(14))
            lines.append("  " + lim.ljust(w) + "".join(cells))
    n_pass = sum(r.passed for r in rows)
    lines.append(f"{n_pass}/{len(rows)} runs pass ('!': the limit failed)")
    return "\n".join(lines)


def rows_json(rows: Sequence[CompareRow]) -> list[dict[str, Any]]:
    """``bench compare --json``: a list of ``{"profile", "controller", "passed", "metrics", ...}``."""
    return [r.as_dict() for r in rows]
