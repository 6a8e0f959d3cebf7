"""The plant emulator's error tree: one base class, one shallow level below it."""

from __future__ import annotations


class PlantError(Exception):
    """Base of every error the plant emulator raises on purpose."""


class ModelError(PlantError):
    """Invalid model, encoder or disturbance parameters (names the field and the reason)."""
