"""Progress on long work, for the CLI only: a Rich bar (elapsed, ETA, what is running) on stderr.

Shown only when stderr is a terminal and the command prints no JSON (and not with ``--quiet``):
piped output and CI logs stay clean. Library code reports progress through plain callbacks
(``progress(fraction)`` or ``progress(message)``); this module turns them into the bar.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager

from bench.cli_common import is_tty

__all__ = ["progress_bar"]


@contextmanager
def progress_bar(label: str, *, enabled: bool, total: float | None = 1.0) -> Iterator[Callable[..., None]]:
    """A callback ``update(done, text=None)``: ``done`` in units of ``total`` (a fraction by default; None:
    a spinner with elapsed time). Yields a no-op when the bar is off (not a TTY, JSON, quiet)."""
    if not (enabled and is_tty()):
        yield lambda *_a, **_k: None
        return
    from rich.console import Console
    from rich.progress import (BarColumn, Progress, SpinnerColumn, TaskProgressColumn, TextColumn,
                               TimeElapsedColumn, TimeRemainingColumn)

    columns = [SpinnerColumn(), TextColumn("{task.description}"), BarColumn(), TaskProgressColumn(),
               TimeElapsedColumn(), TextColumn("eta"), TimeRemainingColumn()]
    with Progress(*columns, console=Console(stderr=True), transient=False) as prog:
        task = prog.add_task(label, total=total)

        def update(done: float, text: str | None = None) -> None:
            prog.update(task, completed=done, description=f"{label} {text}" if text else label)

        yield update
        if total is not None:
            prog.update(task, completed=total)
