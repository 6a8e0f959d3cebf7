"""The metrics table printed at the end of a run (plain text, one line per limit, then the rest)."""

from __future__ import annotations

import math
from typing import Any

from bench.report.judge import Report

_ORDER = ("rms_error_nm", "max_error_nm", "p95_error_nm", "fraction_below_0p1_nm", "rms_true_error_nm",
          "max_true_error_nm", "settling_time_s", "overshoot_pct", "bandwidth_hz", "gain_max_db", "gain_min_db",
          "phase_lag_top_deg", "zero_effort_transient_fraction", "tau_m_chatter_rms_nm", "zero_effort_fraction",
          "saturated_fraction", "achieved_rate_hz", "late_cycle_pct", "latency_p50_us", "latency_p99_us",
          "latency_max_us", "deadline_miss_pct", "host_stalls", "host_stall_s", "longest_host_stall_s",
          "skipped_ticks", "bad_frames", "stale_commands", "frames_per_s", "bus_load_classic_1m_pct",
          "bus_load_fd_1m_5m_pct", "setpoint_fidelity_max_nm", "setpoints_missing")


def _fmt(v: Any) -> str:
    if isinstance(v, bool) or v is None:
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.4g}"
    return str(v)


def metrics_table(report: Report) -> str:
    """Limits with PASS/FAIL first, then the other metrics; a verdict line last."""
    lines = [f"profile {report.profile}"]
    judged = set()
    for r in report.results:
        judged.add(r.limit.metric)
        lines.append(f"  {'PASS' if r.passed else 'FAIL'}  {r.limit.metric:24s} {_fmt(r.value):>10s}  (limit {r.limit.op} {r.limit.value:g})")
    for key in _ORDER:
        if key in report.metrics and key not in judged:
            lines.append(f"        {key:24s} {_fmt(report.metrics[key]):>10s}")
    for r in report.budget:
        lines.append(f"  {'ok' if r.passed else 'BROKEN':6s} {r.limit.metric:24s} {_fmt(r.value):>10s}  "
                     f"(real-time budget {r.limit.op} {r.limit.value:g})")
    if not report.valid:
        lines.append(f"INVALID: {report.invalid_reason}")
    else:
        lines.append("PASS: every limit holds" if report.passed else "FAIL: a limit failed")
    return "\n".join(lines)
