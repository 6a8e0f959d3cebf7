"""``motor-driver`` (also ``bench drive``): the RES-CLF QP driver as a bus node."""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from typing import Annotated

import typer

from bench.cli_common import (
    BitrateOpt,
    ChannelOpt,
    DataBitrateOpt,
    FdOpt,
    InterfaceOpt,
    PortOpt,
    bus_config_from_options,
    echo_err,
    handle_errors,
)


@handle_errors
def drive(
    interface: InterfaceOpt = None,
    channel: ChannelOpt = None,
    bitrate: BitrateOpt = None,
    fd: FdOpt = False,
    data_bitrate: DataBitrateOpt = None,
    port: PortOpt = None,
    node_id: Annotated[int, typer.Option(help="driver (axis) node id, 1..13")] = 1,
    rate_hz: Annotated[float, typer.Option(help="control rate the encoder frames arrive at (rate estimator)")] = 5000.0,
    spin: Annotated[bool, typer.Option(help="busy-poll the bus (no wake-up latency; keeps one core busy)")] = False,
    cpu: Annotated[int | None, typer.Option(help="pin the process to this CPU")] = None,
    parent_pid: Annotated[int | None, typer.Option(help="exit when this parent process dies")] = None,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="log state changes to stderr")] = False,
    faults: Annotated[Path | None, typer.Option(help="JSON faults file: inject the driver's faults on its send path")] = None,
    fault_log: Annotated[Path | None, typer.Option(help="write the injections here at exit (JSON lines)")] = None,
    first_session: Annotated[int | None, typer.Option(
        help="first session value to grant, 1..65535 (default: random, as a real driver after boot; "
             "fixed for deterministic lockstep runs)")] = None,
    stats_json: Annotated[Path | None, typer.Option(help="write the loop's counters and stalls here at exit")] = None,
) -> None:
    """Run the motor driver: RES-CLF QP torque control on encoder frames and setpoints from the bus.

    Starts DISABLED; enabled only by a DriverControl ENABLE frame; parameters by ParamSet while disabled.
    """
    from bench.driver.core import DriverConfig, DriverCore
    from bench.driver.process import run_driver
    from bench.errors import ConfigError
    from bench.faults.runlog import wrap_child_bus, write_run_log
    from bench.procutil import NoGC, StopFlag, die_with_parent, lower_priority, pin_to_cpu, set_timer_slack
    from bench.protocol import Codec
    from bench.transport import open_bus

    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING, format="motor-driver: %(message)s")
    if not 1 <= node_id <= 13:
        raise ConfigError(f"node id {node_id} out of range 1..13", field="--node-id")
    if not 0 < rate_hz <= 20000:
        raise ConfigError(f"rate {rate_hz} Hz out of range (0, 20000]", field="--rate-hz")
    stop = StopFlag()
    die_with_parent(parent_pid)
    set_timer_slack()
    pin_to_cpu(cpu)
    if spin:
        lower_priority()  # a busy-polling loop must yield the CPU to anything else that wakes up
    if first_session is not None and not 1 <= first_session <= 0xFFFF:
        raise ConfigError(f"first session {first_session} out of range 1..65535", field="--first-session")
    if first_session is None:
        first_session = int.from_bytes(os.urandom(2), "little") or 1
    cfg = bus_config_from_options(interface, channel, bitrate, fd, data_bitrate, port)
    codec = Codec.load()
    core = DriverCore(codec, DriverConfig(node_id=node_id, control_rate_hz=rate_hz, first_session=first_session))
    with open_bus(cfg) as raw_bus:
        bus = wrap_child_bus(raw_bus, faults, node="driver", codec=codec, driver_node_id=node_id)
        if verbose:
            echo_err(f"motor-driver: node {node_id} on {cfg.describe()}")
        try:
            with NoGC():
                stats = run_driver(bus, core, lambda: bool(stop), spin=spin)
        finally:
            write_run_log(bus, fault_log)
    if stats_json is not None:
        stats_json.write_text(json.dumps(stats.as_dict()))
    if verbose:
        echo_err(f"motor-driver: stopped; {stats.commands} commands, {core.rejected_frames} frames rejected")


def main() -> None:
    """Console-script entry point."""
    typer.run(drive)


if __name__ == "__main__":
    main()
