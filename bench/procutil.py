"""Process plumbing shared by the bench's child processes: clean stop on signals, no orphans.

- :class:`StopFlag` turns SIGTERM/SIGINT into a flag the loops poll (they finish their last tick,
  command zero torque where that is their job, write their stats and close the bus).
- :func:`die_with_parent` asks the kernel (Linux ``PR_SET_PDEATHSIG``) to send SIGTERM when the
  parent dies, so a killed bench never leaves an emulator or driver running.
- :func:`set_timer_slack` lowers the kernel's timer slack so short ``select`` timeouts wake on time.
- :class:`StallMeter` finds the loop gaps (host stalls) of a realtime loop; :class:`TickRanges` keeps
  a set of tick numbers (deadline misses) as runs.
"""

from __future__ import annotations

import ctypes
import gc
import ctypes.util
import os
import signal
import sys
import time
import types
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

_PR_SET_PDEATHSIG = 1
_PR_SET_TIMERSLACK = 29
SPIN_NICE = 5


class StopFlag:
    """Set by SIGTERM or SIGINT; ``bool(flag)`` is True once a stop was asked for."""

    def __init__(self) -> None:
        self.signum: int | None = None
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, self._handler)

    def _handler(self, signum: int, _frame: types.FrameType | None) -> None:
        self.signum = signum

    def __bool__(self) -> bool:
        return self.signum is not None


def _prctl(option: int, arg: int) -> bool:
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return libc.prctl(option, arg, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def die_with_parent(parent_pid: int | None) -> bool:
    """Get SIGTERM when the parent dies; if it is already gone, stop now. True if armed."""
    armed = _prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM))
    if parent_pid is not None and os.getppid() != parent_pid:
        os.kill(os.getpid(), signal.SIGTERM)
    return armed


class NoGC:
    """Context: collect once, freeze what exists, and pause the cyclic collector (refcounting still
    frees everything the loops drop). A gen-2 collection of a process that imported numpy and scipy
    stalls for milliseconds: longer than a 5 kHz loop's watchdog."""

    def __enter__(self) -> NoGC:
        gc.collect()
        gc.freeze()
        gc.disable()
        return self

    def __exit__(self, *exc: object) -> None:
        gc.enable()
        gc.unfreeze()


class SigintLatch:
    """Context: a SIGINT (Ctrl-C) while inside is remembered (``fired``) instead of raising
    KeyboardInterrupt, so that a recording being finished is finished; the previous handler is back
    at exit. Only in the main thread (elsewhere it does nothing)."""

    def __init__(self) -> None:
        self.fired = False
        self._old: Any = None

    def _handler(self, _signum: int, _frame: types.FrameType | None) -> None:
        self.fired = True

    def __enter__(self) -> SigintLatch:
        try:
            self._old = signal.signal(signal.SIGINT, self._handler)
        except ValueError:  # not the main thread
            self._old = None
        return self

    def __exit__(self, *exc: object) -> None:
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)


def pin_to_cpu(cpu: int | None) -> bool:
    """Pin this process to one CPU (Linux); None: leave it. True if pinned."""
    if cpu is None or not hasattr(os, "sched_setaffinity"):
        return False
    try:
        os.sched_setaffinity(0, {cpu % (os.cpu_count() or 1)})
        return True
    except OSError:
        return False


def lower_priority(increment: int = SPIN_NICE) -> bool:
    """Raise this process's nice value, so the scheduler runs any waking task before it."""
    try:
        os.nice(increment)
        return True
    except OSError:
        return False


def set_timer_slack(ns: int = 1000) -> bool:
    """Set this process's timer slack (Linux; default 50 us) to ``ns``. True if it worked."""
    return _prctl(_PR_SET_TIMERSLACK, ns)


#: at most this many stalls are kept per process (the count and the total go on beyond it)
MAX_STALLS_KEPT = 10_000


@dataclass(frozen=True)
class Stall:
    """A loop gap: ``process`` did not run its loop for ``duration_s`` from ``t_mono_s``
    (``time.monotonic()``, the same in every process of a host)."""

    process: str
    t_mono_s: float
    duration_s: float

    def as_dict(self) -> dict[str, Any]:
        """JSON form."""
        return {"process": self.process, "t_mono_s": self.t_mono_s, "duration_s": self.duration_s}


class StallMeter:
    """Loop gaps longer than one control period of a realtime loop that waits in ``recv``.

    Call :meth:`before_wait` with the timeout the loop is about to wait for and :meth:`after_wait`
    with the receive timestamp of the frame it got (None on timeout). The gap of one iteration is its
    wall time minus the time it meant to be idle (the timeout, or until the frame came): for a
    busy-polling loop that is the whole iteration; for a sleeping one, its work plus its wake-up delay.
    ``clock`` is the clock of the receive timestamps.
    """

    __slots__ = ("period_s", "process", "clock", "stalls", "count", "total_s", "_prev", "_before", "_timeout")

    def __init__(self, period_s: float, process: str, clock: Callable[[], float]) -> None:
        self.period_s, self.process, self.clock = period_s, process, clock
        self.stalls: list[Stall] = []
        self.count = 0
        self.total_s = 0.0
        self._prev: float | None = None
        self._before = 0.0
        self._timeout = 0.0

    def before_wait(self, timeout_s: float) -> None:
        """The loop is about to wait up to ``timeout_s`` for a frame."""
        self._before = self.clock()
        self._timeout = timeout_s

    def after_wait(self, frame_ts: float | None) -> None:
        """The wait ended (with a frame received at ``frame_ts``, or None)."""
        now = self.clock()
        idle = self._timeout
        if frame_ts is not None:
            idle = min(max(frame_ts - self._before, 0.0), idle)
        prev, self._prev = self._prev, now
        if prev is None:
            return
        span = now - prev
        gap = span - idle
        if gap > self.period_s:
            self.count += 1
            self.total_s += gap
            if len(self.stalls) < MAX_STALLS_KEPT:
                self.stalls.append(Stall(self.process, time.monotonic() - span, gap))


class TickRanges:
    """A growing set of tick numbers, added in increasing order, kept as ``[first, count]`` runs."""

    __slots__ = ("ranges",)

    def __init__(self) -> None:
        self.ranges: list[list[int]] = []

    def add(self, tick: int) -> None:
        """Add ``tick`` (not below the last one added)."""
        r = self.ranges
        if r and r[-1][0] + r[-1][1] == tick:
            r[-1][1] += 1
        elif not r or tick >= r[-1][0] + r[-1][1]:
            r.append([tick, 1])

    def __deepcopy__(self, memo: dict) -> TickRanges:
        out = TickRanges()
        out.ranges = [list(x) for x in self.ranges]
        return out
