"""The recorded-frame record shared by the writer and the reader."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class RawFrame:
    """One recorded bus frame (log time in integer nanoseconds)."""

    log_time_ns: int
    arbitration_id: int
    data: bytes
