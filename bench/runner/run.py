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

from bench.driver.core import MAX_TIMEOUT_S, DriverConfig
from bench.errors import ConfigError, ProtocolError, RunError, TransportError
from bench.faults import process_faults
from bench.profiles import Profile, profile_to_dict
from bench.protocol import Codec
from bench.recording.writer import RunWriter
from bench.recording.amend import add_metrics
from bench.recording.rigcapture import control_path, rig_capture_path
from bench.report.judge import TIMING_EVENT, Report, judge_recording
from bench.procutil import NoGC, SigintLatch, Stall
from bench.runner import rigstream, rigtime
from bench.runner.node import HEARTBEAT_SILENCE_S, BenchNode, WireTap, check_enabled
from bench.runner.children import Children, make_workdir
from bench.runner import faultwire
from bench.runner.faultwire import ProcessFaults, merge_child_logs, wrap_bench_bus
from bench.runner.timing import traffic_from_counts
from bench.session import BenchFrames
from bench.recording.metadata import recording_metadata
from bench.transport import BusConfig, open_bus

LOCKSTEP_TIMEOUT_S = 10.0  # the bench's own lockstep stall detection
#: driver watchdogs in lockstep: the longest a driver accepts (wall-clock stalls must not change the run)
LOCKSTEP_WATCHDOG_S = MAX_TIMEOUT_S
STOP_RESEND_S = 0.02  # a stop not acknowledged by a heartbeat within this is sent again
SHUTDOWN_STOPS = 5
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
    #: seconds from the end of the setpoint stream to the recording being finished (before judging)
    finished_s: float | None = None

    @property
    def verdict(self) -> str:
        """``PASS``, ``FAIL``, ``INVALID`` (the rig did not keep real time) or ``ABORTED`` (it did
        not complete: Ctrl-C, a child died, a node went silent, a driver fault of its own)."""
        if self.aborted:
            return "INVALID" if self.aborted_by_stall else "ABORTED"
        return self.report.verdict if self.report is not None else "ABORTED"


def _child_args(profile_path: Path, opts: RunOptions, profile: Profile, stats_path: Path,
                fault_files: dict[str, tuple[Path, Path]] | None = None,
                driver_stats_path: Path | None = None) -> tuple[list[str], list[str]]:
    bus_args = opts.bus.cli_args()
    plant = ["-m", "plant_emulator", str(profile_path), "--mode", opts.mode, *bus_args,
             "--driver-node-id", str(opts.driver_node_id), "--stats-json", str(stats_path)]
    driver = [*([] if opts.driver_exe else ["-m", "bench.driver"]), *bus_args, "--node-id", str(opts.driver_node_id),
              "--rate-hz", repr(profile.controller.rate_hz)]
    if opts.mode == "lockstep":  # the offline simulator's session value: the same bytes on the bus
        driver += ["--first-session", str(DriverConfig().first_session)]
    if driver_stats_path is not None and not opts.driver_exe:  # the C driver keeps no stall statistics
        driver += ["--stats-json", str(driver_stats_path)]
    for node, args in (("plant", plant), ("driver", driver)):
        if fault_files and node in fault_files:
            ff, log = fault_files[node]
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
    return plant, driver


def run_on_bus(profile: Profile, opts: RunOptions, *, codec: Codec | None = None,
               progress: Callable[[float], None] | None = None) -> RunOutcome:
    """Run ``profile`` over ``opts.bus`` and judge it. Never leaves a child running."""
    codec = codec or Codec.load()
    if opts.driver_exe and not opts.attach and faultwire.faults_for_node(profile.faults, "driver"):
        raise ConfigError(f"{opts.driver_exe} has no fault injector: this profile's driver-side faults need the "
                          "Python motor-driver", field="--driver-exe")
    meta, attachments = recording_metadata(profile, codec, mode="attached" if opts.attach else opts.mode,
                                           transport=opts.bus.describe())
    workdir = make_workdir()
    profile_path = workdir / "profile.yaml"
    profile_path.write_text(yaml.safe_dump(profile_to_dict(profile), sort_keys=False))
    stats_path = workdir / "plant_stats.json"
    driver_stats_path = workdir / "driver_stats.json"
    children = Children(workdir)
    writer = RunWriter(opts.output, codec=codec, metadata=meta, attachments=attachments, keep_frames=False,
                       capture=True)
    aborted: str | None = None
    t_run = [0, 0]
    bus = None
    bf: BenchFrames | None = None
    s: BenchNode | None = None
    fault_files: dict[str, tuple[Path, Path]] = {}
    pfaults: ProcessFaults | None = None
    live: Any = None
    # lockstep: the offline simulator's tag (same bytes); otherwise a fresh one, so that two benches
    # asking one driver for a session at once each know which grant is theirs
    tag = 1 if opts.mode == "lockstep" else int.from_bytes(os.urandom(2), "little")
    rig_seq = rigstream.rig_runs_sequence(opts.mode, opts.attach, profile, opts.sequencer)
    by_rig = rigstream.rig_records(opts.mode, rig_seq)  # the rig also records (realtime)
    # beside the recording, not in the work dir: a killed bench leaves it for `bench recover`
    capture = rig_capture_path(Path(opts.output))
    try:
        raw_bus = open_bus(opts.bus)
        tap = WireTap(raw_bus, writer)
        bus = wrap_bench_bus(tap, profile, codec, writer, opts.driver_node_id)
        s = BenchNode(bus, writer, codec, children, opts.driver_node_id)
        s.tap = tap
        if opts.live is not None:
            from bench.live import LiveView

            live = s.live = LiveView(codec, opts.live, driver_node_id=opts.driver_node_id)
            writer.event_listeners.append(live.event)
        if opts.mode == "realtime":
            s.flush_period_s = FLUSH_PERIOD_S
        if not opts.attach:
            fault_files = faultwire.fault_files(profile, workdir, codec)
            plant_args, driver_args = _child_args(profile_path, opts, profile, stats_path, fault_files,
                                                  driver_stats_path)
            if rig_seq:
                plant_args += ["--sequence-tag", str(tag)]
            if by_rig:
                plant_args += ["--capture", str(capture)]
            children.start("motor-driver", driver_args, program=str(opts.driver_exe) if opts.driver_exe else None)
            if opts.driver_exe:
                writer.event(time.time_ns(), "driver_child", program=str(opts.driver_exe))
            children.start("plant-emulator", plant_args)
            pf = process_faults(profile.faults)
            if pf:
                pfaults = s.process_faults = ProcessFaults(pf, children, writer)
        _startup(s, opts, codec)
        bf = BenchFrames(codec, profile, opts.driver_node_id, request_tag=tag)
        _configure(s, bf, opts)
        progress = _with_hook(progress, opts.hook, children)
        t_run[0] = time.time_ns()
        writer.count_traffic = True
        s.watch_silence = not opts.attach
        t = profile.timeouts
        s.silence_s = max(HEARTBEAT_SILENCE_S, 2.5 * max(t.setpoint_s, t.encoder_s, t.command_s))
        with NoGC():  # a gen-2 collection over the recorded frames stalls the bench for tens of ms
            if opts.mode == "lockstep":
                _stream_lockstep(s, bf, profile, opts, progress, rig_seq)
            elif by_rig:
                rigstream.stream_by_rig(s, bf, profile, capture, progress)
            else:
                _stream_realtime(s, bf, profile, progress)
        t_run[1] = time.time_ns()
        writer.count_traffic = False
        s.watch_silence = False
        send_stop(s, bf, "DISABLE", opts.reply_timeout_s)
    except KeyboardInterrupt:
        aborted = "interrupted (Ctrl-C)"
    except (RunError, TransportError, ProtocolError) as exc:  # the recording is finished all the same
        aborted = str(exc)
    finally:
        t_run[1] = t_run[1] or time.time_ns()
        if s is not None:
            s.watch_silence = False
            if by_rig and not s.record and rigstream.plant_stopped_recording(capture, s):
                _resume_recording(s, capture, t_run)  # the rig's recorder is gone: the bench takes over
        if bus is not None and bf is not None:
            _shutdown(bus, bf, writer, s)
        if aborted and s is not None:
            _linger(s, LINGER_S)
        if pfaults is not None:
            pfaults.release_all()
        if by_rig and s is not None and not s.record:  # the plant records: let it take the last frames
            rigstream.wait_recorded(s, capture, time.monotonic())
        children.stop()
        if bus is not None:
            bus.close()
        if live is not None:
            live.close()
        if by_rig and s is not None and not s.capture_imported and capture.exists():
            with SigintLatch() as latch:  # a Ctrl-C now must not leave the recording half written
                rigstream.import_capture(s, capture, t_run)
            if latch.fired and not aborted:
                aborted = "interrupted (Ctrl-C)"
    with SigintLatch() as latch:
        timing, invalid = _finish_recording(opts, profile, writer, s, aborted, fault_files, stats_path,
                                            driver_stats_path, workdir, t_run)
    if s is not None and s.capture_imported:  # it is in the recording now
        for p in (capture, control_path(capture)):
            p.unlink(missing_ok=True)
    if latch.fired:  # after the run: the recording is finished; not judged
        return RunOutcome(Path(opts.output), None, timing, "interrupted (Ctrl-C)")
    end = s.t_stream_end_mono if s is not None and s.t_stream_end_mono is not None else None
    finished_s = time.monotonic() - end if end is not None else None
    report = judge_recording(opts.output, png=opts.png)
    add_metrics(opts.output, report.as_dict())
    return RunOutcome(Path(opts.output), report, timing, aborted, invalid, finished_s)


def _finish_recording(opts: RunOptions, profile: Profile, writer: RunWriter, s: BenchNode | None,
                      aborted: str | None, fault_files: dict[str, tuple[Path, Path]], stats_path: Path,
                      driver_stats_path: Path, workdir: Path, t_run: list[int]) -> tuple[dict[str, Any], bool]:
    """After the children are gone: their logs, stats and stalls into the recording, which is then
    finished. Returns the timing figures and whether an abort was the rig's stall (INVALID)."""
    merge_child_logs(writer, fault_files)
    timing = _timing(stats_path, writer, t_run)
    rig = rigtime.collect(stats_path, driver_stats_path, s, writer) if opts.mode == "realtime" else None
    shutil.rmtree(workdir, ignore_errors=True)  # child stderr was quoted in any abort message
    if s is not None and s.cpu_pct is not None:
        timing["bench_cpu_pct"] = s.cpu_pct
    if rig is not None:
        timing.update(rig.timing)
    invalid = None
    if aborted:
        writer.event(time.time_ns(), "run_aborted", reason=aborted)
        if rig is not None and not aborted.startswith("interrupted"):
            invalid = rigtime.stall_behind_abort(aborted, s, rig, profile)
        if invalid is not None:
            writer.event(time.time_ns(), rigtime.INVALID_EVENT, reason=invalid)
    writer.event(t_run[1], TIMING_EVENT, **timing)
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


def _driver_state(s: BenchNode) -> str | None:
    hb = s.heartbeats.get(s.node_id)
    return hb.state if hb is not None else None


def _startup(s: BenchNode, opts: RunOptions, codec: Codec) -> None:
    plant_node = codec.node_ids["PLANT"]
    need = [s.node_id] if opts.attach else [s.node_id, plant_node]
    s.wait(lambda: all(n in s.heartbeats for n in need), opts.startup_timeout_s,
           "heartbeat from " + " and ".join("driver" if n == s.node_id else "plant" for n in need))
    for n in need:
        hb = s.heartbeats[n]
        if hb.protocol_version != codec.protocol_version:
            who = "driver" if n == s.node_id else "plant emulator"
            raise RunError(f"{who} (node {n}) speaks protocol version {hb.protocol_version}, this bench "
                           f"{codec.protocol_version}: refusing to enable")


def _open_session(s: BenchNode, bf: BenchFrames, opts: RunOptions) -> None:
    """Take the driver over: stop it if a previous bench left it ENABLED (a stop needs no session),
    ask for a session, bind every later frame to the granted one, clear a latched FAULT."""
    if _driver_state(s) == "ENABLED":
        send_stop(s, bf, "DISABLE", opts.reply_timeout_s)
    s.grants.clear()
    s.send(bf.open_session())
    s.wait(lambda: any(bf.grant_matches(g) for g in s.grants), opts.reply_timeout_s, "SessionGrant")
    grant = next(g for g in s.grants if bf.grant_matches(g))
    bf.start_session(grant.session)
    s.session = grant.session
    s.writer.event(time.time_ns(), "session_opened", session=grant.session, request_tag=grant.request_tag)
    if _driver_state(s) == "FAULT":  # e.g. an attached driver left in FAULT: clear it (refused if the cause persists)
        s.send(bf.control("CLEAR_FAULT"))
        s.wait(lambda: _driver_state(s) == "DISABLED", opts.reply_timeout_s, "DISABLED driver before configuring")


def send_stop(s: BenchNode, bf: BenchFrames, command: str, timeout_s: float,
              resend_s: float = STOP_RESEND_S) -> None:
    """Send ``command`` (DISABLE or ESTOP) and repeat it every ``resend_s`` until the driver's
    heartbeat shows it is no longer ENABLED (a lost or refused stop frame is never the last word)."""
    deadline = time.monotonic() + timeout_s
    while True:
        s.send(bf.control(command))
        until = min(deadline, time.monotonic() + resend_s)
        while _driver_state(s) == "ENABLED" and time.monotonic() < until:
            s.pump(max(0.0, min(0.005, until - time.monotonic())))
        if _driver_state(s) != "ENABLED":
            return
        if time.monotonic() >= deadline:
            raise RunError(f"driver still ENABLED {timeout_s:g} s after {command} (sent repeatedly)")


def _configure(s: BenchNode, bf: BenchFrames, opts: RunOptions) -> None:
    _open_session(s, bf, opts)
    timeout = LOCKSTEP_WATCHDOG_S if opts.mode == "lockstep" else None
    for name, frame in bf.params(encoder_timeout_s=timeout, setpoint_timeout_s=timeout,
                                 lockstep=opts.mode == "lockstep"):
        s.acks.pop(name, None)
        s.send(frame)
        s.wait(lambda n=name: n in s.acks, opts.reply_timeout_s, f"ParamAck for {name}")
        if s.acks[name] != "OK":
            raise RunError(f"driver refused parameter {name}: {s.acks[name]}")


def _stream_realtime(s: BenchNode, bf: BenchFrames, profile: Profile, progress) -> None:
    period = bf.setpoint_period_ticks * bf.dt_s
    n_sp = int(math.ceil(profile.n_ticks / bf.setpoint_period_ticks))
    s.send(bf.setpoint(0))
    t0 = s.t_profile_mono = time.monotonic()
    s.send(bf.control("ENABLE"))
    cpu0 = time.process_time()
    k = 1
    enabled_seen = False
    stall_end = -math.inf
    while k < n_sp:
        now = time.monotonic()
        due = t0 + k * period
        if now >= due:
            if now - due > period and due > stall_end:  # the bench itself did not keep its period
                s.bench_stalls.append(Stall("bench", due, now - due))  # (once: not per setpoint caught up)
                stall_end = now
            s.send(bf.setpoint(k))
            k += 1
            if progress is not None and k % 20 == 0:
                progress(k / n_sp)
            continue
        # Sleep to the next setpoint, then record what queued up meanwhile (the socket buffer holds
        # seconds of traffic): one wake-up per setpoint instead of one per frame leaves the CPUs
        # to the plant and the driver, whose loop is the one that must be on time.
        time.sleep(due - now)
        s.drain()
        hb = s.heartbeats.get(s.node_id)
        enabled_seen = check_enabled(_driver_state(s), hb.fault_code if hb else "?", enabled_seen,
                                     time.monotonic() - t0)
    # The plant's clock may have slipped behind the wall clock (host stalls): hold the last setpoint
    # until the plant has run the whole profile (at most half the duration longer).
    end = t0 + n_sp * period
    give_up = end + 0.5 * profile.duration_s
    while time.monotonic() < end or (s.ticks_since_start < profile.n_ticks and time.monotonic() < give_up):
        time.sleep(period)
        if time.monotonic() >= end:
            s.send(bf.setpoint(n_sp - 1))
        s.drain()
    s.t_stream_end_mono = time.monotonic()
    s.cpu_pct = 100.0 * (time.process_time() - cpu0) / (time.monotonic() - t0)


def _stream_lockstep(s: BenchNode, bf: BenchFrames, profile: Profile, opts: RunOptions, progress,
                     rig_sequences: bool = False) -> None:
    """Setpoint 0, then (unless the plant sends them, ``rig_sequences``) setpoint k once the command
    for tick k*m - 1 is on the bus; until every tick's command was heard."""
    m = bf.setpoint_period_ticks
    n_ticks = profile.n_ticks
    s.send(bf.control("ENABLE"))
    s.wait(lambda: _driver_state(s) == "ENABLED", opts.reply_timeout_s, "ENABLED heartbeat")
    s.last_cmd_seq = None
    s.send(bf.setpoint(0))
    done_ticks = 0  # commands seen for ticks 0 .. done_ticks-1
    last_seen = None
    t_last = time.monotonic()
    while done_ticks < n_ticks:
        s.pump(0.05)
        if s.last_cmd_seq is not None and s.last_cmd_seq != last_seen:
            last_seen = s.last_cmd_seq
            done_ticks += 1
            t_last = time.monotonic()
            if done_ticks % m == 0 and done_ticks < n_ticks and not rig_sequences:
                s.send(bf.setpoint(done_ticks // m))
            if progress is not None and done_ticks % 100 == 0:
                progress(done_ticks / n_ticks)
        elif time.monotonic() - t_last > LOCKSTEP_TIMEOUT_S:
            raise RunError(f"lockstep stalled at tick {done_ticks}: no motor command for {LOCKSTEP_TIMEOUT_S:g} s")
        if _driver_state(s) == "FAULT":
            raise RunError(f"driver faulted during the run: {s.heartbeats[s.node_id].fault_code}")


def _shutdown(bus: Any, bf: BenchFrames, writer: RunWriter, s: BenchNode | None = None) -> None:
    """Best effort: disable the driver whatever state the run is in (its watchdog would stop it anyway),
    repeated until a heartbeat shows it is not ENABLED (at most SHUTDOWN_STOPS times).
    ``bus`` records what it sends (:class:`WireTap`, under the bench's FaultyBus if any)."""
    try:
        for _ in range(SHUTDOWN_STOPS):
            bus.send(*bf.control("DISABLE"))
            writer.event(time.time_ns(), "shutdown_disable_sent")
            if s is None:
                return
            until = time.monotonic() + STOP_RESEND_S
            while time.monotonic() < until and _driver_state(s) == "ENABLED":
                time.sleep(0.002)
                s.drain(check=False)
            if _driver_state(s) != "ENABLED":
                return
    except Exception:  # noqa: BLE001 - the bus may be gone; the driver's setpoint watchdog still stops it
        pass


def _linger(s: BenchNode, duration_s: float) -> None:
    """After an abort: keep recording what the nodes say (their watchdog reactions) for a moment."""
    end = time.monotonic() + duration_s
    try:
        while time.monotonic() < end:
            time.sleep(0.005)
            s.drain(check=False)
    except Exception:  # noqa: BLE001 - best effort: the bus may be gone
        pass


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
