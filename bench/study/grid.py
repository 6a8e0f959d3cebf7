"""Grid sweeps (``bench sim --sweep KEY=V1,V2,...``, repeatable): the Cartesian product as a study.

A grid is a :class:`GridDesign`: run ``s`` is the ``s``-th combination of the values in
``itertools.product`` order (the last ``--sweep`` varies fastest), as ``--set``-style strings. It runs
through the same chunks, executors (in process or ``--dask``) and reducer as the Monte Carlo sweep
(:func:`bench.study.sweep.run_study`); the design asks for each run's JSON row, so the grid keeps its
per-run table (``bench sim --sweep``'s output) instead of a summary. The result is the same whatever
the chunking or the number of workers (tests/test_sweep.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from bench.profiles import Profile
from bench.study.errors import StudyConfigError
from bench.study.sweep import CHUNK_RUNS, TABLE_METRICS, Executor, SweepReducer, run_study

__all__ = ["GridDesign", "GridResult", "grid_profiles", "grid_table", "make_grid", "run_grid"]


@dataclass(frozen=True)
class GridDesign:
    """Every combination of ``axes`` (``((key, (v1, v2, ...)), ...)``, values as typed on the command line)."""

    axes: tuple[tuple[str, tuple[str, ...]], ...]

    @property
    def n_runs(self) -> int:
        return math.prod(len(vals) for _, vals in self.axes)

    @property
    def option(self) -> str:
        return "--sweep"

    @property
    def keep_rows(self) -> bool:
        return True  # the grid prints every run

    def overrides(self, s: int) -> list[str]:
        """Combination ``s`` as ``--set`` strings, e.g. ``["controller.eps_inv=700", "controller.tau_max=25"]``."""
        if not 0 <= s < self.n_runs:
            raise IndexError(f"run {s} out of range 0..{self.n_runs - 1}")
        picks = []
        for key, vals in reversed(self.axes):  # mixed radix, the last axis the fastest digit
            s, i = divmod(s, len(vals))
            picks.append(f"{key}={vals[i]}")
        return picks[::-1]


def make_grid(specs: Sequence[str]) -> GridDesign:
    """``["controller.eps_inv=700,900", ...]`` -> :class:`GridDesign`.

    Raises:
        StudyConfigError: a spec without ``KEY=`` or without values, or a key given twice (``--sweep``).
    """
    axes: list[tuple[str, tuple[str, ...]]] = []
    for spec in specs:
        key, sep, values = spec.partition("=")
        vals = tuple(v.strip() for v in values.split(",") if v.strip())
        if not sep or not key.strip() or not vals:
            raise StudyConfigError(f"{spec!r}: expected KEY=V1,V2,... (e.g. controller.eps_inv=700,900,1100)",
                                   source="<sweep>", field="--sweep")
        if key.strip() in (k for k, _ in axes):
            raise StudyConfigError(f"{key.strip()} is swept twice", source="<sweep>", field="--sweep")
        axes.append((key.strip(), vals))
    if not axes:
        raise StudyConfigError("at least one KEY=V1,V2,... is needed", source="<sweep>", field="--sweep")
    return GridDesign(tuple(axes))


def grid_profiles(profile: Profile) -> dict[str, Profile]:
    """The grid runs the profile's own controller (``--sweep controller.kind=pd,pd_dob`` sweeps it)."""
    return {profile.controller.kind: profile}


@dataclass(frozen=True)
class GridResult:
    """The grid's runs in combination order: each a row ``{"overrides", "passed", "metrics", "failed_limits"}``."""

    rows: list[dict[str, Any]]
    wall_s: float = 0.0

    @property
    def passed(self) -> np.ndarray:
        return np.array([r["passed"] for r in self.rows], bool)

    def metric(self, name: str) -> np.ndarray:
        """One metric for every run (NaN where missing or null)."""
        return np.array([math.nan if r["metrics"].get(name) is None else float(r["metrics"][name])
                         for r in self.rows])


def run_grid(profile: Profile, design: GridDesign, *, executor: Executor | None = None,
             chunk_runs: int = CHUNK_RUNS, progress: Callable[[float], None] | None = None) -> GridResult:
    """Run every combination of ``design`` on ``profile`` (:func:`bench.study.sweep.run_study`).

    Args:
        executor: None (in process) or a :class:`bench.study.dask_exec.DaskExecutor`.
        chunk_runs: runs per chunk (one vectorised batch); does not change the result.
        progress: called with the number of chunks done.
    """
    profs = grid_profiles(profile)
    red = SweepReducer(profs, design.n_runs)
    summary = run_study(profs, design, executor=executor, chunk_runs=chunk_runs, progress=progress, reducer=red)
    rows = red.rows[profile.controller.kind]
    return GridResult([r for r in rows if r is not None], summary.wall_s)


def grid_table(result: GridResult) -> str:
    """A plain-text table of the grid: per run its overrides, PASS / FAIL and :data:`TABLE_METRICS`."""
    cols = [c for c in TABLE_METRICS if any(c in r["metrics"] for r in result.rows)]
    lines = ["  ".join(["run", "overrides".ljust(48), "pass"] + [c[:14].rjust(14) for c in cols])]
    for i, row in enumerate(result.rows):
        vals = []
        for c in cols:
            v = row["metrics"].get(c)
            vals.append(("-" if v is None else f"{v:.4g}").rjust(14))
        lines.append("  ".join([str(i).rjust(3), " ".join(row["overrides"])[:48].ljust(48),
                                "PASS" if row["passed"] else "FAIL"] + vals))
    lines.append(f"{int(result.passed.sum())}/{len(result.rows)} runs pass ({result.wall_s:.2f} s)")
    return "\n".join(lines)
