"""``bench``: the SEA bench's command line (thin: parse, call one library function, map errors).

Exit codes: 0 every limit passed, 1 a limit failed, 2 invalid input, 3 the run could not complete,
4 the run is INVALID (the rig did not keep real time: no verdict).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Annotated

import typer

from bench.cli_progress import progress_bar
from bench.cli_study import DaskOpt
from bench.cli_common import (
    EXIT_ABORTED,
    EXIT_FAIL,
    EXIT_PASS,
    EXIT_RUN_INVALID,
    BitrateOpt,
    ChannelOpt,
    DataBitrateOpt,
    FdOpt,
    InterfaceOpt,
    PortOpt,
    bus_config_from_options,
    echo_err,
    handle_errors,
    is_tty,
)

app = typer.Typer(
    name="bench",
    help="HIL test bench for RES-CLF QP torque control of series elastic actuators over CAN.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

ProfileArg = Annotated[str, typer.Argument(help="profile name (see `bench profiles`) or path to a YAML file")]
SetOpt = Annotated[list[str] | None, typer.Option("--set", help="override a field: --set controller.eps_inv=900 (repeatable)")]
OutOpt = Annotated[Path | None, typer.Option("--output", "-o", help="recording (MCAP); default runs/<profile>-<mode>-<time>.mcap")]
JsonOpt = Annotated[bool, typer.Option("--json", help="print the report as JSON on stdout")]
PngOpt = Annotated[Path | None, typer.Option("--png", help="write the run's plot (Fig. 2-5 style) here")]


def _emit_report(report, path: Path | None, as_json: bool) -> int:
    from bench.report.judge import report_json
    from bench.report.table import metrics_table

    if as_json:
        typer.echo(report_json(report))
    else:
        typer.echo(metrics_table(report))
        if path is not None:
            typer.echo(f"recording: {path}")
    return verdict_exit_code(report.verdict)


def verdict_exit_code(verdict: str) -> int:
    """0 PASS, 1 FAIL, 4 INVALID."""
    return {"PASS": EXIT_PASS, "FAIL": EXIT_FAIL, "INVALID": EXIT_RUN_INVALID}.get(verdict, EXIT_ABORTED)


@app.command()
@handle_errors
def sim(profile: ProfileArg, set_: SetOpt = None, output: OutOpt = None, as_json: JsonOpt = False,
        png: PngOpt = None,
        sweep: Annotated[list[str] | None, typer.Option("--sweep", help="KEY=V1,V2,... (repeatable; every combination through the vectorised batch, as `bench sweep`; no recording)")] = None,
        dask: DaskOpt = None) -> None:
    """Run PROFILE offline (no bus: the same nodes and frames in one process), record and judge it."""
    from bench.errors import ConfigError
    from bench.profiles import load_profile
    from bench.recording.metadata import default_output
    from bench.sim.offline import simulate

    prof = load_profile(profile, set_ or ())
    if sweep:
        from bench.cli_study import grid_sweep

        raise typer.Exit(grid_sweep(prof, sweep, dask, as_json))
    if dask is not None:
        raise ConfigError("only with --sweep (a single run is not split over workers)", field="--dask")
    out = output or default_output(prof, "offline")
    raise typer.Exit(_emit_report(simulate(prof, out, png=png).report, out, as_json))


@app.command()
@handle_errors
def run(
    profile: ProfileArg,
    set_: SetOpt = None,
    mode: Annotated[str, typer.Option(help="realtime (wall clock, 5 kHz) or lockstep (deterministic)")] = "realtime",
    interface: InterfaceOpt = None,
    channel: ChannelOpt = None,
    bitrate: BitrateOpt = None,
    fd: FdOpt = False,
    data_bitrate: DataBitrateOpt = None,
    port: PortOpt = None,
    attach: Annotated[bool, typer.Option("--attach", help="start no children: run against the driver already on the bus")] = False,
    node_id: Annotated[int, typer.Option(help="driver node id")] = 1,
    driver_exe: Annotated[Path | None, typer.Option(help="run this executable as the motor-driver child (e.g. firmware/build/sea-driver)")] = None,
    output: OutOpt = None,
    as_json: JsonOpt = False,
    png: PngOpt = None,
    live: Annotated[bool, typer.Option("--live", help="serve the run live to Foxglove (WebSocket, 127.0.0.1:8765)")] = False,
    live_at: Annotated[str | None, typer.Option("--live-at", help="HOST:PORT of the live view (implies --live; a non-loopback host serves the LAN)")] = None,
    retries: Annotated[int, typer.Option("--retries", min=0, max=100, help="rerun an INVALID run (the rig did not keep real time) up to N times; every attempt is recorded")] = 2,
) -> None:
    """Run PROFILE over CAN: plant emulator and motor driver as child processes (or --attach), recorded and judged."""
    from bench.profiles import load_profile
    from bench.runner.run import RunOptions, run_on_bus
    from bench.recording.metadata import default_output

    prof = load_profile(profile, set_ or ())
    cfg = bus_config_from_options(interface, channel, bitrate, fd, data_bitrate, port)
    first = output or default_output(prof, "attached" if attach else mode)
    from bench.live import parse_address

    live_addr = parse_address(live_at) if (live or live_at is not None) else None
    base = RunOptions(bus=cfg, output=first, mode=mode, attach=attach, driver_node_id=node_id, png=png,
                      live=live_addr, driver_exe=driver_exe)
    if not as_json:
        echo_err(f"bench: {prof.name} {mode} on {cfg.describe()} for {prof.duration_s:g} s")
    echo_err(f"bench: listen with: {cfg.listen_command()}")
    if live_addr is not None:
        echo_err(f"bench: live view on ws://{live_addr[0]}:{live_addr[1]} (Foxglove: open a WebSocket connection; "
                 "layout docs/foxglove/sea-bench-layout.json)")
    attempts: list[dict] = []
    for i in range(retries + 1):
        out = first if i == 0 else first.with_name(f"{first.stem}.retry{i}{first.suffix}")
        label = f"{prof.name} {mode}" + (f" (attempt {i + 1})" if i else "")
        with progress_bar(label, enabled=not as_json and prof.duration_s >= 2.0) as bar:
            outcome = run_on_bus(prof, dataclasses.replace(base, output=out), progress=bar)
        reason = outcome.report.invalid_reason if outcome.report is not None else None
        attempts.append({"recording": str(out), "verdict": outcome.verdict, "invalid_reason": reason})
        if outcome.verdict != "INVALID":
            break
        more = i < retries
        echo_err(f"bench: attempt {i + 1} INVALID ({reason}); recording kept: {out}"
                 + ("; running again" if more else ""))
    report = outcome.report
    extra = {"attempts": attempts, "recording": str(out)}
    if outcome.aborted and outcome.verdict != "INVALID":
        echo_err(f"error: run aborted: {outcome.aborted}; driver disabled, children stopped; recording: {out}")
        if as_json and report is not None:
            typer.echo(json.dumps({"aborted": outcome.aborted, **report.as_dict(), **extra}, indent=2))
        raise typer.Exit(EXIT_ABORTED)
    if as_json:
        body = {**report.as_dict(), **extra}
        if outcome.aborted:
            body["aborted"] = outcome.aborted
        typer.echo(json.dumps(body, indent=2, sort_keys=True))
        raise typer.Exit(verdict_exit_code(report.verdict))
    raise typer.Exit(_emit_report(report, out, as_json))


@app.command()
@handle_errors
def report(recording: Annotated[Path, typer.Argument(help="a run's MCAP recording")], png: PngOpt = None,
           as_json: JsonOpt = False,
           profile: Annotated[str | None, typer.Option("--profile", help="judge against this profile (name or path) instead of the attached one")] = None) -> None:
    """Judge a recording again, from the recording alone (its profile, DBC and frames)."""
    from bench.profiles import load_profile
    from bench.report.judge import judge_recording

    prof = load_profile(profile) if profile is not None else None
    raise typer.Exit(_emit_report(judge_recording(recording, png=png, profile=prof), None, as_json))


@app.command()
@handle_errors
def profiles() -> None:
    """List the shipped profiles."""
    from bench.profiles import list_profiles, load_profile

    for name in list_profiles():
        p = load_profile(name)
        typer.echo(f"{name:16s} {p.rig.kind:14s} {p.duration_s:5.2f} s  {p.description.splitlines()[0] if p.description else ''}")


@app.command()
@handle_errors
def schema() -> None:
    """Print the profile JSON Schema (generated from the validator; shipped as profiles/profile.schema.json)."""
    from bench.profiles.json_schema import schema_text

    typer.echo(schema_text(), nl=False)


@app.command()
@handle_errors
def paper(output: Annotated[Path, typer.Option("--output", "-o", help="directory for the PNGs and paper.json")] = Path("paper_out"),
          quick: Annotated[bool, typer.Option(help="shorter runs (for smoke tests)")] = False,
          as_json: JsonOpt = False) -> None:
    """Reproduce the paper's Fig. 2-5, Theorem 1 and the feedforward comparison (PNGs and a JSON table)."""
    from bench import paper as paper_mod

    with progress_bar("reproducing the paper (Fig. 2-5, Theorem 1, feedforward)", enabled=not as_json, total=None):
        result = paper_mod.reproduce(output, quick=quick)
    typer.echo(json.dumps(result, indent=2) if as_json else paper_mod.main_table_text(result))


@app.command()
@handle_errors
def recover(recording: Annotated[Path, typer.Argument(help="a cut-off MCAP recording")],
            output: Annotated[Path | None, typer.Option("--output", "-o", help="default: RUN.recovered.mcap")] = None) -> None:
    """Turn a cut-off recording (the bench was killed) into a valid, indexed one."""
    from bench.recording.recover import recover as do_recover

    res = do_recover(recording, output)
    state = "was cut off" if res.truncated else "was complete"
    typer.echo(f"{recording} {state}; kept {res.messages} messages on {res.channels} channels -> {res.output}")
    _recovered_loop_topics(res.output)


def _recovered_loop_topics(path: Path) -> None:
    """A recovered run's judged ticks as /loop/tick (so Foxglove plots it), when it can be judged."""
    from bench.errors import BenchError
    from bench.report.judge import judge_and_amend

    try:
        judge_and_amend(path, with_metrics=False)
    except BenchError as exc:
        echo_err(f"bench: {path}: no /loop/tick (the recording cannot be judged: {exc})")


@app.command()
@handle_errors
def faults(profile: Annotated[str, typer.Option("--profile", help="profile each fault run uses")] = "step",
           only: Annotated[list[str] | None, typer.Option("--only", help="run only this fault class (repeatable)")] = None,
           repeat: Annotated[int, typer.Option(help="runs per fault class (times pooled for p50/max)")] = 1,
           duration_s: Annotated[float, typer.Option(help="duration of each run, s")] = 1.0,
           driver_exe: Annotated[Path | None, typer.Option(help="motor-driver child of every run (e.g. firmware/build/sea-driver)")] = None,
           set_: SetOpt = None, as_json: JsonOpt = False) -> None:
    """Fault matrix: every fault class against the realtime loop (one short `bench run` each), as a table.

    Exit 0 when no row has a torque-limit violation or a bad frame used and every recording is intact.
    """
    import sys

    from bench.runner.fault_matrix import format_table, matrix_ok, rows_json, run_matrix, select

    n_rows = len(select(only))  # one progress call per row (its repeats pooled)
    with progress_bar("fault matrix", enabled=not as_json, total=n_rows) as bar:
        done = [0]

        def row_done(msg: str) -> None:
            done[0] += 1
            if is_tty():
                bar(done[0], msg.split(":")[0])
            else:
                print(msg, file=sys.stderr, flush=True)

        rows = run_matrix(profile, only=only, repeat=repeat, duration_s=duration_s, overrides=set_ or (),
                          progress=None if as_json else row_done, driver_exe=driver_exe)
    typer.echo(rows_json(rows) if as_json else format_table(rows))
    raise typer.Exit(EXIT_PASS if matrix_ok(rows) else EXIT_FAIL)


@app.command()
@handle_errors
def mutants(profile: Annotated[list[str] | None, typer.Option("--profile", help="profile to run the mutants on (repeatable; default: every shipped one)")] = None,
            only: Annotated[list[str] | None, typer.Option("--only", help="run only this mutant (repeatable)")] = None,
            set_: SetOpt = None, as_json: JsonOpt = False) -> None:
    """Mutant matrix: deliberately broken bench variants, offline, judged by each profile's own limits.

    Exit 0 when every unmutated profile passes and every applicable mutant fails (or is exempted by the
    profile, with its reason), else 1.
    """
    import sys

    from bench.mutants.matrix import format_table, matrix_ok, rows_json, run_matrix

    rows = run_matrix(profile or None, only=only, overrides=set_ or (),
                      progress=None if as_json else (lambda m: print(m, file=sys.stderr, flush=True)))
    typer.echo(rows_json(rows) if as_json else format_table(rows))
    raise typer.Exit(EXIT_PASS if matrix_ok(rows) else EXIT_FAIL)


def _register_roles() -> None:
    from bench.driver.cli import drive
    from plant_emulator.cli import emulate

    app.command("emulate", help="Run only the plant emulator (HIL against any driver). Same as `plant-emulator`.")(emulate)
    app.command("drive", help="Run only the motor driver. Same as `motor-driver`.")(drive)
    from bench.cli_study import register as register_study  # bench sweep, bench compare

    register_study(app)


_register_roles()


def main() -> None:
    """Console-script entry point."""
    app()


if __name__ == "__main__":
    main()
