"""The fault matrix: every selected row run ``repeat`` times, judged, pooled into one table row each."""

from __future__ import annotations

import json
import math
import statistics
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bench.errors import ConfigError
from bench.runner.fault_matrix.judge import Judged, judge_run
from bench.runner.fault_matrix.rows import select
from bench.runner.fault_matrix.runs import RunResult, run_one

__all__ = ["MatrixRow", "format_table", "matrix_ok", "rows_json", "run_matrix"]


@dataclass
class MatrixRow:
    """One row of the table (see :mod:`bench.runner.fault_matrix` for the columns)."""

    fault: str
    injected: int = 0
    detected: int = 0
    time_to_safe_p50_s: float | None = None
    time_to_safe_max_s: float | None = None
    torque_limit_violations: int = 0
    bad_frames_used: int = 0
    recording_intact: bool = True
    runs: int = 0
    exit_codes: list[int] = field(default_factory=list)
    reaction: str = ""
    outcome: str = ""
    extra: dict[str, Any] = field(default_factory=dict)
    safe_times: list[float] = field(default_factory=list, repr=False)
    safe_required: bool = False

    def as_dict(self) -> dict[str, Any]:
        """The row as JSON-ready columns (its extra figures flattened in)."""
        d = {k: getattr(self, k) for k in ("fault", "injected", "detected", "time_to_safe_p50_s",
                                           "time_to_safe_max_s", "torque_limit_violations", "bad_frames_used",
                                           "recording_intact", "runs", "exit_codes", "reaction", "outcome")}
        d.update(self.extra)
        return d

    @property
    def ok(self) -> bool:
        """No torque-limit violation, no bad frame used, recording intact, no orphan."""
        return (self.torque_limit_violations == 0 and self.bad_frames_used == 0 and self.recording_intact
                and self.extra.get("orphans", 0) == 0)

    def add_run(self, rr: RunResult, jd: Judged) -> None:
        """Pool one judged run: counts summed, safe times kept, worst loss and largest torques kept."""
        self.runs += 1
        self.exit_codes.append(rr.rc)
        self.injected += jd.injected
        self.detected += jd.detected
        self.torque_limit_violations += jd.violations
        self.bad_frames_used += jd.used
        self.recording_intact = self.recording_intact and jd.intact
        if self.safe_required and jd.t_safe is not None:
            self.safe_times.append(jd.t_safe)
        if self.safe_required:
            self.reaction = self.reaction or jd.reaction
        msg = rr.stderr.splitlines()[-1] if rr.stderr else ""
        self.outcome = self.outcome or (msg[:160] if rr.rc not in (0, 1) else f"completed (exit {rr.rc})")
        for key, v in jd.extra.items():
            if isinstance(v, (int, float)) and key in self.extra and key != "recording_loss_s" \
                    and not key.endswith("_max_nm"):
                self.extra[key] += v
            elif (key == "recording_loss_s" or key.endswith("_max_nm")) and v is not None:
                self.extra[key] = max(v, self.extra.get(key) or 0.0)
            else:
                self.extra.setdefault(key, v)
        if self.safe_required and jd.t_safe is None:
            self.extra["safe_state_missing"] = self.extra.get("safe_state_missing", 0) + 1

    def finish(self) -> None:
        """Time to safe state p50 / max over the pooled runs."""
        if self.safe_times:
            self.time_to_safe_p50_s = round(statistics.median(self.safe_times), 4)
            self.time_to_safe_max_s = round(max(self.safe_times), 4)


def run_matrix(profile: str = "step", *, only: Sequence[str] | None = None, repeat: int = 1,
               duration_s: float = 1.0, overrides: Sequence[str] = (), workdir: Path | None = None,
               progress: Callable[[str], None] | None = None, driver_exe: Path | None = None) -> list[MatrixRow]:
    """Run the selected fault classes (``repeat`` times each); one :class:`MatrixRow` per class.
    ``driver_exe``: the motor-driver child of every run (e.g. the C driver); classes that inject on the
    driver's own send path need the Python driver's injector and are left out."""
    if repeat < 1:
        raise ConfigError("repeat must be >= 1", field="--repeat")
    scenarios = select(only)
    run_extra = ["--driver-exe", str(driver_exe)] if driver_exe else []
    if driver_exe:
        scenarios = [sc for sc in scenarios if not any(f.get("node") == "driver" for f in sc.faults)]
    wd = Path(workdir) if workdir is not None else Path(tempfile.mkdtemp(prefix="sea-faults-"))
    wd.mkdir(parents=True, exist_ok=True)
    ov = [f"duration_s={duration_s!r}", *overrides]
    rows = []
    for sc in scenarios:
        row = MatrixRow(sc.name, safe_required=sc.safe)
        for k in range(repeat):
            for _attempt in range(3):  # a host stall can trip a watchdog before the fault starts: rerun
                rr, prof = run_one(sc, profile, ov, wd, k, run_extra)
                jd = judge_run(sc, rr, prof)
                if not jd.extra.pop("no_injection", False):
                    break
                row.extra["reruns_before_fault"] = row.extra.get("reruns_before_fault", 0) + 1
            row.add_run(rr, jd)
        row.finish()
        rows.append(row)
        if progress is not None:
            progress(f"{sc.name}: injected {row.injected}, detected {row.detected}, "
                     f"safe {row.time_to_safe_max_s}, ok {row.ok}")
    return rows


def matrix_ok(rows: Sequence[MatrixRow]) -> bool:
    """Every row: no torque-limit violation, no bad frame used, recording intact, no orphan."""
    return all(r.ok for r in rows)


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "NO"
    if isinstance(v, float):
        return f"{v:.4f}" if math.isfinite(v) else "-"
    return str(v)


def format_table(rows: Sequence[MatrixRow]) -> str:
    """The matrix as a Markdown table."""
    head = ["fault", "injected", "detected", "safe p50 s", "safe max s", "torque viol.", "bad used",
            "recording", "reaction / outcome"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        note = r.reaction or r.outcome
        if "recording_loss_s" in r.extra:
            note += f"; loss {r.extra['recording_loss_s']} s, orphans {r.extra.get('orphans')}"
        cells = [r.fault, r.injected, r.detected, r.time_to_safe_p50_s, r.time_to_safe_max_s,
                 r.torque_limit_violations, r.bad_frames_used, r.recording_intact, note]
        lines.append("| " + " | ".join(_fmt(c) for c in cells) + " |")
    return "\n".join(lines)


def rows_json(rows: Sequence[MatrixRow]) -> str:
    """The matrix as a JSON list of :meth:`MatrixRow.as_dict`."""
    return json.dumps([r.as_dict() for r in rows], indent=2)
