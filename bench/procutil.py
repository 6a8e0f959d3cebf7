"""Process plumbing shared by the bench's child processes: clean stop on signals, no orphans.

- :class:`StopFlag` turns SIGTERM/SIGINT into a flag the loops poll (they finish their last tick,
  command zero torque where that is their job, write their stats and close the bus).
- :func:`die_with_parent` asks the kernel (Linux ``PR_SET_PDEATHSIG``) to send SIGTERM when the
  parent dies, so a killed bench never leaves an emulator or driver running.
- :func:`set_timer_slack` lowers the kernel's timer slack so short ``select`` timeouts wake on time.
"""

from __future__ import annotations

import ctypes
import gc
import ctypes.util
import os
import signal
import sys
import types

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
