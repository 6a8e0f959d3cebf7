"""``plant-emulator`` (also ``bench emulate``): the emulated SEA rig as a bus node."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from collections.abc import Callable
from typing import TYPE_CHECKING, Annotated, Any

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

if TYPE_CHECKING:
    from bench.profiles import Profile
    from bench.protocol import Codec
    from bench.recording.rigcapture import RigCaptureWriter
    from plant_emulator.core import PlantCore
    from plant_emulator.process import PlantLoopStats
    from plant_emulator.rigside import SetpointSequencer


@handle_errors
def emulate(
    profile: Annotated[str, typer.Argument(help="profile name (profiles/NAME.yaml) or path")],
    set_: Annotated[list[str] | None, typer.Option("--set", help="override a profile field, e.g. rig.k_nm_per_rad=280")] = None,
    mode: Annotated[str, typer.Option(help="realtime (wall clock) or lockstep (gated by the driver's commands)")] = "realtime",
    interface: InterfaceOpt = None,
    channel: ChannelOpt = None,
    bitrate: BitrateOpt = None,
    fd: FdOpt = False,
    data_bitrate: DataBitrateOpt = None,
    port: PortOpt = None,
    driver_node_id: Annotated[int, typer.Option(help="node id of the driver this rig is wired to")] = 1,
    duration_s: Annotated[float | None, typer.Option(help="realtime: stop after this long (default: run until stopped)")] = None,
    gate_setpoints: Annotated[bool, typer.Option(help="lockstep: also wait for each setpoint at setpoint boundaries")] = True,
    spin: Annotated[bool, typer.Option(help="busy-poll the bus (exact ticks, no wake-up latency; one core busy)")] = False,
    cpu: Annotated[int | None, typer.Option(help="pin the process to this CPU")] = None,
    stats_json: Annotated[Path | None, typer.Option(help="write the loop's timing figures here at exit")] = None,
    parent_pid: Annotated[int | None, typer.Option(help="exit when this parent process dies")] = None,
    verbose: Annotated[bool, typer.Option("--verbose", "-v")] = False,
    faults: Annotated[Path | None, typer.Option(help="JSON faults file: inject the plant's faults on its send path")] = None,
    fault_log: Annotated[Path | None, typer.Option(help="write the injections here at exit (JSON lines)")] = None,
    capture: Annotated[Path | None, typer.Option(help="record every frame heard or sent into this rig "
                                                      "capture file (see bench.recording.rigcapture)")] = None,
    sequence_tag: Annotated[int | None, typer.Option(help="realtime: send the profile's setpoints 1, 2, ... on the "
                                                          "emulated clock, in the session granted to the bench "
                                                          "request with this tag (the bench sends setpoint 0)")] = None,
) -> None:
    """Run the plant emulator: SEA physics, encoders and disturbances of PROFILE's rig, on the bus.

    Publishes EncoderFeedback every control tick, PlantTruth and a heartbeat; applies each MotorCommand
    on arrival (zero-order hold) and zero torque when commands stop.
    """
    from bench.errors import ConfigError
    from bench.faults.runlog import wrap_child_bus, write_run_log
    from bench.procutil import StopFlag
    from bench.profiles import load_profile
    from bench.transport import open_bus
    from plant_emulator.rigside import CaptureTap

    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING, format="plant-emulator: %(message)s")
    if mode not in ("realtime", "lockstep"):
        raise ConfigError(f"unknown mode {mode!r} (realtime or lockstep)", field="--mode")
    stop = StopFlag()
    _prepare_process(parent_pid, cpu, spin)
    prof = load_profile(profile, set_ or ())
    cfg = bus_config_from_options(interface, channel, bitrate, fd, data_bitrate, port)
    codec, plant = _plant(prof, driver_node_id)
    cap, seq = _rig_side(codec, prof, driver_node_id, capture, sequence_tag)
    with open_bus(cfg) as raw_bus:
        tapped = CaptureTap(raw_bus, cap) if cap is not None else raw_bus
        bus = wrap_child_bus(tapped, faults, node="plant", codec=codec, driver_node_id=driver_node_id)
        if verbose:
            echo_err(f"plant-emulator: {prof.name} ({prof.rig.kind}) {mode} on {cfg.describe()}")
        try:
            stats = _run_loop(bus, plant, lambda: bool(stop), prof, mode, duration_s=duration_s, spin=spin,
                              gate_setpoints=gate_setpoints, capture=cap, sequencer=seq)
        finally:
            write_run_log(bus, fault_log)
            if cap is not None:
                cap.close()
    figures = stats.as_dict()
    if stats_json is not None:
        stats_json.write_text(json.dumps(figures))
    if verbose:
        echo_err(f"plant-emulator: stopped: {figures}")


def _prepare_process(parent_pid: int | None, cpu: int | None, spin: bool) -> None:
    """The loop process: dies with its parent, tight timer slack, pinned; a busy-polling one yields."""
    from bench.procutil import die_with_parent, lower_priority, pin_to_cpu, set_timer_slack

    die_with_parent(parent_pid)
    set_timer_slack()
    pin_to_cpu(cpu)
    if spin:
        lower_priority()  # a busy-polling loop must yield the CPU to anything else that wakes up


def _plant(prof: Profile, driver_node_id: int) -> tuple[Codec, PlantCore]:
    """The codec and the profile's emulated rig, wired to the driver ``driver_node_id``."""
    from bench.protocol import Codec
    from plant_emulator.core import PlantConfig, PlantCore

    codec = Codec.load()
    return codec, PlantCore(codec, PlantConfig.from_profile(prof, driver_node_id=driver_node_id))


def _rig_side(codec: Codec, prof: Profile, driver_node_id: int, capture: Path | None,
              sequence_tag: int | None) -> tuple[RigCaptureWriter | None, SetpointSequencer | None]:
    """The rig capture (``--capture``) and the setpoint sequencer (``--sequence-tag``)."""
    from bench.recording.rigcapture import RigCaptureWriter
    from plant_emulator.rigside import SetpointSequencer, loop_frame_ids

    cap = None
    if capture is not None:  # sized for the profile (about 6 frames of ~20 bytes per tick); grows if needed
        cap = RigCaptureWriter(capture, loop_ids=loop_frame_ids(codec, driver_node_id),
                               size_hint=int(prof.n_ticks * 160) + (1 << 20))
    seq = SetpointSequencer(codec, prof, driver_node_id, sequence_tag) if sequence_tag is not None else None
    return cap, seq


def _run_loop(bus: Any, plant: PlantCore, should_stop: Callable[[], bool], prof: Profile, mode: str, *,
              duration_s: float | None, spin: bool, gate_setpoints: bool, capture: RigCaptureWriter | None,
              sequencer: SetpointSequencer | None) -> PlantLoopStats:
    """The plant's loop in ``mode`` until stopped (realtime: or ``duration_s``); its figures."""
    from bench.procutil import NoGC
    from plant_emulator.process import run_lockstep, run_realtime

    if mode == "realtime":
        max_ticks = None if duration_s is None else int(round(duration_s * prof.controller.rate_hz))
        with NoGC():
            return run_realtime(bus, plant, should_stop, max_ticks=max_ticks, spin=spin,
                                capture=capture, sequencer=sequencer)
    return run_lockstep(bus, plant, should_stop, n_ticks=prof.n_ticks, setpoint_period_ticks=prof.setpoint_decimation,
                        gate_setpoints=gate_setpoints, spin=spin, sequencer=sequencer, capture=capture)


def main() -> None:
    """Console-script entry point."""
    typer.run(emulate)


if __name__ == "__main__":
    main()
