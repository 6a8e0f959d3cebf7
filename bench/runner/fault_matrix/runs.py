"""One run of a fault-matrix row: ``bench run`` as a subprocess with the row's faults in its profile;
for the killed-bench row, the run is SIGKILLed while an observer watches the bus and its children."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from bench.errors import RecordingError
from bench.runner.fault_matrix.scenario import T_FAULT, Scenario

__all__ = ["RunResult", "profile_yaml", "run_bench_kill", "run_one"]


def profile_yaml(profile: str, overrides: Sequence[str], faults: Sequence[dict[str, Any]], path: Path) -> Any:
    """Write ``profile`` (with ``overrides``) and ``faults`` as its ``faults:`` list to ``path``; the loaded profile."""
    from bench.profiles import load_profile, profile_to_dict

    prof = load_profile(profile, list(overrides))
    d = profile_to_dict(prof)
    d["faults"] = [dict(f) for f in faults]
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    return load_profile(str(path))  # validates the faults too


def _bench_cmd(yaml_path: Path, out: Path, extra: Sequence[str] = ()) -> list[str]:
    return [sys.executable, "-m", "bench.cli", "run", str(yaml_path), "-o", str(out), "--json", *extra]


@dataclass
class RunResult:
    """What one fault run left: its recording, exit code, stderr; for the killed bench, what was watched."""

    path: Path
    rc: int
    stderr: str
    kill_t: float | None = None
    observed: list[tuple[float, int, bytes]] = field(default_factory=list)
    orphans: int = 0
    recovered: Path | None = None
    recover_error: str | None = None


def run_one(sc: Scenario, profile: str, overrides: Sequence[str], workdir: Path, k: int,
            run_extra: Sequence[str] = ()) -> tuple[RunResult, Any]:
    """Run ``k`` of row ``sc``: ``bench run`` as a subprocess (``run_extra``: more options, e.g. --driver-exe)."""
    yp = workdir / f"{sc.name}-{k}.yaml"
    prof = profile_yaml(profile, [*overrides, *sc.overrides], () if sc.kind == "bench_kill" else sc.faults, yp)
    out = workdir / f"{sc.name}-{k}.mcap"
    if sc.kind == "bench_kill":
        return run_bench_kill(sc, yp, out, prof, run_extra), prof
    p = subprocess.run(_bench_cmd(yp, out, run_extra), capture_output=True, text=True, timeout=120)
    return RunResult(out, p.returncode, p.stderr.strip()), prof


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
    """Log time of the first TorqueSetpoint frame already on disk (None: none yet): in the recording's
    /can/capture, else in the rig's capture of a realtime run the plant records."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    from bench.recording.rigcapture import iter_blocks, rig_capture_path
    from bench.recording.writer import CAPTURE_TOPIC

    def recording_payloads():
        cap = None
        with path.open("rb") as fh:
            for rec in StreamReader(fh, validate_crcs=False).records:
                if isinstance(rec, Channel) and rec.topic == CAPTURE_TOPIC:
                    cap = rec.id
                elif isinstance(rec, Message) and rec.channel_id == cap:
                    yield rec.data

    for payloads in (recording_payloads, lambda: (p for *_head, p in iter_blocks(rig_capture_path(path)))):
        t = _first_with_id(payloads, setpoint_id)
        if t is not None:
            return t
    return None


def _first_with_id(payloads: Callable[[], Iterable[bytes]], arbitration_id: int) -> int | None:
    """Log time of the first frame with ``arbitration_id`` in a stream of /can/capture payloads; a file
    still being written (or not there yet) gives what was readable."""
    from bench.recording.writer import unpack_capture

    try:
        for blob in payloads():
            for f in unpack_capture(blob):
                if f.arbitration_id == arbitration_id:
                    return f.log_time_ns
    except Exception:  # noqa: BLE001 - a file being written, or not there yet: read what is there
        return None
    return None


def run_bench_kill(sc: Scenario, yp: Path, out: Path, prof: Any, run_extra: Sequence[str] = ()) -> RunResult:
    """Start ``bench run``, SIGKILL it T_FAULT s into streaming, watch the bus and the processes."""
    from bench.protocol import Codec
    from bench.recording.recover import recover
    from bench.transport import host_local_channel, resolve_bus_config

    sp_id = Codec.load().frame_id("TorqueSetpoint", 1)
    ch, port = host_local_channel()
    cfg = resolve_bus_config(None, ch, None, None, None, port)
    proc = subprocess.Popen(_bench_cmd(yp, out, [*run_extra, "-c", ch, "--port", str(port)]),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    res = RunResult(out, 0, "")
    kids: set[int] = set()
    t_first = _wait_for_streaming(proc, out, sp_id, kids)
    if t_first is None:
        proc.kill()
        proc.wait()
        res.rc = proc.returncode
        res.stderr = "bench run never started streaming"
        return res
    kids |= _children_of(proc.pid)
    if not _kill_and_watch(proc, cfg, t_first / 1e9 + T_FAULT, kids, res):
        return res
    res.rc = proc.returncode
    res.stderr = (proc.stderr.read() if proc.stderr else "").strip()
    res.orphans = _reap(kids)
    try:
        res.recovered = recover(out).output
    except RecordingError as exc:
        res.recover_error = str(exc)
    return res


def _wait_for_streaming(proc: subprocess.Popen, out: Path, sp_id: int, kids: set[int]) -> int | None:
    """Log time of the run's first setpoint once it is on disk (None: the run ended or 60 s passed);
    collects the run's children in ``kids`` meanwhile."""
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        kids |= _children_of(proc.pid)
        if out.exists():
            t_first = _first_setpoint_ns(out, sp_id)
            if t_first is not None:
                return t_first
        time.sleep(0.02)
    return None


def _kill_and_watch(proc: subprocess.Popen, cfg: Any, t_kill: float, kids: set[int], res: RunResult) -> bool:
    """SIGKILL ``proc`` at wall time ``t_kill``, then record 1 s of the bus in ``res.observed``.

    False (``res`` holds its exit code and stderr) when the run ended before the kill (e.g. a host stall
    tripped a watchdog).
    """
    from bench.transport import open_bus

    obs = open_bus(cfg)
    try:
        while time.time() < t_kill:
            obs.drain()
            time.sleep(0.005)
        kids |= _children_of(proc.pid)
        if proc.poll() is not None:
            res.rc = proc.returncode
            res.stderr = "bench run ended before the kill: " + (proc.stderr.read() if proc.stderr else "")
            return False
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
    return True


def _reap(kids: set[int]) -> int:
    """How many of ``kids`` are still alive 3 s on (orphans); those are killed, whatever the verdict."""
    t_end = time.monotonic() + 3.0
    while time.monotonic() < t_end and any(_alive(p) for p in kids):
        time.sleep(0.05)
    orphans = sum(_alive(p) for p in kids)
    for p in kids:
        if _alive(p):
            try:
                os.kill(p, signal.SIGKILL)
            except ProcessLookupError:
                pass
    return orphans
