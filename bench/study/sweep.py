"""Studies: chunks of a :class:`~bench.study.design.Design` through the vectorised batch.

One code path for ``bench sweep`` (a Monte Carlo :class:`~bench.study.design.SweepDesign`) and
``bench sim --sweep`` (a grid, :class:`~bench.study.grid.GridDesign`): every chunk is one
:func:`bench.sim.batch.run_batch` call (the same evaluation, judging and metrics as the single
offline run). A chunk's answer is its per-run pass/fail and metric values (:class:`ChunkResult`,
about 8 B per run and metric; no series), plus, when the design keeps rows (the grid), each run's
JSON row; a :class:`SweepReducer` files each answer under its sample indices as it arrives, so the
result is the same whatever the chunking, the number of workers or the order in which chunks come
back. The executor is pluggable: :func:`run_in_process` here, the Dask one in
:mod:`bench.study.dask_exec`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from bench.errors import ConfigError
from bench.profiles import Limit, Profile
from bench.sim.batch import BatchResult, run_batch
from bench.study.design import Design
from bench.study.errors import StudyConfigError

__all__ = ["CHUNK_RUNS", "TABLE_METRICS", "ChunkResult", "ChunkTask", "ControllerSummary", "MetricSummary",
           "dask_chunk_runs", "SweepReducer", "SweepSummary", "metric_sense", "plan_tasks", "run_chunk", "run_in_process",
           "run_study", "shown_metrics", "sweep_table"]

#: samples per chunk (one run_batch call, its default chunk: ~8 B per run-tick of records while it
#: runs). A batch costs a fixed ~0.4 ms per tick plus ~2 ms per run (step profile, this VM), so
#: chunks smaller than a few hundred runs waste the loop.
CHUNK_RUNS = 500
#: metrics shown in the tables (after the profile's limited ones): per run in the grid's, summarised in
#: the Monte Carlo sweep's
TABLE_METRICS = ("rms_error_nm", "max_error_nm", "settling_time_s", "overshoot_pct", "bandwidth_hz",
                 "zero_effort_fraction", "saturated_fraction")
#: metric entries that are not figures to summarise
_NOT_FIGURES = frozenset({"samples", "mode", "diverged"})
#: the bad direction of metrics the profile does not limit ("max": larger is worse)
DEFAULT_SENSE: Mapping[str, str] = {
    "rms_error_nm": "max", "max_error_nm": "max", "p95_error_nm": "max", "rms_true_error_nm": "max",
    "max_true_error_nm": "max", "settling_time_s": "max", "overshoot_pct": "max", "saturated_fraction": "max",
    "tau_m_chatter_rms_nm": "max", "setpoint_fidelity_max_nm": "max", "setpoints_missing": "max",
    "setpoints_missing_fraction": "max", "gain_max_db": "max", "phase_lag_top_deg": "max",
    "ticks_without_command": "max", "bad_frames": "max", "bad_frames_on_bus": "max", "stale_commands": "max",
    "bandwidth_hz": "min", "fraction_below_0p1_nm": "min", "gain_min_db": "min", "coverage": "min",
}


@dataclass(frozen=True)
class ChunkTask:
    """Samples ``start .. stop-1`` of ``design`` on ``profile`` (which runs ``controller``)."""

    controller: str
    profile: Profile
    design: Design
    start: int
    stop: int

    @property
    def key(self) -> str:
        """A stable name of the chunk (the Dask task key)."""
        return f"bench-sweep-{self.controller}-{self.start}-{self.stop}"


@dataclass(frozen=True)
class ChunkResult:
    """Per-run outcome of one chunk: pass/fail, divergence and every numeric metric (NaN if absent)."""

    controller: str
    start: int
    stop: int
    passed: np.ndarray
    diverged: np.ndarray
    metrics: dict[str, np.ndarray]
    #: per run, its JSON row (``{"overrides", "passed", "metrics", "failed_limits"}``) when the design
    #: keeps rows (the grid), else empty
    rows: tuple[dict[str, Any], ...] = ()
    #: CPU seconds the chunk took in its process (a figure for benchmarks, not part of the result)
    cpu_s: float = 0.0


def _figure(v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        return math.nan
    return float(v)


def _row(res: BatchResult, i: int) -> dict[str, Any]:
    """Run ``i`` of ``res`` as a JSON row: its overrides, pass/fail, metrics (NaN -> null), failed limits."""
    m = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in res.metrics[i].items()}
    return {"overrides": list(res.overrides[i]), "passed": bool(res.passed[i]), "metrics": m,
            "failed_limits": [str(r.limit) for r in res.reports[i].results if not r.passed]}


def run_chunk(task: ChunkTask) -> ChunkResult:
    """Evaluate one chunk as one vectorised batch (pure: the same task gives the same result anywhere).

    Raises:
        StudyConfigError: a parameter the profile refuses (the message names the samples and, as
            its field, the design's option: ``--vary`` or ``--sweep``).
    """
    cpu0 = time.process_time()
    sets = [task.design.overrides(s) for s in range(task.start, task.stop)]
    try:
        res = run_batch(task.profile, sets, chunk_size=max(1, task.stop - task.start))
    except ConfigError as exc:
        raise StudyConfigError(f"{task.controller}, samples {task.start}..{task.stop - 1}: {exc}",
                               field=task.design.option) from None
    names = sorted({k for m in res.metrics for k, v in m.items() if k not in _NOT_FIGURES and not math.isnan(_figure(v))})
    metrics = {k: np.array([_figure(m.get(k)) for m in res.metrics]) for k in names}
    rows = tuple(_row(res, i) for i in range(res.n_runs)) if task.design.keep_rows else ()
    return ChunkResult(task.controller, task.start, task.stop, np.asarray(res.passed, bool).copy(),
                       np.asarray(res.diverged, bool).copy(), metrics, rows, time.process_time() - cpu0)


def dask_chunk_runs(n_runs: int, n_threads: int) -> int:
    """Samples per chunk on a cluster: about two chunks per worker thread, at most :data:`CHUNK_RUNS`."""
    return max(1, min(CHUNK_RUNS, math.ceil(n_runs / (2 * max(1, n_threads)))))


def plan_tasks(profiles: Mapping[str, Profile], design: Design, chunk_runs: int = CHUNK_RUNS) -> list[ChunkTask]:
    """Every chunk of every controller (the chunks do not change the result, only the parallelism)."""
    if isinstance(chunk_runs, bool) or not isinstance(chunk_runs, int) or chunk_runs < 1:
        raise StudyConfigError(f"must be an integer >= 1, got {chunk_runs!r}", field="--chunk")
    return [ChunkTask(name, p, design, a, min(a + chunk_runs, design.n_runs))
            for name, p in profiles.items() for a in range(0, design.n_runs, chunk_runs)]


# ---------------------------------------------------------------------------------------------
# reduction
# ---------------------------------------------------------------------------------------------
def metric_sense(metric: str, limits: Sequence[Limit]) -> tuple[str, tuple[float, ...]] | None:
    """How a metric's limit judges it: ("max", ()) larger is worse, ("min", ()), ("band", (lo, hi)),
    ("target", (v,)); from the profile's limits, else :data:`DEFAULT_SENSE`; None when unknown."""
    ops = [(lim.op, lim.value) for lim in limits if lim.metric == metric]
    upper = [v for op, v in ops if op in ("<=", "<")]
    lower = [v for op, v in ops if op in (">=", ">")]
    eq = [v for op, v in ops if op == "=="]
    if eq:
        return ("target", (eq[0],))
    if upper and lower:
        return ("band", (max(lower), min(upper)))
    if upper:
        return ("max", ())
    if lower:
        return ("min", ())
    s = DEFAULT_SENSE.get(metric)
    return (s, ()) if s else None


def _worst(x: np.ndarray, sense: tuple[str, tuple[float, ...]] | None) -> float | None:
    if sense is None or x.size == 0:
        return None
    kind, par = sense
    if kind == "max":
        return float(x.max())
    if kind == "min":
        return float(x.min())
    if kind == "band":
        lo, hi = par
        return float(x[int(np.argmax(np.maximum(lo - x, x - hi)))])
    return float(x[int(np.argmax(np.abs(x - par[0])))])


@dataclass(frozen=True)
class MetricSummary:
    """Quantiles of one metric over the runs that have it (``n``; diverged runs have none)."""

    p5: float | None
    p50: float | None
    p95: float | None
    worst: float | None
    n: int

    def as_dict(self) -> dict[str, Any]:
        return {"p5": self.p5, "p50": self.p50, "p95": self.p95, "worst": self.worst, "n": self.n}


@dataclass(frozen=True)
class ControllerSummary:
    """One controller's runs: how many passed, diverged, and every metric's summary."""

    runs: int
    passed: int
    diverged: int
    metrics: dict[str, MetricSummary]

    @property
    def pass_rate(self) -> float:
        return self.passed / self.runs if self.runs else 0.0

    def as_dict(self) -> dict[str, Any]:
        return {"pass_rate": self.pass_rate, "passed": self.passed, "diverged": self.diverged,
                "metrics": {k: v.as_dict() for k, v in self.metrics.items()}}


@dataclass(frozen=True)
class SweepSummary:
    """The sweep's answer (``bench sweep --json``: :meth:`as_dict`)."""

    runs: int
    controllers: dict[str, ControllerSummary]
    limits: tuple[Limit, ...]
    wall_s: float = 0.0
    #: CPU seconds of all chunks (wherever they ran); not part of :meth:`as_dict` (not deterministic)
    cpu_s: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        return {"runs": self.runs, "controllers": {k: v.as_dict() for k, v in self.controllers.items()}}


class SweepReducer:
    """Files chunk results under their sample indices as they arrive (memory: one float per run and
    metric, per controller, and the grid's rows); the summary does not depend on arrival order."""

    def __init__(self, controllers: Iterable[str], n_runs: int) -> None:
        self.n_runs = n_runs
        self.passed = {c: np.zeros(n_runs, bool) for c in controllers}
        self.diverged = {c: np.zeros(n_runs, bool) for c in self.passed}
        self.done = {c: np.zeros(n_runs, bool) for c in self.passed}
        self.values: dict[str, dict[str, np.ndarray]] = {c: {} for c in self.passed}
        #: per controller, each run's JSON row (only for a design that keeps rows)
        self.rows: dict[str, list[dict[str, Any] | None]] = {}
        self.cpu_s = 0.0

    def add(self, r: ChunkResult) -> None:
        """File one chunk (a chunk that comes twice, e.g. resubmitted, overwrites itself identically)."""
        sl = slice(r.start, r.stop)
        self.passed[r.controller][sl] = r.passed
        self.diverged[r.controller][sl] = r.diverged
        self.done[r.controller][sl] = True
        self.cpu_s += r.cpu_s
        if r.rows:
            self.rows.setdefault(r.controller, [None] * self.n_runs)[sl] = r.rows
        vals = self.values[r.controller]
        for name, arr in r.metrics.items():
            if name not in vals:
                vals[name] = np.full(self.n_runs, math.nan)
            vals[name][sl] = arr

    @property
    def complete(self) -> bool:
        return all(bool(d.all()) for d in self.done.values())

    def summary(self, limits: Sequence[Limit], wall_s: float = 0.0) -> SweepSummary:
        """Pass rate and p5 / p50 / p95 / worst of every metric, per controller."""
        out = {}
        for c in self.passed:
            ms = {}
            for name in sorted(self.values[c]):
                x = self.values[c][name]
                x = x[np.isfinite(x)]
                q = np.percentile(x, [5.0, 50.0, 95.0]) if x.size else [None] * 3
                ms[name] = MetricSummary(*(None if v is None else float(v) for v in q),
                                         worst=_worst(x, metric_sense(name, limits)), n=int(x.size))
            out[c] = ControllerSummary(self.n_runs, int(self.passed[c].sum()), int(self.diverged[c].sum()), ms)
        return SweepSummary(self.n_runs, out, tuple(limits), wall_s, self.cpu_s)


# ---------------------------------------------------------------------------------------------
# execution
# ---------------------------------------------------------------------------------------------
#: an executor runs ``fn`` on every task and hands each result to ``on_result`` as it arrives
Executor = Callable[[Callable[[ChunkTask], ChunkResult], Sequence[ChunkTask], Callable[[ChunkResult], None]], None]


def run_in_process(fn: Callable[[ChunkTask], ChunkResult], tasks: Sequence[ChunkTask],
                   on_result: Callable[[ChunkResult], None]) -> None:
    """The in-process executor: the chunks one after the other."""
    for t in tasks:
        on_result(fn(t))


def run_study(profiles: Mapping[str, Profile], design: Design, *, executor: Executor | None = None,
              chunk_runs: int = CHUNK_RUNS, progress: Callable[[float], None] | None = None,
              reducer: SweepReducer | None = None) -> SweepSummary:
    """Run ``design`` for every controller of ``profiles`` and summarise it.

    Args:
        profiles: controller name -> the profile that runs it (:func:`bench.study.controllers.controller_profiles`).
        design: the samples (:func:`bench.study.design.make_design`, :func:`bench.study.grid.make_grid`).
        executor: :func:`run_in_process` (default) or a :class:`bench.study.dask_exec.DaskExecutor`.
        chunk_runs: samples per chunk.
        progress: called with the number of chunks done.
        reducer: keep the per-run values here (for histograms); a fresh one by default.
    """
    t0 = time.perf_counter()
    tasks = plan_tasks(profiles, design, chunk_runs)
    red = reducer if reducer is not None else SweepReducer(profiles, design.n_runs)
    done = [0]

    def on_result(r: ChunkResult) -> None:
        red.add(r)
        done[0] += 1
        if progress is not None:
            progress(done[0])

    (executor or run_in_process)(run_chunk, tasks, on_result)
    if not red.complete:  # pragma: no cover - an executor that drops a chunk is a bug
        raise StudyConfigError("the executor did not return every chunk", field="--dask")
    limits = next(iter(profiles.values())).limits
    return red.summary(limits, time.perf_counter() - t0)


# ---------------------------------------------------------------------------------------------
# text
# ---------------------------------------------------------------------------------------------
def shown_metrics(summary: SweepSummary) -> list[str]:
    """The metrics a table or figure shows: the profile's limited ones, then :data:`TABLE_METRICS`."""
    have = {m for c in summary.controllers.values() for m, s in c.metrics.items() if s.n}
    wanted = [lim.metric for lim in summary.limits] + list(TABLE_METRICS)
    return [m for m in dict.fromkeys(wanted) if m in have]


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.4g}"


def sweep_table(summary: SweepSummary) -> str:
    """Per controller: pass rate, then p5 / p50 / p95 / worst of the shown metrics."""
    names = shown_metrics(summary)
    lim_text = {m: ", ".join(f"{lim.op} {lim.value:g}" for lim in summary.limits if lim.metric == m) for m in names}
    lines = []
    for c, cs in summary.controllers.items():
        lines.append(f"{c}: {cs.passed}/{cs.runs} runs pass ({100.0 * cs.pass_rate:.1f} %)"
                     + (f", {cs.diverged} diverged" if cs.diverged else ""))
        lines.append("  " + "  ".join(["metric".ljust(30), "limit".ljust(12)] + [h.rjust(10) for h in ("p5", "p50", "p95", "worst")]))
        for m in names:
            s = cs.metrics.get(m)
            vals = [s.p5, s.p50, s.p95, s.worst] if s is not None else [None] * 4
            lines.append("  " + "  ".join([m.ljust(30), lim_text[m].ljust(12)] + [_fmt(v).rjust(10) for v in vals]))
    lines.append(f"{summary.runs} samples per controller ({summary.wall_s:.2f} s)")
    return "\n".join(lines)
