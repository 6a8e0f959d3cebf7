"""Process plumbing shared by the bench's child processes: clean stop on signals, no orphans.

- :class:`StopFlag` turns SIGTERM/SIGINT into a flag the loops poll (they finish their last tick,
  command zero torque where that is their job, write their stats and close the bus).
- :func:`die_with_parent` asks the kernel (Linux ``PR_SET_PDEATHSIG``) to send SIGTERM when the
  parent dies, so a killed bench never leaves an emulator or driver running.
- :func:`set_timer_slack` lowers the kernel's timer slack so short ``select`` timeouts wake on time.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import sys
import types

_PR_SET_PDEATHSIG = 1
_PR_SET_TIMERSLACK = 29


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


def set_timer_slack(ns: int = 1000) -> bool:
    """Set this process's timer slack (Linux; default 50 us) to ``ns``. True if it worked."""
    return _prctl(_PR_SET_TIMERSLACK, ns)
