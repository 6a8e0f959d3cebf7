"""Fault injection in a bus run: the bench's own FaultyBus, the children's fault files and logs,
and the process faults (SIGSTOP / SIGKILL of the plant or the driver) on the run's clock."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path
from typing import Any

from bench.faults import FaultyBus, dump_faults_file, faults_for_node, read_log
from bench.faults.runlog import ARM_ON, injection_record
from bench.profiles import Profile
from bench.protocol import Codec
from bench.recording.writer import RunWriter
from bench.runner.children import Children


def _ns(t_s: float) -> int:
    return int(round(t_s * 1e9))


def _injection_logger(writer: RunWriter, bus_ref: list[Any]):
    def log(inj: Any) -> None:
        t0 = bus_ref[0].t0 if bus_ref else None
        rec = injection_record(inj, t0)
        writer.event(_ns(rec["t_abs_s"]) if rec["t_abs_s"] is not None else time.time_ns(), "fault_injected", **rec)

    return log


def wrap_bench_bus(tap: Any, profile: Profile, codec: Codec, writer: RunWriter, driver_node_id: int) -> Any:
    """The bench's bus behind a FaultyBus when the profile has faults on the bench's path."""
    mine = faults_for_node(profile.faults, "bench")
    if not mine:
        return tap
    arm = "ParamSet" if any(getattr(f, "message", None) == "ParamSet" for f in mine) else ARM_ON
    ref: list[Any] = []
    fb = FaultyBus(tap, mine, codec=codec, clock=time.time, log=_injection_logger(writer, ref), node="bench",
                   arm_on=arm, driver_node_id=driver_node_id)
    ref.append(fb)
    return fb


class ProcessFaults:
    """stop_process / kill_process of the plant or the driver, at ``t_start_s`` after the first setpoint."""

    _NAMES = {"plant": "plant-emulator", "driver": "motor-driver"}

    def __init__(self, faults: tuple[Any, ...], children: Children, writer: RunWriter) -> None:
        self.children, self.writer = children, writer
        self.todo = sorted((f.t_start_s, i, f) for i, f in enumerate(faults) if f.target in self._NAMES)
        self.resume: list[tuple[float, int, Any]] = []
        self.stopped: set[int] = set()

    def poll(self, now_s: float) -> None:
        while self.todo and self.todo[0][0] <= now_s:
            _t, i, f = self.todo.pop(0)
            child = self.children.get(self._NAMES[f.target])
            if child is None or child.proc.poll() is not None:
                continue
            pid = child.proc.pid
            sig = signal.SIGSTOP if f.type == "stop_process" else signal.SIGKILL
            t_abs = time.time()
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                continue
            if sig == signal.SIGSTOP:
                self.stopped.add(pid)
                self.resume.append((f.t_start_s + f.duration_s, i, child))
            self.writer.event(_ns(t_abs), "fault_injected", type=f.type, node="bench", target=f.target,
                              pid=pid, signal=sig.name, fault=i, t_s=now_s, t_abs_s=t_abs,
                              **({"duration_s": f.duration_s} if f.duration_s is not None else {}))
        for item in list(self.resume):
            if item[0] <= now_s:
                self.resume.remove(item)
                self._cont(item[2], now_s)

    def _cont(self, child: Any, now_s: float | None) -> None:
        pid = child.proc.pid
        if pid not in self.stopped:
            return
        self.stopped.discard(pid)
        try:
            os.kill(pid, signal.SIGCONT)
        except ProcessLookupError:
            return
        self.writer.event(time.time_ns(), "fault_cleared", type="stop_process", target=child.name, pid=pid,
                          signal="SIGCONT", t_s=now_s)

    def release_all(self) -> None:
        """SIGCONT every child still stopped (before the children are stopped)."""
        for _t, _i, child in list(self.resume):
            self._cont(child, None)
        self.resume.clear()


def fault_files(profile: Profile, workdir: Path, codec: Codec) -> dict[str, tuple[Path, Path]]:
    """Faults file and log path per child node that has bus faults."""
    out = {}
    for node in ("plant", "driver"):
        mine = faults_for_node(profile.faults, node)
        if mine:
            ff, log = workdir / f"{node}.faults.json", workdir / f"{node}.faults.log"
            dump_faults_file(mine, ff, codec)
            out[node] = (ff, log)
    return out


def merge_child_logs(writer: RunWriter, files: dict[str, tuple[Path, Path]]) -> None:
    """Copy the children's injection logs into the recording as ``fault_injected`` events."""
    for node, (_ff, log) in files.items():
        try:
            entries = read_log(log)
        except (OSError, ValueError) as exc:
            writer.event(time.time_ns(), "fault_log_missing", node=node, reason=str(exc))
            continue
        for rec in entries:
            t = rec.get("t_abs_s")
            writer.event(_ns(t) if isinstance(t, (int, float)) else time.time_ns(), "fault_injected", **rec)
