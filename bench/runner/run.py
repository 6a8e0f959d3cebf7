"""``bench run``: a profile against a driver over a real bus, recorded and judged.

Sequence (the same frames the offline simulator puts on its in-process bus, see bench/session.py):
start the plant emulator and the motor driver as child processes (not with ``attach``), wait for their
heartbeats (refusing a protocol-version mismatch), send every parameter and wait for its ack, send
setpoint 0 and ENABLE, stream setpoints (realtime: on the wall clock at the profile's setpoint rate;
lockstep: setpoint k as soon as the command for tick k*m - 1 is on the bus), then DISABLE and stop the
children. Every frame heard on the bus is recorded. Whatever happens (Ctrl-C, a child dying, a node
going silent) the driver is disabled, the children are stopped and the recording is finished; the
error then says what happened and where the recording is.

Fault injection (a profile's ``faults:``, see :mod:`bench.faults`): the plant's and the driver's bus
faults go to the children in a faults file (``--faults``; each wraps its bus in a FaultyBus armed by
the run's first setpoint and writes ``--fault-log`` at exit); the bench's own wrap the bench's bus
(armed by its first setpoint, or by its first ParamSet when a bench fault targets ParamSet, so that
parameter faults can hit the configuration phase). Process faults (``stop_process`` /
``kill_process`` of the plant or the driver) are executed here at ``t_start_s`` after the first
setpoint (``target: bench`` is for an outer harness, e.g. ``bench faults``). In the MCAP
(``/bench/events``): ``fault_injected`` (every injection of every node at its wall-clock time; the
children's are merged after they stop), ``driver_state`` / ``plant_state`` (each change of a node's
heartbeat state or fault code, with its RejectedFrames count), ``child_frozen``. Every frame the bench
puts on the wire, injected ones included, is recorded as sent. A child that stops sending heartbeats
for :data:`HEARTBEAT_SILENCE_S` while streaming (e.g. SIGSTOP) ends the run like a dead one. After an
abort the bench keeps recording for :data:`LINGER_S` so the nodes' reactions are in the file. In
realtime the captured frames are flushed to disk every :data:`FLUSH_PERIOD_S`, so a killed bench loses
at most about that much of its recording (``bench recover``).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from bench.driver.core import DriverConfig
from bench.errors import ConfigError, ProtocolError, RunError, TransportError
from bench.faults import process_faults
from bench.profiles import Profile, profile_to_dict
from bench.protocol import Codec
from bench.recording.writer import RunWriter
from bench.recording.rigcapture import control_path, rig_capture_path
from bench.report.judge import TIMING_EVENT, Report, judge_and_amend
from bench.procutil import NoGC, SigintLatch
from bench.runner import rigstream, rigtime
from bench.runner.node import HEARTBEAT_SILENCE_S, BenchNode, WireTap
from bench.runner.children import Children, make_workdir
from bench.runner.benchstream import stream_lockstep, stream_realtime
from bench.runner.driverctl import configure, linger, meet_nodes, send_stop, shutdown
from bench.runner import faultwire
from bench.runner.faultwire import ProcessFaults, merge_child_logs, wrap_bench_bus
from bench.runner.timing import traffic_from_counts
from bench.session import BenchFrames
from bench.recording.metadata import recording_metadata
from bench.transport import BusConfig, open_bus

#: after an abort, keep recording this long (the watchdog reactions of the nodes: 20-50 ms timeouts)
LINGER_S = 0.15
#: realtime: write the captured frames to the file at least this often (a killed bench loses less)
FLUSH_PERIOD_S = 0.04


@dataclass(frozen=True)
class RunOptions:
    """How to run: mode, bus, where to record, and whether to start children or attach."""

    bus: BusConfig
    output: Path
    mode: str = "realtime"
    attach: bool = False
    driver_node_id: int = 1
    startup_timeout_s: float = 20.0
    reply_timeout_s: float = 2.0
    png: Path | None = None
    #: children busy-poll the bus and are pinned to their own CPUs (see README, "Timing")
    spin: str = "both"  # which children busy-poll: none, plant, driver, both (see README, Timing)
    pin_cpus: bool = True
    #: run this executable as the motor-driver child (e.g. firmware/build/sea-driver) instead of bench.driver
    driver_exe: Path | None = None
    #: called as hook(fraction_done, {child name: pid}) while streaming (fault injection, tests)
    hook: Callable[[float, dict[str, int]], None] | None = None
    #: serve the run live over the Foxglove WebSocket protocol at (host, port) (see bench/live.py)
    live: tuple[str, int] | None = None
    #: realtime with children: who sends setpoints 1, 2, ... and records the run: "rig" (the plant
    #: emulator, on its emulated clock; the bench sleeps, see bench/runner/rigstream.py) or "bench"
    sequencer: str = "rig"

    def __post_init__(self) -> None:
        if self.mode not in ("realtime", "lockstep"):
            raise ConfigError(f"unknown mode {self.mode!r} (realtime or lockstep)", field="--mode")
        if not 1 <= self.driver_node_id <= 13:
            raise ConfigError(f"driver node id {self.driver_node_id} out of range 1..13", field="--node-id")
        if self.sequencer not in ("rig", "bench"):
            raise ConfigError(f"unknown sequencer {self.sequencer!r} (rig or bench)", field="--sequencer")
        if self.attach and self.mode != "realtime":
            raise ConfigError("--attach runs against a real driver: realtime only", field="--mode")
        if self.driver_exe is not None and not (Path(self.driver_exe).is_file() and os.access(self.driver_exe, os.X_OK)):
            raise ConfigError(f"{self.driver_exe} is not an executable file (make -C firmware builds "
                              "firmware/build/sea-driver)", field="--driver-exe")


@dataclass
class RunOutcome:
    """The judged run (``report``) and where it was recorded; ``aborted`` says why it did not finish."""

    path: Path
    report: Report | None
    timing: dict[str, Any] = field(default_factory=dict)
    aborted: str | None = None
    #: the abort was a driver watchdog that a stall of the rig tripped (then INVALID, not ABORTED)
    aborted_by_stall: bool = False
    #: seconds from the end of the setpoint stream (or the abort) to the recording being finished (before judging)
    finished_s: float | None = None

    @property
    def verdict(self) -> str:
        """``PASS``, ``FAIL``, ``INVALID`` (the rig did not keep real time) or ``ABORTED`` (it did
        not complete: Ctrl-C, a child died, a node went silent, a driver fault of its own)."""
        if self.aborted:
            return "INVALID" if self.aborted_by_stall else "ABORTED"
        return self.report.verdict if self.report is not None else "ABORTED"


@dataclass
class _Run:
    """One ``bench run``'s parts: those made before the bus is opened, then the rest as the run goes
    (None until made); :func:`_tear_down` releases them whatever happened."""

    profile: Profile
    opts: RunOptions
    codec: Codec
    workdir: Path  # the children's profile, stats and fault files (removed when the recording is done)
    children: Children
    writer: RunWriter
    #: lockstep: the offline simulator's tag (same bytes); otherwise a fresh one, so that two benches
    #: asking one driver for a session at once each know which grant is theirs
    tag: int
    rig_seq: bool  # the plant emulator sends setpoints 1, 2, ... (bench/runner/rigstream.py)
    by_rig: bool  # ... and records
    #: beside the recording, not in the work dir: a killed bench leaves it for `bench recover`
    capture: Path
    t_run: list[int] = field(default_factory=lambda: [0, 0])  # wall ns: the stream began, ended
    bus: Any = None
    bf: BenchFrames | None = None
    s: BenchNode | None = None
    fault_files: dict[str, tuple[Path, Path]] = field(default_factory=dict)
    pfaults: ProcessFaults | None = None
    live: Any = None
    aborted: str | None = None
    t_abort_mono: float | None = None  # time.monotonic() when the run was aborted

    @property
    def stats_path(self) -> Path:
        """Where the plant emulator writes its loop figures at exit."""
        return self.workdir / "plant_stats.json"

    @property
    def driver_stats_path(self) -> Path:
        """Where the Python motor driver writes its stall figures at exit."""
        return self.workdir / "driver_stats.json"


def run_on_bus(profile: Profile, opts: RunOptions, *, codec: Codec | None = None,
               progress: Callable[[float], None] | None = None) -> RunOutcome:
    """Run ``profile`` over ``opts.bus`` and judge it. Never leaves a child running.

    Set up (:func:`_prepare`), open the bench's bus, start the children, configure the driver and stream
    (:func:`_run_profile`), tear down whatever happened (:func:`_tear_down`), finish and judge (:func:`_finish`).
    """
    r = _prepare(profile, opts, codec or Codec.load())
    try:
        _open_bench(r)
        if not opts.attach:
            _start_children(r)
        _run_profile(r, progress)
    except KeyboardInterrupt:
        r.aborted, r.t_abort_mono = "interrupted (Ctrl-C)", time.monotonic()
    except (RunError, TransportError, ProtocolError) as exc:  # the recording is finished all the same
        r.aborted, r.t_abort_mono = str(exc), time.monotonic()
    finally:
        _tear_down(r)
    return _finish(r)


def _prepare(profile: Profile, opts: RunOptions, codec: Codec) -> _Run:
    """Refuse what cannot run; the work dir with the children's profile; the recording, opened."""
    if opts.driver_exe and not opts.attach and faultwire.faults_for_node(profile.faults, "driver"):
        raise ConfigError(f"{opts.driver_exe} has no fault injector: this profile's driver-side faults need the "
                          "Python motor-driver", field="--driver-exe")
    meta, attachments = recording_metadata(profile, codec, mode="attached" if opts.attach else opts.mode,
                                           transport=opts.bus.describe())
    workdir = make_workdir()
    (workdir / "profile.yaml").write_text(yaml.safe_dump(profile_to_dict(profile), sort_keys=False))
    children = Children(workdir)
    writer = RunWriter(opts.output, codec=codec, metadata=meta, attachments=attachments, capture=True)
    tag = 1 if opts.mode == "lockstep" else int.from_bytes(os.urandom(2), "little")
    rig_seq = rigstream.rig_runs_sequence(opts.mode, opts.attach, profile, opts.sequencer)
    return _Run(profile, opts, codec, workdir, children, writer, tag, rig_seq,
                rigstream.rig_records(opts.mode, rig_seq), rig_capture_path(Path(opts.output)))


def _open_bench(r: _Run) -> None:
    """The bench's bus (recorded by a WireTap, under the bench's own fault injector) and its node."""
    opts = r.opts
    tap = WireTap(open_bus(opts.bus), r.writer)
    r.bus = wrap_bench_bus(tap, r.profile, r.codec, r.writer, opts.driver_node_id)
    s = r.s = BenchNode(r.bus, r.writer, r.codec, r.children, opts.driver_node_id)
    s.tap = tap
    if opts.live is not None:
        from bench.live import LiveView

        r.live = s.live = LiveView(r.codec, opts.live, driver_node_id=opts.driver_node_id)
        r.writer.event_listeners.append(r.live.event)
    if opts.mode == "realtime":
        s.flush_period_s = FLUSH_PERIOD_S


def _start_children(r: _Run) -> None:
    """Start the motor driver and the plant emulator (with their fault files); arm the process faults."""
    r.fault_files = faultwire.fault_files(r.profile, r.workdir, r.codec)
    plant_args, driver_args = _child_args(r)
    exe = r.opts.driver_exe
    r.children.start("motor-driver", driver_args, program=str(exe) if exe else None)
    if exe:
        r.writer.event(time.time_ns(), "driver_child", program=str(exe))
    r.children.start("plant-emulator", plant_args)
    pf = process_faults(r.profile.faults)
    if pf:
        r.pfaults = r.s.process_faults = ProcessFaults(pf, r.children, r.writer)


def _child_args(r: _Run) -> tuple[list[str], list[str]]:
    """The plant emulator's and the motor driver's command lines (after the interpreter or program)."""
    opts, profile = r.opts, r.profile
    bus_args = opts.bus.cli_args()
    plant = ["-m", "plant_emulator", str(r.workdir / "profile.yaml"), "--mode", opts.mode, *bus_args,
             "--driver-node-id", str(opts.driver_node_id), "--stats-json", str(r.stats_path)]
    driver = [*([] if opts.driver_exe else ["-m", "bench.driver"]), *bus_args, "--node-id", str(opts.driver_node_id),
              "--rate-hz", repr(profile.controller.rate_hz)]
    if opts.mode == "lockstep":  # the offline simulator's session value: the same bytes on the bus
        driver += ["--first-session", str(DriverConfig().first_session)]
    if not opts.driver_exe:  # the C driver keeps no stall statistics
        driver += ["--stats-json", str(r.driver_stats_path)]
    for node, args in (("plant", plant), ("driver", driver)):
        if node in r.fault_files:
            ff, log = r.fault_files[node]
            args += ["--faults", str(ff), "--fault-log", str(log)]
    # Lockstep does not poll: polling would remove two wake-ups a tick (measured with the plant sending the
    # setpoints: sine 4,100 -> 6,800-7,100 ticks/s on this 2-vCPU host), but the polling pair then starves
    # every other listener on such a host (python-can's logger dropped frames of the run: tests/test_can_mcap.py)
    spins = opts.mode == "realtime"
    if spins and opts.spin in ("plant", "both"):
        plant.append("--spin")
    if spins and opts.spin in ("driver", "both"):
        driver.append("--spin")
    ncpu = os.cpu_count() or 1
    if opts.pin_cpus and ncpu >= 2:  # the two loop processes on the last two CPUs, one each
        plant += ["--cpu", str(ncpu - 2)]
        driver += ["--cpu", str(ncpu - 1)]
    if r.rig_seq:
        plant += ["--sequence-tag", str(r.tag)]
    if r.by_rig:
        plant += ["--capture", str(r.capture)]
    return plant, driver


def _run_profile(r: _Run, progress: Callable[[float], None] | None) -> None:
    """Meet the nodes, configure the driver, stream the profile (watching the nodes), disable the driver."""
    s, opts, profile = r.s, r.opts, r.profile
    meet_nodes(s, r.codec, attach=opts.attach, timeout_s=opts.startup_timeout_s)
    bf = r.bf = BenchFrames(r.codec, profile, opts.driver_node_id, request_tag=r.tag)
    configure(s, bf, lockstep=opts.mode == "lockstep", reply_timeout_s=opts.reply_timeout_s)
    progress = _with_hook(progress, opts.hook, r.children)
    r.t_run[0] = time.time_ns()
    r.writer.count_traffic = True
    s.watch_silence = not opts.attach
    t = profile.timeouts
    s.silence_s = max(HEARTBEAT_SILENCE_S, 2.5 * max(t.setpoint_s, t.encoder_s, t.command_s))
    with NoGC():  # a gen-2 collection over the recorded frames stalls the bench for tens of ms
        if r.by_rig:
            lockstep_reply_s = opts.reply_timeout_s if opts.mode == "lockstep" else None
            rigstream.stream_by_rig(s, bf, profile, r.capture, progress, lockstep_reply_s)
        elif opts.mode == "lockstep":
            stream_lockstep(s, bf, profile, opts.reply_timeout_s, progress)
        else:
            stream_realtime(s, bf, profile, progress)
    r.t_run[1] = time.time_ns()
    r.writer.count_traffic = False
    s.watch_silence = False
    send_stop(s, bf, "DISABLE", opts.reply_timeout_s)


def _tear_down(r: _Run) -> None:
    """Whatever happened: the rig's recording taken over or imported, the driver disabled, the
    children stopped, the bus and the live view closed."""
    s = r.s
    r.t_run[1] = r.t_run[1] or time.time_ns()
    if s is not None:
        s.watch_silence = False
        if r.by_rig and not s.record and rigstream.plant_stopped_recording(r.capture, s):
            _resume_recording(s, r.capture, r.t_run)  # the rig's recorder is gone: the bench takes over
    if r.bus is not None and r.bf is not None:
        shutdown(r.bus, r.bf, r.writer, s)
    if r.aborted and s is not None:
        linger(s, LINGER_S)
    if r.pfaults is not None:
        r.pfaults.release_all()
    if r.by_rig and s is not None and not s.record:  # the plant records: let it take the last frames
        rigstream.wait_recorded(s, r.capture, time.monotonic())
    r.children.stop()
    if r.bus is not None:
        r.bus.close()
    if r.live is not None:
        r.live.close()
    if r.by_rig and s is not None and not s.capture_imported and r.capture.exists():
        with SigintLatch() as latch:  # a Ctrl-C now must not leave the recording half written
            rigstream.import_capture(s, r.capture, r.t_run)
        if latch.fired and not r.aborted:
            r.aborted = "interrupted (Ctrl-C)"


def _finish(r: _Run) -> RunOutcome:
    """Finish the recording (not to be cut by a Ctrl-C), drop the imported rig capture, judge."""
    with SigintLatch() as latch:
        timing, invalid = _finish_recording(r)
    s, output = r.s, Path(r.opts.output)
    if s is not None and s.capture_imported:  # it is in the recording now
        for p in (r.capture, control_path(r.capture)):
            p.unlink(missing_ok=True)
    if latch.fired:  # after the run: the recording is finished; not judged
        return RunOutcome(output, None, timing, "interrupted (Ctrl-C)")
    end = s.t_stream_end_mono if s is not None and s.t_stream_end_mono is not None else r.t_abort_mono
    finished_s = time.monotonic() - end if end is not None else None
    report = judge_and_amend(r.opts.output, png=r.opts.png)  # /metrics and /loop/tick into the finished file
    return RunOutcome(output, report, timing, r.aborted, invalid, finished_s)


def _finish_recording(r: _Run) -> tuple[dict[str, Any], bool]:
    """After the children are gone: their logs, stats and stalls into the recording, which is then
    finished. Returns the timing figures and whether an abort was the rig's stall (INVALID)."""
    s, writer, aborted = r.s, r.writer, r.aborted
    merge_child_logs(writer, r.fault_files)
    timing = _timing(r.stats_path, writer, r.t_run)
    rig = rigtime.collect(r.stats_path, r.driver_stats_path, s, writer) if r.opts.mode == "realtime" else None
    shutil.rmtree(r.workdir, ignore_errors=True)  # child stderr was quoted in any abort message
    if s is not None and s.cpu_pct is not None:
        timing["bench_cpu_pct"] = s.cpu_pct
    if rig is not None:
        timing.update(rig.timing)
    invalid = None
    if aborted:
        writer.event(time.time_ns(), "run_aborted", reason=aborted)
        if rig is not None and not aborted.startswith("interrupted"):
            invalid = rigtime.stall_behind_abort(aborted, s, rig, r.profile)
        if invalid is not None:
            writer.event(time.time_ns(), rigtime.INVALID_EVENT, reason=invalid)
    writer.event(r.t_run[1], TIMING_EVENT, **timing)
    writer.close()  # the recording is finished now, whatever the judge makes of it
    return timing, bool(aborted) and invalid is not None


def _resume_recording(s: BenchNode, capture: Path, t_run: list[int]) -> None:
    """The plant stopped recording before the run ended: import what it recorded, then record what
    the bench hears after it (frames queued before the plant's last one are its, already imported)."""
    rigstream.import_capture(s, capture, t_run)
    s.record = True
    if s.tap is not None:
        s.tap.record = True
    s.writer.event(time.time_ns(), "bench_records", after_ns=s.record_after_ns,
                   reason="the plant emulator stopped recording before the end of the run")


def _with_hook(progress, hook, children: Children):
    if hook is None:
        return progress
    pids = {c.name: c.proc.pid for c in children.items}

    def both(frac: float) -> None:
        hook(frac, pids)
        if progress is not None:
            progress(frac)

    return both


def _timing(stats_path: Path, writer: RunWriter, t_run: list[int]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    try:
        plant = json.loads(stats_path.read_text())
        skip = ("mode", "rejected_frames", "bad_frames", "stale_commands", "first_measured_tick")
        out.update({k: v for k, v in plant.items() if isinstance(v, (int, float)) and k not in skip})
    except (OSError, ValueError):
        pass
    writer.count_traffic = False
    out.update(traffic_from_counts(writer.traffic, (t_run[1] - t_run[0]) * 1e-9))
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in out.items()}
