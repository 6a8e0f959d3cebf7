"""``bench sweep``, ``bench sim --sweep`` and ``bench compare``: studies and comparisons (thin CLI).

The Monte Carlo sweep and the grid run through one path (:func:`_executing`: the executor, the chunk
and the progress bar; then :func:`bench.study.sweep.run_study`).

Exit codes as every bench command (see :mod:`bench.cli_common`): 0 every run passed, 1 a run failed a
limit, 2 invalid input (the message names the option), 3 a run or the cluster failed, 4 a realtime
run was INVALID (``bench compare --mode realtime``).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from bench.cli_common import EXIT_FAIL, EXIT_PASS, handle_errors
from bench.cli_progress import progress_bar

if TYPE_CHECKING:
    from bench.profiles import Profile
    from bench.study.design import Design

ProfileArg = Annotated[str, typer.Argument(help="profile name (see `bench profiles`) or path to a YAML file")]
SetOpt = Annotated[list[str] | None, typer.Option("--set", help="override a field of the nominal profile (repeatable)")]
ControllersOpt = Annotated[list[str] | None, typer.Option("--controllers", help="comma-separated controllers (res_clf_qp, pd, pd_dob; default: the profile's own)")]
JsonOpt = Annotated[bool, typer.Option("--json", help="print the result as JSON on stdout")]
PngOpt = Annotated[Path | None, typer.Option("--png", help="write the figure here")]
DaskOpt = Annotated[str | None, typer.Option("--dask", help="local[:N] (a LocalCluster of N worker processes) or tcp://HOST:PORT (a running scheduler)")]


def sweep(profile: ProfileArg,
          samples: Annotated[int, typer.Option("--samples", help="Monte Carlo samples (runs per controller)")],
          vary: Annotated[list[str], typer.Option("--vary", help="KEY=DIST with DIST uniform(a,b) | normal(mu,sigma) | pct(p) (repeatable)")],
          seed: Annotated[int, typer.Option("--seed", help="seed of the draws (the result depends only on it)")] = 0,
          set_: SetOpt = None, controllers: ControllersOpt = None,
          dask: DaskOpt = None,
          chunk: Annotated[int | None, typer.Option("--chunk", help="samples per chunk (one vectorised batch; default 500; on Dask about two per worker thread)")] = None,
          as_json: JsonOpt = False, png: PngOpt = None) -> None:
    """Robustness sweep of PROFILE: the plant (rig.*), the link and noise vary, the controller keeps its nominal model."""
    handle_errors(_sweep)(profile, samples, vary, seed, set_, controllers, dask, chunk, as_json, png)


@contextmanager
def _executing(profs: Mapping[str, Profile], design: Design, dask: str | None, chunk: int | None,
               label: str, *, bar: bool) -> Iterator[tuple[Any, int, Callable[[float], None]]]:
    """``(executor, chunk, progress)`` for :func:`bench.study.sweep.run_study`: in process or on
    ``--dask``, the given or default chunk, a progress bar on a terminal (``bar``) counting chunks."""
    from bench.study.dask_exec import chunk_runs_for, open_executor
    from bench.study.sweep import plan_tasks

    with open_executor(dask) as executor:
        chunk = chunk if chunk is not None else chunk_runs_for(executor, design.n_runs)
        n_tasks = len(plan_tasks(profs, design, chunk))
        label += f" on {dask}" if dask else ""
        with progress_bar(label, enabled=bar, total=n_tasks) as update:
            yield executor, chunk, lambda done: update(done)


def _sweep(profile, samples, vary, seed, set_, controllers, dask, chunk, as_json, png) -> None:
    from bench.profiles import load_profile
    from bench.study.controllers import controller_profiles, parse_controllers
    from bench.study.design import make_design
    from bench.study.errors import StudyConfigError
    from bench.study.sweep import SweepReducer, run_study, shown_metrics, sweep_table

    prof = load_profile(profile, set_ or ())
    if not vary:
        raise StudyConfigError("at least one --vary KEY=DIST is needed", field="--vary")
    design = make_design(prof, vary, samples=samples, seed=seed)
    profs = controller_profiles(prof, parse_controllers(controllers, prof))
    reducer = SweepReducer(profs, design.n_runs)
    label = f"sweep {prof.name}: {design.n_runs} x {len(profs)} runs"
    with _executing(profs, design, dask, chunk, label, bar=not as_json) as (executor, chunk, progress):
        summary = run_study(profs, design, executor=executor, chunk_runs=chunk, reducer=reducer, progress=progress)
    if png is not None:
        from bench.study.plots import plot_sweep

        plot_sweep(reducer.values, shown_metrics(summary), summary.limits, png,
                   title=f"{prof.name}: " + ", ".join(vary))
    typer.echo(json.dumps(summary.as_dict(), indent=2) if as_json else sweep_table(summary))
    ok = all(c.passed == c.runs for c in summary.controllers.values())
    raise typer.Exit(EXIT_PASS if ok else EXIT_FAIL)


def grid_sweep(prof: Profile, specs: list[str], dask: str | None, as_json: bool) -> int:
    """``bench sim PROFILE --sweep KEY=V1,V2,... [--dask ...]``: print the grid's table (or its rows
    as JSON: a list of ``{"overrides", "passed", "metrics", "failed_limits"}``); the exit code."""
    from bench.study.grid import grid_profiles, grid_table, make_grid, run_grid

    design = make_grid(specs)
    label = f"sim --sweep {prof.name}: {design.n_runs} runs"
    with _executing(grid_profiles(prof), design, dask, None, label, bar=not as_json) as (executor, chunk, progress):
        result = run_grid(prof, design, executor=executor, chunk_runs=chunk, progress=progress)
    typer.echo(json.dumps(result.rows, indent=2) if as_json else grid_table(result))
    return EXIT_PASS if bool(result.passed.all()) else EXIT_FAIL


def compare(profiles: Annotated[list[str], typer.Argument(help="profiles (names or YAML paths)")],
            controllers: Annotated[list[str] | None, typer.Option("--controllers", help="comma-separated controllers (default res_clf_qp,pd,pd_dob: every one this bench has)")] = None,
            mode: Annotated[str, typer.Option("--mode", help="offline (vectorised batch), lockstep or realtime (over the bus, recorded)")] = "offline",
            set_: SetOpt = None, as_json: JsonOpt = False, png: PngOpt = None) -> None:
    """Every PROFILE with every controller: a table of the judged metrics with pass/fail, overlaid plots."""
    handle_errors(_compare)(profiles, controllers, mode, set_, as_json, png)


def _compare(profiles, controllers, mode, set_, as_json, png) -> None:
    from bench.profiles import load_profile
    from bench.study.compare import compare as run_compare
    from bench.study.compare import compare_exit_code, compare_table, rows_json
    from bench.study.controllers import available_controllers, parse_controllers

    profs = [load_profile(p, set_ or ()) for p in profiles]
    names = parse_controllers(controllers) if controllers else available_controllers()
    total = len(profs) * len(names)
    with progress_bar(f"compare ({mode})", enabled=not as_json, total=total) as bar:
        rows = run_compare(profs, names, mode=mode, progress=lambda done, text: bar(done, text))
    if png is not None:
        from bench.study.plots import plot_compare

        plot_compare(rows, png)
    typer.echo(json.dumps(rows_json(rows), indent=2) if as_json else compare_table(rows))
    raise typer.Exit(compare_exit_code(rows))


def register(app: typer.Typer) -> None:
    """Add ``sweep`` and ``compare`` to the ``bench`` app."""
    app.command("sweep")(sweep)
    app.command("compare")(compare)
