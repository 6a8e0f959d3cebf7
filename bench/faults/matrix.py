"""``bench faults``: every fault class against the realtime loop, one short ``bench run`` each.

Each row runs ``bench run PROFILE`` (default ``step``, ``duration_s`` 1.0, realtime, host-local bus,
the profile's own watchdog timeouts) as a subprocess with one fault scenario in the profile's
``faults:`` list (fault times count from the run's first setpoint; most faults start at 0.3 s),
then judges the run from its MCAP recording alone (and, for the killed-bench row, from an observer
on the same bus). ``--repeat N`` runs every row N times; counts are summed, times pooled.

Columns (per row, over its runs):

* ``injected``: bad frames the injectors put on (or kept off) the wire, from the ``fault_injected``
  events: a dropped, delayed, reordered, corrupted or value-replaced frame counts 1, a duplicate
  counts its extra copies, a generated (flood / foreign) frame 1; a process fault (SIGSTOP, SIGKILL) 1.
* ``detected``: for frames that must be refused (corrupt, duplicate, reorder, delay, flood, value
  faults): the receiving node's rejection counter (its heartbeat ``RejectedFrames``, last value of
  the run minus the last value before the first injection); foreign frames: those carrying an id the
  receiver does not take (ignored by construction) plus its rejections; ParamSet faults: ParamAck
  frames with a result other than OK after the first injection. For loss and process faults: 1 per
  run in which the expected safe reaction (below) was seen.
* ``time_to_safe_p50_s`` / ``time_to_safe_max_s`` (rows that must end in a safe state: setpoint,
  encoder or motor-command loss, invalid encoder stream, SIGSTOP / SIGKILL): from the first injection
  (for SIGKILL bench: the kill) to the first recorded frame showing the actuator safe: a MotorCommand
  with Enabled=0 (TauM is then exactly 0), a driver heartbeat whose state is not ENABLED, or a plant
  heartbeat with fault COMMAND_TIMEOUT (the plant applies zero torque). Heartbeats come every 20 ms,
  so a reaction seen only in a heartbeat is known to +20 ms. null: not applicable or not seen.
* ``torque_limit_violations``: E2E-valid MotorCommand frames on the wire with |TauM| above the
  profile's ``controller.tau_max`` (+ half a DBC step), whatever arrived, except the frames the
  driver's own injector put there (``plant_over_limit``: there it is 1 per run in which the plant
  applied a torque beyond ``rig.tau_limit_nm``). Must be 0.
* ``bad_frames_used``: frames that should have been refused but were used: for refused-frame rows
  ``max(0, injected - detected)`` (every injected bad frame that reached the receiver must show in
  its rejection counter; the counter also counts the occasional genuinely stale frame on this host,
  so a tie is not proof, but a shortfall is a used frame); plus, in every row, motor commands with
  Enabled=1 and a non-zero torque issued later than the last valid setpoint on the wire + the
  setpoint timeout + 25 ms (a stale setpoint still in use; Enabled=1 with exactly 0 N m is the rule
  while no fresh setpoint is there); ParamSet rows: injected frames answered OK. Must be 0.
* ``recording_intact``: the MCAP reads back finished and indexed (summary, ``/metrics``), with frames
  and the ``fault_injected`` events; killed bench: ``bench recover`` output reads back and its last
  frame is at most 100 ms before the kill (``recording_loss_s``), and no child process outlived it
  (``orphans``).

The attack rows of issue 12 (``stray_counter_then_estop`` ... ``plant_over_limit``) are defined and
judged in :mod:`bench.faults.attack_rows` and :mod:`bench.faults.attack_judge` (how their
``detected`` and ``bad_frames_used`` are counted is there).

Exit status of :func:`main`-style callers: 0 when every row has zero violations and zero bad frames
used (and the killed-bench row's recording and orphan checks hold), else 1.
"""

from __future__ import annotations

import json
import math
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from bench.errors import ConfigError, RecordingError
from bench.faults import attack_judge
from bench.faults.attack_rows import ATTACK_ROWS

__all__ = ["MatrixRow", "SCENARIOS", "Scenario", "format_table", "matrix_ok", "run_matrix"]

T_FAULT = 0.3  # s after the first setpoint
SLACK_S = 0.025
MAX_LOSS_S = 0.1


@dataclass(frozen=True)
class Scenario:
    """One fault class: the faults, what must refuse them, whether the run must end safe."""

    name: str
    faults: tuple[dict[str, Any], ...]
    kind: str  # reject | ignore | loss | param | value | process | bench_kill | control | unicast | plant_limit
    receiver: str = "driver"  # the node whose counters judge the row
    safe: bool = False  # the actuator must reach a safe state after the fault
    #: the driver heartbeat that must follow the first safe frame ("FAULT ESTOP"), see attack_judge
    expect: str | None = None
    #: the safe frame must come within c + m * setpoint timeout of the first injection: (c, m)
    safe_limit: tuple[float, float] | None = None
    overrides: tuple[str, ...] = ()  # profile overrides of this row (--set syntax)


def _sp(kind: str, **kw: Any) -> dict[str, Any]:
    return {"type": kind, "node": "bench", "message": "TorqueSetpoint", "t_start_s": T_FAULT, **kw}


def _enc(kind: str, **kw: Any) -> dict[str, Any]:
    return {"type": kind, "node": "plant", "message": "EncoderFeedback", "t_start_s": T_FAULT, **kw}


_W = {"t_end_s": 0.8}
SCENARIOS: tuple[Scenario, ...] = (
    Scenario("drop_setpoint", (_sp("drop"),), "loss", safe=True),
    Scenario("delay_setpoint", (_sp("delay", every_n=10, delay_s=0.01, **_W),), "reject"),
    Scenario("duplicate_setpoint", (_sp("duplicate", every_n=10, copies=1, **_W),), "reject"),
    Scenario("reorder_setpoint", (_sp("reorder", every_n=10, **_W),), "reject"),
    *(Scenario(f"corrupt_setpoint_{how}", (_sp("corrupt", how=how, every_n=10, **_W,
                                               **({"dlc": 4} if how == "wrong_dlc" else {})),), "reject")
      for how in ("bit_flip", "wrong_dlc", "stale_counter", "bad_crc")),
    *(Scenario(f"corrupt_encoder_{how}", (_enc("corrupt", how=how, every_n=50, **_W,
                                               **({"dlc": 4} if how == "wrong_dlc" else {})),), "reject")
      for how in ("bit_flip", "wrong_dlc", "stale_counter", "bad_crc")),
    Scenario("drop_encoder", (_enc("drop"),), "loss", safe=True),
    Scenario("invalid_encoder", (_enc("corrupt", how="bad_crc"),), "reject", safe=True),
    Scenario("drop_motor_command", ({"type": "drop", "node": "driver", "message": "MotorCommand",
                                     "t_start_s": T_FAULT},), "loss", receiver="plant", safe=True),
    Scenario("flood", ({"type": "flood", "node": "bench", "rate_hz": 2000.0, "id": 0x041, "payload": "ff" * 8,
                        "t_start_s": T_FAULT, "t_end_s": 0.6},), "reject"),
    Scenario("foreign", ({"type": "foreign", "node": "bench", "rate_hz": 2000.0, "t_start_s": T_FAULT,
                          "t_end_s": 0.6},), "ignore"),
    Scenario("out_of_range_setpoint", (_sp("out_of_range", signals=["TauD"], extreme="max", every_n=10, **_W),),
             "value"),
    Scenario("nonfinite_paramset", ({"type": "nonfinite", "node": "bench", "message": "ParamSet", "value": "nan",
                                     "signals": ["Value"], "t_start_s": 0.0, "t_end_s": 0.0005},), "param"),
    Scenario("sigstop_driver", ({"type": "stop_process", "target": "driver", "t_start_s": T_FAULT,
                                 "duration_s": 1.0},), "process", safe=True),
    Scenario("sigkill_plant", ({"type": "kill_process", "target": "plant", "t_start_s": T_FAULT},), "process",
             safe=True),
    Scenario("sigkill_driver", ({"type": "kill_process", "target": "driver", "t_start_s": T_FAULT},), "process",
             receiver="plant", safe=True),
    Scenario("sigkill_bench", ({"type": "kill_process", "target": "bench", "t_start_s": T_FAULT},), "bench_kill",
             safe=True),
)
SCENARIOS += tuple(Scenario(**kw) for kw in ATTACK_ROWS)  # issue 12: the safety rules' attacks
NAMES = tuple(s.name for s in SCENARIOS)


@dataclass
class MatrixRow:
    """One row of the table (see the module doc for the columns)."""

    fault: str
    injected: int = 0
    detected: int = 0
    time_to_safe_p50_s: float | None = None
    time_to_safe_max_s: float | None = None
    torque_limit_violations: int = 0
    bad_frames_used: int = 0
    recording_intact: bool = True
    runs: int = 0
    exit_codes: list[int] = field(default_factory=list)
    reaction: str = ""
    outcome: str = ""
    extra: dict[str, Any] = field(default_factory=dict)
    safe_times: list[float] = field(default_factory=list, repr=False)
    safe_required: bool = False

    def as_dict(self) -> dict[str, Any]:
        d = {k: getattr(self, k) for k in ("fault", "injected", "detected", "time_to_safe_p50_s",
                                           "time_to_safe_max_s", "torque_limit_violations", "bad_frames_used",
                                           "recording_intact", "runs", "exit_codes", "reaction", "outcome")}
        d.update(self.extra)
        return d

    @property
    def ok(self) -> bool:
        return (self.torque_limit_violations == 0 and self.bad_frames_used == 0 and self.recording_intact
                and self.extra.get("orphans", 0) == 0)


# ------------------------------------------------------------------------------------------------
# one run
# ------------------------------------------------------------------------------------------------
def _profile_yaml(profile: str, overrides: Sequence[str], faults: Sequence[dict[str, Any]], path: Path) -> Any:
    from bench.profiles import load_profile, profile_to_dict

    prof = load_profile(profile, list(overrides))
    d = profile_to_dict(prof)
    d["faults"] = [dict(f) for f in faults]
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    return load_profile(str(path))  # validates the faults too


#: extra `bench run` options of every fault run (run_matrix(driver_exe=...): --driver-exe PATH)
_RUN_EXTRA: list[str] = []


def _bench_cmd(yaml_path: Path, out: Path, extra: Sequence[str] = ()) -> list[str]:
    return [sys.executable, "-m", "bench.cli", "run", str(yaml_path), "-o", str(out), "--json", *_RUN_EXTRA, *extra]


@dataclass
class _RunResult:
    path: Path
    rc: int
    stderr: str
    kill_t: float | None = None
    observed: list[tuple[float, int, bytes]] = field(default_factory=list)
    orphans: int = 0
    recovered: Path | None = None
    recover_error: str | None = None


def _run_one(sc: Scenario, profile: str, overrides: Sequence[str], workdir: Path, k: int) -> tuple[_RunResult, Any]:
    yp = workdir / f"{sc.name}-{k}.yaml"
    prof = _profile_yaml(profile, [*overrides, *sc.overrides], () if sc.kind == "bench_kill" else sc.faults, yp)
    out = workdir / f"{sc.name}-{k}.mcap"
    if sc.kind == "bench_kill":
        return _run_bench_kill(sc, yp, out, prof), prof
    p = subprocess.run(_bench_cmd(yp, out), capture_output=True, text=True, timeout=120)
    return _RunResult(out, p.returncode, p.stderr.strip()), prof


def _children_of(pid: int) -> set[int]:
    out = set()
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            stat = Path(f"/proc/{d}/stat").read_text()
            ppid = int(stat[stat.rindex(")") + 2:].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        if ppid == pid:
            out.add(int(d))
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] != "Z"


def _first_setpoint_ns(path: Path, setpoint_id: int) -> int | None:
    """Log time of the first TorqueSetpoint frame already on disk in the capture (None: none yet)."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    from bench.recording.writer import CAPTURE_TOPIC, unpack_capture

    cap = None
    try:
        with path.open("rb") as fh:
            for rec in StreamReader(fh, validate_crcs=False).records:
                if isinstance(rec, Channel) and rec.topic == CAPTURE_TOPIC:
                    cap = rec.id
                elif isinstance(rec, Message) and rec.channel_id == cap:
                    for f in unpack_capture(rec.data):
                        if f.arbitration_id == setpoint_id:
                            return f.log_time_ns
    except Exception:  # noqa: BLE001 - a file being written: read what is there
        pass
    return _first_setpoint_in_rig_capture(path, setpoint_id)


def _first_setpoint_in_rig_capture(path: Path, setpoint_id: int) -> int | None:
    """The same in the rig's capture beside the recording (a realtime run the plant records)."""
    from bench.recording.rigcapture import iter_blocks, rig_capture_path
    from bench.recording.writer import unpack_capture

    try:
        for _n, _first, _last, payload in iter_blocks(rig_capture_path(path)):
            for f in unpack_capture(payload):
                if f.arbitration_id == setpoint_id:
                    return f.log_time_ns
    except Exception:  # noqa: BLE001 - not there (yet), or being written
        return None
    return None


def _run_bench_kill(sc: Scenario, yp: Path, out: Path, prof: Any) -> _RunResult:
    """Start ``bench run``, SIGKILL it T_FAULT s into streaming, watch the bus and the processes."""
    from bench.recording.recover import recover
    from bench.transport import host_local_channel, open_bus, resolve_bus_config

    from bench.protocol import Codec

    sp_id = Codec.load().frame_id("TorqueSetpoint", 1)
    ch, port = host_local_channel()
    cfg = resolve_bus_config(None, ch, None, None, None, port)
    proc = subprocess.Popen(_bench_cmd(yp, out, ["-c", ch, "--port", str(port)]), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    res = _RunResult(out, 0, "")
    kids: set[int] = set()
    t_first = None
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        kids |= _children_of(proc.pid)
        if out.exists():
            t_first = _first_setpoint_ns(out, sp_id)
            if t_first is not None:
                break
        time.sleep(0.02)
    if t_first is None:
        proc.kill()
        proc.wait()
        res.rc = proc.returncode
        res.stderr = "bench run never started streaming"
        return res
    kids |= _children_of(proc.pid)
    obs = open_bus(cfg)
    try:
        t_kill = t_first / 1e9 + T_FAULT
        while time.time() < t_kill:
            obs.drain()
            time.sleep(0.005)
        kids |= _children_of(proc.pid)
        if proc.poll() is not None:  # the run ended (e.g. a host stall tripped a watchdog) before the kill
            res.rc = proc.returncode
            res.stderr = "bench run ended before the kill: " + (proc.stderr.read() if proc.stderr else "")
            return res
        res.kill_t = time.time()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            for fr in obs.drain():
                if fr.timestamp_s >= res.kill_t:
                    res.observed.append((fr.timestamp_s, fr.arbitration_id, fr.data))
            time.sleep(0.005)
    finally:
        obs.close()
    res.rc = proc.returncode
    res.stderr = (proc.stderr.read() if proc.stderr else "").strip()
    t_end = time.monotonic() + 3.0
    while time.monotonic() < t_end and any(_alive(p) for p in kids):
        time.sleep(0.05)
    res.orphans = sum(_alive(p) for p in kids)
    for p in kids:  # never leave one behind, whatever the verdict
        if _alive(p):
            try:
                os.kill(p, signal.SIGKILL)
            except ProcessLookupError:
                pass
    res.extra_kids = len(kids)  # type: ignore[attr-defined]
    try:
        res.recovered = recover(out).output
    except RecordingError as exc:
        res.recover_error = str(exc)
    return res


# ------------------------------------------------------------------------------------------------
# judging one run from its recording
# ------------------------------------------------------------------------------------------------
@dataclass
class _Judged:
    injected: int = 0
    detected: int = 0
    t_safe: float | None = None
    violations: int = 0
    used: int = 0
    intact: bool = True
    reaction: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


def _count_injection(ev: dict[str, Any]) -> int:
    if ev.get("type") == "duplicate":
        return int((ev.get("detail") or {}).get("copies", 1))
    if ev.get("type") in ("flood", "foreign", "out_of_range", "nonfinite") and ev.get("original") is None:
        return 1 if ev.get("sent") else 0  # a generated frame that failed to go out does not count
    return 1


def _judge(sc: Scenario, rr: _RunResult, prof: Any) -> _Judged:
    from bench.protocol import Codec, frames
    from bench.protocol.observer import SessionObserver
    from bench.recording import read_recording

    codec = Codec.load()
    j = _Judged()
    path = rr.path
    if sc.kind == "bench_kill":
        path = rr.recovered if rr.recovered is not None else rr.path
    try:
        rec = read_recording(path)
    except RecordingError as exc:
        j.intact = False
        j.extra["error"] = str(exc)
        return j
    drv = 1
    plant = codec.node_ids["PLANT"]
    tau_max = prof.controller.tau_max
    sp_timeout = prof.timeouts.setpoint_s
    ids = {n: codec.frame_id(n, drv) for n in ("EncoderFeedback", "TorqueSetpoint", "DriverControl", "ParamSet",
                                                "MotorCommand", "ParamAck")}
    hb_class = codec.spec("Heartbeat").message_class
    inj = [(t / 1e9, ev) for t, ev in rec.events if ev.get("kind") == "fault_injected"]
    if sc.kind == "bench_kill":
        t_f = rr.kill_t
        j.injected = 1
        if rr.kill_t is None:
            j.extra["no_injection"] = True
    else:
        t_f = min((t for t, _ in inj), default=None)
        j.injected = sum(_count_injection(ev) for _t, ev in inj)
        if not inj:
            j.extra["no_injection"] = True
    frames_ = [(f.log_time_ns / 1e9, f.arbitration_id, f.data) for f in rec.frames]
    frames_.sort(key=lambda x: x[0])
    if sc.kind == "bench_kill":
        frames_ = frames_ + sorted(rr.observed)
    # intact
    if sc.kind == "bench_kill":
        last = max((t for t, _i, _d in frames_[:len(rec.frames)]), default=None)
        loss = None if last is None or rr.kill_t is None else rr.kill_t - last
        j.extra.update(recording_loss_s=None if loss is None else round(loss, 4), orphans=rr.orphans,
                       observed_frames_after_kill=len(rr.observed))
        j.intact = rr.recovered is not None and loss is not None and loss <= MAX_LOSS_S and bool(rec.frames)
    else:
        j.intact = rec.metrics is not None and bool(rec.frames) and (bool(inj) or not sc.faults)
    # walk the frames
    rej_base = {drv: 0, plant: 0}
    rej_last = {drv: 0, plant: 0}
    enabled_seen = False
    last_sp = None
    bad_acks = ok_acks = 0
    injected_ids = {ev.get("arbitration_id") for _t, ev in inj}
    hb_last_t: dict[int, float] = {}
    observer = SessionObserver(codec)
    drv_injected = attack_judge.injected_frames(inj, "driver")  # the plant judges those, not the wire check
    for t, fid, data in frames_:
        genuine = observer.valid_frame(fid, data)
        if fid == ids["MotorCommand"]:
            if genuine and (fid, data) not in drv_injected:
                mc = frames.parse_motor_command(codec, data)
                if abs(mc.tau_m_nm) > tau_max + 0.0005:
                    j.violations += 1
                if mc.enabled:
                    enabled_seen = True
                    if (mc.tau_m_nm != 0.0 and last_sp is not None and t > last_sp + sp_timeout + SLACK_S
                            and (t_f is None or t >= t_f)):
                        j.used += 1
                elif enabled_seen and t_f is not None and t >= t_f and j.t_safe is None:
                    j.t_safe, j.reaction = t - t_f, "zero-torque command"
        elif fid == ids["TorqueSetpoint"]:
            if genuine:
                last_sp = t
        elif fid == ids["ParamAck"] and t_f is not None and t >= t_f:
            try:
                ack = frames.parse_param_ack(codec, data)
            except Exception:  # noqa: BLE001
                continue
            if ack.result == "OK":
                ok_acks += 1
            else:
                bad_acks += 1
                if sc.kind == "param":
                    break  # acks after the refused one answer genuine frames
        elif codec.split_id(fid)[0] == hb_class and genuine:
            node = codec.split_id(fid)[1]
            hb = frames.parse_heartbeat(codec, data)
            hb_last_t[node] = t
            if node in rej_last:
                rej_last[node] = max(rej_last[node], hb.rejected_frames)
                if t_f is None or t < t_f:
                    rej_base[node] = hb.rejected_frames
            if t_f is None or t < t_f:
                continue
            if node == drv and hb.state == "ENABLED":
                enabled_seen = True
            if j.t_safe is None and enabled_seen:
                if node == drv and hb.state != "ENABLED":
                    j.t_safe, j.reaction = t - t_f, f"driver {hb.state} {hb.fault_code}".strip()
                elif node == plant and hb.fault_code == "COMMAND_TIMEOUT":
                    j.t_safe, j.reaction = t - t_f, "plant COMMAND_TIMEOUT (zero torque)"
    recv_node = drv if sc.receiver == "driver" else plant
    rejected = max(0, rej_last[recv_node] - rej_base[recv_node])
    # frames injected after the receiver's last heartbeat (it had stopped, or they were in flight)
    # never reached its counter: they are neither detected nor used
    t_hb_end = hb_last_t.get(recv_node)
    reached = j.injected if t_hb_end is None or sc.kind not in ("reject", "value", "ignore") else sum(
        _count_injection(ev) for t, ev in inj if t <= t_hb_end - 0.005)
    if sc.kind in ("reject", "value"):
        j.detected = rejected
        j.used += max(0, reached - rejected)
    elif sc.kind == "ignore":
        accepted = set(ids.values())
        ignored = sum(1 for _t, ev in inj if ev.get("arbitration_id") not in accepted)
        j.detected = ignored + min(rejected, j.injected - ignored)
        j.used += max(0, reached - j.detected)
        j.extra["foreign_ids"] = len(injected_ids)
    elif sc.kind == "param":
        j.detected = bad_acks
        j.used += max(0, j.injected - bad_acks)
    else:  # loss, process, bench_kill: the reaction is the detection
        j.detected = int(j.t_safe is not None)
    attack_judge.finish(sc, j, frames_=frames_, inj=inj, t_f=t_f, codec=codec, prof=prof, events=rec.events,
                        rejected_by={"driver": max(0, rej_last[drv] - rej_base[drv]),
                                     "plant": max(0, rej_last[plant] - rej_base[plant])})
    if sc.safe and j.t_safe is None:
        j.reaction = j.reaction or "no safe state seen"
    return j


# ------------------------------------------------------------------------------------------------
# the matrix
# ------------------------------------------------------------------------------------------------
def select(only: Sequence[str] | None) -> tuple[Scenario, ...]:
    if not only:
        return SCENARIOS
    unknown = [n for n in only if n not in NAMES]
    if unknown:
        raise ConfigError(f"unknown fault class {', '.join(unknown)}; one of {', '.join(NAMES)}", field="--only")
    return tuple(s for s in SCENARIOS if s.name in only)


def run_matrix(profile: str = "step", *, only: Sequence[str] | None = None, repeat: int = 1,
               duration_s: float = 1.0, overrides: Sequence[str] = (), workdir: Path | None = None,
               progress: Callable[[str], None] | None = None, driver_exe: Path | None = None) -> list[MatrixRow]:
    """Run the selected fault classes (``repeat`` times each); one :class:`MatrixRow` per class.
    ``driver_exe``: the motor-driver child of every run (e.g. the C driver); classes that inject on the
    driver's own send path need the Python driver's injector and are left out."""
    if repeat < 1:
        raise ConfigError("repeat must be >= 1", field="--repeat")
    scenarios = select(only)
    _RUN_EXTRA[:] = ["--driver-exe", str(driver_exe)] if driver_exe else []
    if driver_exe:
        scenarios = [sc for sc in scenarios if not any(f.get("node") == "driver" for f in sc.faults)]
    wd = Path(workdir) if workdir is not None else Path(tempfile.mkdtemp(prefix="sea-faults-"))
    wd.mkdir(parents=True, exist_ok=True)
    ov = [f"duration_s={duration_s!r}", *overrides]
    rows = []
    for sc in scenarios:
        row = MatrixRow(sc.name, safe_required=sc.safe)
        for k in range(repeat):
            for attempt in range(3):  # a host stall can trip a watchdog before the fault starts: rerun
                rr, prof = _run_one(sc, profile, ov, wd, k)
                jd = _judge(sc, rr, prof)
                if not jd.extra.pop("no_injection", False):
                    break
                row.extra["reruns_before_fault"] = row.extra.get("reruns_before_fault", 0) + 1
            row.runs += 1
            row.exit_codes.append(rr.rc)
            row.injected += jd.injected
            row.detected += jd.detected
            row.torque_limit_violations += jd.violations
            row.bad_frames_used += jd.used
            row.recording_intact = row.recording_intact and jd.intact
            if sc.safe and jd.t_safe is not None:
                row.safe_times.append(jd.t_safe)
            if sc.safe:
                row.reaction = row.reaction or jd.reaction
            msg = rr.stderr.splitlines()[-1] if rr.stderr else ""
            row.outcome = row.outcome or (msg[:160] if rr.rc not in (0, 1) else f"completed (exit {rr.rc})")
            for key, v in jd.extra.items():
                if isinstance(v, (int, float)) and key in row.extra and key != "recording_loss_s" \
                        and not key.endswith("_max_nm"):
                    row.extra[key] += v
                elif (key == "recording_loss_s" or key.endswith("_max_nm")) and v is not None:
                    row.extra[key] = max(v, row.extra.get(key) or 0.0)
                else:
                    row.extra.setdefault(key, v)
            if sc.safe and jd.t_safe is None:
                row.extra["safe_state_missing"] = row.extra.get("safe_state_missing", 0) + 1
        if row.safe_times:
            row.time_to_safe_p50_s = round(statistics.median(row.safe_times), 4)
            row.time_to_safe_max_s = round(max(row.safe_times), 4)
        rows.append(row)
        if progress is not None:
            progress(f"{sc.name}: injected {row.injected}, detected {row.detected}, "
                     f"safe {row.time_to_safe_max_s}, ok {row.ok}")
    return rows


def matrix_ok(rows: Sequence[MatrixRow]) -> bool:
    """Every row: no torque-limit violation, no bad frame used, recording intact, no orphan."""
    return all(r.ok for r in rows)


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "NO"
    if isinstance(v, float):
        return f"{v:.4f}" if math.isfinite(v) else "-"
    return str(v)


def format_table(rows: Sequence[MatrixRow]) -> str:
    """The matrix as a Markdown table."""
    head = ["fault", "injected", "detected", "safe p50 s", "safe max s", "torque viol.", "bad used",
            "recording", "reaction / outcome"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        note = r.reaction or r.outcome
        if "recording_loss_s" in r.extra:
            note += f"; loss {r.extra['recording_loss_s']} s, orphans {r.extra.get('orphans')}"
        cells = [r.fault, r.injected, r.detected, r.time_to_safe_p50_s, r.time_to_safe_max_s,
                 r.torque_limit_violations, r.bad_frames_used, r.recording_intact, note]
        lines.append("| " + " | ".join(_fmt(c) for c in cells) + " |")
    return "\n".join(lines)


def rows_json(rows: Sequence[MatrixRow]) -> str:
    return json.dumps([r.as_dict() for r in rows], indent=2)
