"""What the realtime benchmarks share: the shipped profiles and one recorded bus run."""

from __future__ import annotations

import time
from pathlib import Path

from bench.profiles import load_profile
from bench.runner.run import RunOptions, RunOutcome, run_on_bus
from bench.transport import resolve_bus_config

SHIPPED = ("step", "sine", "chirp", "square", "weighted_sine", "hold_push")


def run_profile(name: str, overrides, out: Path, interface, channel, mode: str = "realtime",
                sequencer: str = "rig") -> RunOutcome:
    """``bench run NAME`` (with ``overrides``) recorded to ``out``, as the CLI would run it."""
    prof = load_profile(name, overrides)
    return run_on_bus(prof, RunOptions(bus=resolve_bus_config(interface, channel), output=out, mode=mode,
                                       sequencer=sequencer))


def stamp() -> str:
    """``2026-12-15 15:00:00 UTC loadavg ['0.5', ...]``: when, and how busy the host was."""
    return f"{time.strftime('%Y-%m-%d %H:%M:%S %Z')} loadavg {open('/proc/loadavg').read().split()[:3]}"
