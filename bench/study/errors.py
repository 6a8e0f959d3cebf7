"""Errors of the robustness / comparison studies, rooted in the bench's one error tree.

:class:`StudyError` is the package's base; the leaves also derive from the bench error the CLI maps
(``ConfigError`` -> exit 2, ``RunError`` -> exit 3), so ``bench.cli_common.handle_errors`` needs no
new case.
"""

from __future__ import annotations

from bench.errors import BenchError, ConfigError, RunError


class StudyError(BenchError):
    """Base of every error of :mod:`bench.study`."""


class StudyConfigError(StudyError, ConfigError):
    """A study option is invalid (``field`` names the option, e.g. ``--vary``); exit 2."""

    def __init__(self, reason: str, *, field: str, source: str | None = None) -> None:
        ConfigError.__init__(self, reason, source=source, field=field)


class ClusterError(StudyError, RunError):
    """The Dask cluster cannot be started or reached, or a chunk failed on it; exit 3."""
