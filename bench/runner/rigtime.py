"""Whether the rig of a realtime run kept real time: its nodes' stalls and the plant's missed ticks.

After a realtime run the plant emulator's and the motor driver's stats files (``--stats-json``) and
the bench's own late setpoints are turned into recording events (see :mod:`bench.report.judge`):
one ``host_stall`` per loop gap longer than a period (``process``, ``t_run_s`` from the profile's
setpoint 0, ``duration_s``), one ``deadline_misses`` with the plant's missed ticks, and figures for
the ``timing`` event. A run ended by a driver watchdog (ENCODER_TIMEOUT, SETPOINT_TIMEOUT) that a
stall of the rig explains is marked ``run_invalid``: the rig stalled, the driver did its job.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bench.procutil import Stall
from bench.profiles import Profile
from bench.recording.writer import RunWriter
from bench.report.judge import INVALID_EVENT, MISSES_EVENT, STALL_EVENT, describe_stall

__all__ = ["INVALID_EVENT", "RigTime", "collect", "stall_behind_abort"]

#: driver faults a stall of the rig can cause (a watchdog): the profile timeout behind each, and the
#: processes whose stall starves it (the sender of the watched stream, or the driver itself); the
#: setpoints' sender is the plant emulator when the rig ran the sequence, else the bench
WATCHDOG_FAULTS = {"ENCODER_TIMEOUT": ("encoder_s", ("plant-emulator", "motor-driver")),
                   "SETPOINT_TIMEOUT": ("setpoint_s", ("bench", "motor-driver"))}
#: stalls explain a watchdog trip when, together, they cover at least this share of one timeout's span
#: before the trip (a plant stall followed by a driver stall starves the driver as one stall would)
EXPLAINS_SHARE = 0.5


@dataclass
class RigTime:
    """What the children and the bench measured of the run's timing."""

    stalls: list[Stall] = field(default_factory=list)
    timing: dict[str, Any] = field(default_factory=dict)
    t_profile_mono: float | None = None


def _read(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def _stalls(stats: dict[str, Any], default_process: str) -> list[Stall]:
    out = []
    for d in stats.get("stalls") or ():
        try:
            out.append(Stall(str(d.get("process", default_process)), float(d["t_mono_s"]), float(d["duration_s"])))
        except (KeyError, TypeError, ValueError, AttributeError):
            continue
    return out


def collect(plant_stats: Path, driver_stats: Path, session: Any, writer: RunWriter) -> RigTime:
    """Read the children's stats, record stalls and missed ticks as events; the figures for ``timing``."""
    plant, driver = _read(plant_stats), _read(driver_stats)
    rig = RigTime()
    stalls = _stalls(plant, "plant-emulator") + _stalls(driver, "motor-driver")
    if session is not None:
        stalls += session.bench_stalls
        rig.t_profile_mono = session.t_profile_mono
    stalls.sort(key=lambda st: st.t_mono_s)
    rig.stalls = stalls
    t0 = rig.t_profile_mono
    # wall-clock log times for the events: monotonic and wall clock differ by a constant here
    offset_ns = time.time_ns() - time.monotonic_ns()
    if t0 is not None:
        for st in stalls:
            writer.event(int(st.t_mono_s * 1e9) + offset_ns, STALL_EVENT, process=st.process,
                         t_run_s=round(st.t_mono_s - t0, 6), duration_s=round(st.duration_s, 6))
        end = getattr(session, "t_stream_end_mono", None)
        if end is not None:
            rig.timing["stream_s"] = end - t0
    if "missed_ticks" in plant:
        writer.event(time.time_ns(), MISSES_EVENT, ranges=plant["missed_ticks"],
                     first_measured_tick=plant.get("first_measured_tick"))
    t = rig.timing
    for key, val in (("plant_bad_frames", plant.get("bad_frames")), ("stale_commands", plant.get("stale_commands")),
                     ("driver_bad_frames", driver.get("bad_frames")),
                     ("driver_stale_frames", driver.get("stale_frames"))):
        if isinstance(val, (int, float)):
            t[key] = val
    return rig


def _watched(code: str, session: Any) -> tuple[str, tuple[str, ...]] | None:
    """The profile timeout behind watchdog ``code`` and the processes that feed it in this run."""
    watched = WATCHDOG_FAULTS.get(code)
    if watched is None:
        return None
    key, processes = watched
    if code == "SETPOINT_TIMEOUT" and getattr(session, "capture_imported", False):
        processes = tuple("plant-emulator" if p == "bench" else p for p in processes)
    return key, processes


def densest_span(stalls: list[Stall], span_s: float, lo: float, hi: float) -> tuple[float, float]:
    """The start and the stalled time of the ``span_s`` long interval within ``[lo, hi]`` that the
    union of ``stalls`` covers most (overlapping stalls counted once)."""
    ivs = sorted((max(st.t_mono_s, lo), min(st.t_mono_s + st.duration_s, hi)) for st in stalls)
    merged: list[list[float]] = []
    for a, b in ivs:
        if b <= a:
            continue
        if merged and a <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], b)
        else:
            merged.append([a, b])
    best = (lo, 0.0)
    # the covered time is piecewise linear in the interval's start: its maximum is where an edge of
    # the interval meets an edge of a stall
    for start in [a for a, _ in merged] + [b - span_s for _, b in merged]:
        start = min(max(start, lo), max(lo, hi - span_s))
        covered = sum(max(0.0, min(b, start + span_s) - max(a, start)) for a, b in merged)
        if covered > best[1]:
            best = (start, covered)
    return best


def _describe(st: Stall, rig: RigTime) -> str:
    """``st`` in words, its time counted from the profile's setpoint 0 when the run had one."""
    t0 = rig.t_profile_mono if rig.t_profile_mono is not None else st.t_mono_s
    return describe_stall({"process": st.process, "duration_s": st.duration_s, "t_run_s": st.t_mono_s - t0})


def _fell_behind(behind: tuple[int, int, float], rig: RigTime, profile: Profile) -> str:
    """The reason of a run the plant emulator could not finish in time: its clock slipped in stalls."""
    ticks, n_ticks, elapsed_s = behind
    lost_s = elapsed_s - ticks / profile.controller.rate_hz
    plant = [st for st in rig.stalls if st.process == "plant-emulator"]
    reason = (f"the rig fell behind real time: the plant emulator ran {ticks} of {n_ticks} ticks in "
              f"{elapsed_s:.1f} s ({lost_s:.2f} s lost")
    if plant:
        reason += f"; {len(plant)} plant stalls, worst: " + _describe(max(plant, key=lambda st: st.duration_s), rig)
    return reason + ")"


def stall_behind_abort(aborted: str, session: Any, rig: RigTime, profile: Profile) -> str | None:
    """Why an aborted run is INVALID rather than a failure of the driver: the rig fell behind real time
    (its sequence did not finish in time), or its stalls tripped a driver watchdog (None when neither
    explains the abort, or the profile injects faults)."""
    if profile.faults or session is None:
        return None
    if getattr(session, "rig_behind", None) is not None:
        return _fell_behind(session.rig_behind, rig, profile)
    if session.driver_fault is None:
        return None
    t_fault, code = session.driver_fault
    watched = _watched(code, session)
    if watched is None or code not in aborted:
        return None
    key, processes = watched
    timeout = float(getattr(profile.timeouts, key))
    # the fault is heard by the bench up to a heartbeat period (20 ms) after the watchdog tripped
    lo, hi = t_fault - timeout - 0.1, t_fault
    cands = [st for st in rig.stalls if st.process in processes
             and st.t_mono_s <= hi and st.t_mono_s + st.duration_s >= lo]
    start, covered = densest_span(cands, timeout, lo, hi)
    if covered < EXPLAINS_SHARE * timeout:
        return None
    inside = [st for st in cands if st.t_mono_s < start + timeout and st.t_mono_s + st.duration_s > start]
    desc = _describe(max(inside, key=lambda st: st.duration_s), rig)
    if len(inside) > 1:
        desc += (f" (with {len(inside) - 1} more stall{'s' * (len(inside) > 2)} of "
                 f"{', '.join(sorted({st.process for st in inside}))}: {1e3 * covered:.1f} ms stalled in "
                 f"{1e3 * timeout:g} ms)")
    return (f"the rig stalled: {desc}, which tripped the driver's {code} watchdog ({1e3 * timeout:g} ms); "
            f"not a driver fault")
