"""Parameter sweeps from the command line: ``--sweep KEY=V1,V2,...`` (repeatable, cartesian product).

Every combination is one run of a vectorised batch (:func:`bench.sim.batch.run_batch`), which computes
exactly what the single offline runs would (see tests/test_batch.py); no recording is written.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from typing import Any

from bench.errors import ConfigError
from bench.profiles import Profile
from bench.sim.batch import BatchResult, run_batch

#: metrics shown per run in the sweep table (the judged ones are always shown too)
TABLE_METRICS = ("rms_error_nm", "max_error_nm", "settling_time_s", "overshoot_pct", "bandwidth_hz",
                 "zero_effort_fraction", "saturated_fraction")


def parse_sweeps(specs: Sequence[str]) -> list[tuple[str, list[str]]]:
    """``["controller.eps_inv=700,900"]`` -> ``[("controller.eps_inv", ["700", "900"])]``."""
    out = []
    for spec in specs:
        key, sep, values = spec.partition("=")
        vals = [v.strip() for v in values.split(",") if v.strip()]
        if not sep or not key.strip() or not vals:
            raise ConfigError(f"{spec!r}: expected KEY=V1,V2,... (e.g. controller.eps_inv=700,900,1100)",
                              source="<sweep>", field="--sweep")
        out.append((key.strip(), vals))
    return out


def sweep_param_sets(specs: Sequence[str]) -> list[list[str]]:
    """Every combination of the sweeps as ``--set``-style override lists."""
    axes = parse_sweeps(specs)
    return [[f"{k}={v}" for (k, _), v in zip(axes, combo)]
            for combo in itertools.product(*(vals for _, vals in axes))]


def run_sweep(profile: Profile, specs: Sequence[str]) -> BatchResult:
    """Run every combination of ``specs`` on ``profile`` as one vectorised batch."""
    return run_batch(profile, sweep_param_sets(specs))


def sweep_rows(result: BatchResult) -> list[dict[str, Any]]:
    """One JSON-ready row per run: its overrides, pass/fail and metrics."""
    rows = []
    for i in range(result.n_runs):
        m = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in result.metrics[i].items()}
        rows.append({"overrides": list(result.overrides[i]), "passed": bool(result.passed[i]), "metrics": m,
                     "failed_limits": [str(r.limit) for r in result.reports[i].results if not r.passed]})
    return rows


def sweep_table(result: BatchResult) -> str:
    """A plain-text table of the sweep."""
    cols = [c for c in TABLE_METRICS if any(c in m for m in result.metrics)]
    lines = ["  ".join(["run", "overrides".ljust(48), "pass"] + [c[:14].rjust(14) for c in cols])]
    for i, row in enumerate(sweep_rows(result)):
        vals = []
        for c in cols:
            v = row["metrics"].get(c)
            vals.append(("-" if v is None else f"{v:.4g}").rjust(14))
        lines.append("  ".join([str(i).rjust(3), " ".join(row["overrides"])[:48].ljust(48),
                                "PASS" if row["passed"] else "FAIL"] + vals))
    lines.append(f"{int(result.passed.sum())}/{result.n_runs} runs pass ({result.wall_s:.2f} s)")
    return "\n".join(lines)
