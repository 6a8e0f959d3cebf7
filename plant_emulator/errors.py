"""The plant emulator's errors: one branch of the bench's single error tree.

``PlantError`` derives from :class:`bench.errors.BenchError` (a leaf module with no imports of its own),
so the CLIs map one tree to exit codes and never need this module.
"""

from __future__ import annotations

from bench.errors import BenchError


class PlantError(BenchError):
    """Base of every error the plant emulator raises on purpose."""


class ModelError(PlantError):
    """Invalid model, encoder or disturbance parameters (names the field and the reason)."""
