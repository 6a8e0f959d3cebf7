"""The bench's error tree: one base class, one shallow level below it.

The plant emulator's ``PlantError`` (``plant_emulator/errors.py``) is one more branch under ``BenchError``.

Library code raises these; only the CLI turns them into exit codes (2 for invalid input).
"""

from __future__ import annotations


class BenchError(Exception):
    """Base of every error the bench raises on purpose."""


class ConfigError(BenchError):
    """A parameter, option or profile value is invalid.

    The message names where the value came from (file, field) and why it was refused.
    """

    def __init__(self, reason: str, *, source: str | None = None, field: str | None = None) -> None:
        self.reason = reason
        self.source = source
        self.field = field
        where = ": ".join(p for p in (source, field) if p)
        super().__init__(f"{where}: {reason}" if where else reason)


class ProtocolError(BenchError):
    """A frame cannot be encoded or decoded (names the frame and the reason)."""


class TransportError(BenchError):
    """The CAN bus cannot be opened or used."""


class RecordingError(BenchError):
    """An MCAP recording cannot be written, read or recovered."""


class RunError(BenchError):
    """A bench run failed: a child died, a node did not answer, a run was interrupted."""
