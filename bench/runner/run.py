"""``bench run``: a profile against a driver over a real bus, recorded and judged.

Sequence (the same frames the offline simulator puts on its in-process bus, see bench/session.py):
start the plant emulator and the motor driver as child processes (not with ``attach``), wait for their
heartbeats (refusing a protocol-version mismatch), send every parameter and wait for its ack, send
setpoint 0 and ENABLE, stream setpoints (realtime: on the wall clock at the profile's setpoint rate;
lockstep: setpoint k as soon as the command for tick k*m - 1 is on the bus), then DISABLE and stop the
children. Every frame heard on the bus is recorded. Whatever happens (Ctrl-C, a child dying, a node
going silent) the driver is disabled, the children are stopped and the recording is finished; the
error then says what happened and where the recording is.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from bench.errors import ConfigError, RunError
from bench.profiles import Profile, profile_to_dict
from bench.protocol import Codec, frames
from bench.recording.writer import RunWriter
from bench.report.judge import TIMING_EVENT, Report, judge_and_close
from bench.procutil import NoGC
from bench.runner.children import Children, make_workdir
from bench.runner.timing import traffic_figures
from bench.session import BenchFrames
from bench.sim.offline import recording_metadata
from bench.transport import Bus, BusConfig, open_bus

LOCKSTEP_TIMEOUT_S = 10.0  # driver watchdogs in lockstep: wall-clock stalls must not change the run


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
    #: called as hook(fraction_done, {child name: pid}) while streaming (fault injection, tests)
    hook: Callable[[float, dict[str, int]], None] | None = None

    def __post_init__(self) -> None:
        if self.mode not in ("realtime", "lockstep"):
            raise ConfigError(f"unknown mode {self.mode!r} (realtime or lockstep)", field="--mode")
        if self.attach and self.mode != "realtime":
            raise ConfigError("--attach runs against a real driver: realtime only", field="--mode")


@dataclass
class RunOutcome:
    """The judged run (``report``) and where it was recorded; ``aborted`` says why it did not finish."""

    path: Path
    report: Report | None
    timing: dict[str, Any] = field(default_factory=dict)
    aborted: str | None = None


class _Session:
    """The bench node of one run: sends, records every frame it hears, watches heartbeats."""

    def __init__(self, bus: Bus, writer: RunWriter, codec: Codec, children: Children, node_id: int) -> None:
        self.bus, self.writer, self.codec, self.children = bus, writer, codec, children
        self.node_id = node_id
        self.heartbeats: dict[int, Any] = {}
        self.acks: dict[str, str] = {}
        self.last_cmd_seq: int | None = None
        self.commands = 0
        self.cpu_pct: float | None = None  # the bench's own CPU use while streaming (realtime)
        self.ticks_since_start = 0  # encoder frames heard since the first setpoint
        self._streaming = False
        self._sp_id = codec.frame_id("TorqueSetpoint", node_id)
        self._enc_id = codec.frame_id("EncoderFeedback", node_id)
        self._hb_class = codec.spec("Heartbeat").message_class
        self._ack_id = codec.frame_id("ParamAck", node_id)
        self._cmd_id = codec.frame_id("MotorCommand", node_id)
        self._next_child_check = 0.0

    def send(self, frame: tuple[int, bytes]) -> None:
        """Record what is queued, then send and record the frame: the recording's order is the
        order in which the bench heard and acted (what was on the bus before each setpoint)."""
        self.drain()
        self.bus.send(*frame)
        self.writer.frame(time.time_ns(), *frame)
        if frame[0] == self._sp_id:
            self._streaming = True

    def pump(self, timeout_s: float) -> None:
        """Receive (and record) frames for up to ``timeout_s``, stopping early after one frame."""
        fr = self.bus.recv(timeout_s)
        self._check_children()
        if fr is not None:
            self._take(fr)

    def _check_children(self) -> None:
        now = time.monotonic()
        if now >= self._next_child_check:
            self._next_child_check = now + 0.01
            dead = self.children.dead()
            if dead is not None:
                raise RunError(dead.describe_exit())

    def _take(self, fr) -> None:
        fid, data = fr.arbitration_id, fr.data
        self.writer.frame(int(fr.timestamp_s * 1e9), fid, data)
        if fid == self._enc_id:
            self.ticks_since_start += self._streaming
        elif fid == self._cmd_id:
            if len(data) == 8 and self.codec.check_e2e("MotorCommand", data):
                self.last_cmd_seq = data[4] | (data[5] << 8)
                self.commands += 1
        elif fid >> 4 == self._hb_class:
            if self.codec.check_e2e("Heartbeat", data):
                self.heartbeats[fid & 0xF] = frames.parse_heartbeat(self.codec, data)
        elif fid == self._ack_id:
            f = frames.parse_param_ack(self.codec, data)
            self.acks[f.param_name or str(f.param_id)] = f.result

    def drain(self) -> int:
        """Record every frame already queued, without sleeping; returns how many."""
        frames_ = self.bus.drain()
        for fr in frames_:
            self._take(fr)
        self._check_children()
        return len(frames_)

    def wait(self, done: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not done():
            left = deadline - time.monotonic()
            if left <= 0:
                raise RunError(f"no {what} within {timeout_s:g} s")
            self.pump(min(left, 0.05))


def _child_args(profile_path: Path, opts: RunOptions, profile: Profile, stats_path: Path) -> tuple[list[str], list[str]]:
    bus_args = opts.bus.cli_args()
    plant = ["-m", "plant_emulator", str(profile_path), "--mode", opts.mode, *bus_args,
             "--driver-node-id", str(opts.driver_node_id), "--stats-json", str(stats_path)]
    driver = ["-m", "bench.driver", *bus_args, "--node-id", str(opts.driver_node_id),
              "--rate-hz", repr(profile.controller.rate_hz)]
    if opts.spin in ("plant", "both"):
        plant.append("--spin")
    if opts.spin in ("driver", "both"):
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
    meta, attachments = recording_metadata(profile, codec, mode="attached" if opts.attach else opts.mode,
                                           transport=opts.bus.describe())
    workdir = make_workdir()
    profile_path = workdir / "profile.yaml"
    profile_path.write_text(yaml.safe_dump(profile_to_dict(profile), sort_keys=False))
    stats_path = workdir / "plant_stats.json"
    children = Children(workdir)
    writer = RunWriter(opts.output, codec=codec, metadata=meta, attachments=attachments, keep_frames=True,
                       capture=True)
    aborted: str | None = None
    t_run = [0, 0]
    bus = None
    bf: BenchFrames | None = None
    s: _Session | None = None
    try:
        bus = open_bus(opts.bus)
        s = _Session(bus, writer, codec, children, opts.driver_node_id)
        if not opts.attach:
            plant_args, driver_args = _child_args(profile_path, opts, profile, stats_path)
            children.start("motor-driver", driver_args)
            children.start("plant-emulator", plant_args)
        _startup(s, opts, codec)
        bf = BenchFrames(codec, profile, opts.driver_node_id)
        _configure(s, bf, opts)
        progress = _with_hook(progress, opts.hook, children)
        t_run[0] = time.time_ns()
        with NoGC():  # a gen-2 collection over the recorded frames stalls the bench for tens of ms
            if opts.mode == "lockstep":
                _stream_lockstep(s, bf, profile, opts, progress)
            else:
                _stream_realtime(s, bf, profile, progress)
        t_run[1] = time.time_ns()
        s.send(bf.control("DISABLE"))
        s.wait(lambda: _driver_state(s) != "ENABLED", opts.reply_timeout_s, "DISABLED heartbeat after DISABLE")
    except KeyboardInterrupt:
        aborted = "interrupted (Ctrl-C)"
    except RunError as exc:
        aborted = str(exc)
    finally:
        t_run[1] = t_run[1] or time.time_ns()
        if bus is not None and bf is not None:
            _shutdown(bus, bf, writer)
        children.stop()
        if bus is not None:
            bus.close()
    timing = _timing(stats_path, writer, t_run)
    if s is not None and s.cpu_pct is not None:
        timing["bench_cpu_pct"] = s.cpu_pct
    if aborted:
        writer.event(time.time_ns(), "run_aborted", reason=aborted)
    writer.event(t_run[1], TIMING_EVENT, **timing)
    report = judge_and_close(writer, meta, attachments, png=opts.png)
    return RunOutcome(Path(opts.output), report, timing, aborted)


def _with_hook(progress, hook, children: Children):
    if hook is None:
        return progress
    pids = {c.name: c.proc.pid for c in children.items}

    def both(frac: float) -> None:
        hook(frac, pids)
        if progress is not None:
            progress(frac)

    return both


def _driver_state(s: _Session) -> str | None:
    hb = s.heartbeats.get(s.node_id)
    return hb.state if hb is not None else None


def _startup(s: _Session, opts: RunOptions, codec: Codec) -> None:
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


def _configure(s: _Session, bf: BenchFrames, opts: RunOptions) -> None:
    if _driver_state(s) != "DISABLED":  # e.g. an attached driver left in FAULT: clear it (refused if the cause persists)
        s.send(bf.control("DISABLE") if _driver_state(s) == "ENABLED" else bf.control("CLEAR_FAULT"))
        s.wait(lambda: _driver_state(s) == "DISABLED", opts.reply_timeout_s, "DISABLED driver before configuring")
    timeout = LOCKSTEP_TIMEOUT_S if opts.mode == "lockstep" else None
    for name, frame in bf.params(encoder_timeout_s=timeout, setpoint_timeout_s=timeout):
        s.acks.pop(name, None)
        s.send(frame)
        s.wait(lambda n=name: n in s.acks, opts.reply_timeout_s, f"ParamAck for {name}")
        if s.acks[name] != "OK":
            raise RunError(f"driver refused parameter {name}: {s.acks[name]}")


def _stream_realtime(s: _Session, bf: BenchFrames, profile: Profile, progress) -> None:
    period = bf.setpoint_period_ticks * bf.dt_s
    n_sp = int(math.ceil(profile.n_ticks / bf.setpoint_period_ticks))
    s.send(bf.setpoint(0))
    s.send(bf.control("ENABLE"))
    t0 = time.monotonic()
    cpu0 = time.process_time()
    k = 1
    enabled_seen = False
    while k < n_sp:
        now = time.monotonic()
        due = t0 + k * period
        if now >= due:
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
        if not enabled_seen:
            state = _driver_state(s)
            enabled_seen = state == "ENABLED"
            if state == "FAULT" or (not enabled_seen and time.monotonic() - t0 > 1.0):
                hb = s.heartbeats.get(s.node_id)
                raise RunError(f"driver did not enable (state {state}, fault {hb.fault_code if hb else '?'})")
        elif _driver_state(s) == "FAULT":
            raise RunError(f"driver faulted during the run: {s.heartbeats[s.node_id].fault_code}")
    # The plant's clock may have slipped behind the wall clock (host stalls): hold the last setpoint
    # until the plant has run the whole profile (at most half the duration longer).
    end = t0 + n_sp * period
    give_up = end + 0.5 * profile.duration_s
    while time.monotonic() < end or (s.ticks_since_start < profile.n_ticks and time.monotonic() < give_up):
        time.sleep(period)
        if time.monotonic() >= end:
            s.send(bf.setpoint(n_sp - 1))
        s.drain()
    s.cpu_pct = 100.0 * (time.process_time() - cpu0) / (time.monotonic() - t0)


def _stream_lockstep(s: _Session, bf: BenchFrames, profile: Profile, opts: RunOptions, progress) -> None:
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
            if done_ticks % m == 0 and done_ticks < n_ticks:
                s.send(bf.setpoint(done_ticks // m))
            if progress is not None and done_ticks % 100 == 0:
                progress(done_ticks / n_ticks)
        elif time.monotonic() - t_last > LOCKSTEP_TIMEOUT_S:
            raise RunError(f"lockstep stalled at tick {done_ticks}: no motor command for {LOCKSTEP_TIMEOUT_S:g} s")
        if _driver_state(s) == "FAULT":
            raise RunError(f"driver faulted during the run: {s.heartbeats[s.node_id].fault_code}")


def _shutdown(bus: Bus, bf: BenchFrames, writer: RunWriter) -> None:
    """Best effort: disable the driver whatever state the run is in (its watchdog would stop it anyway)."""
    try:
        frame = bf.control("DISABLE")
        bus.send(*frame)
        writer.frame(time.time_ns(), *frame)
        writer.event(time.time_ns(), "shutdown_disable_sent")
    except Exception:  # noqa: BLE001 - the bus may be gone; the driver's setpoint watchdog still stops it
        pass


def _timing(stats_path: Path, writer: RunWriter, t_run: list[int]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    try:
        plant = json.loads(stats_path.read_text())
        out.update({k: v for k, v in plant.items() if isinstance(v, (int, float)) and k != "mode"})
    except (OSError, ValueError):
        pass
    out.update(traffic_figures(writer.kept_frames or [], t_run[0], t_run[1]))
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in out.items()}
