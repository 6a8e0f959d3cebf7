"""Options and error handling shared by the ``bench``, ``motor-driver`` and ``plant-emulator`` CLIs.

Library code raises :class:`bench.errors.BenchError` (the plant emulator's ``PlantError`` is a branch of
that one tree); only here do they become messages on stderr and exit codes:

- 0: the run passed every limit; 1: a limit failed; 2: invalid input (profile, option, DBC, file);
- 3: the run could not complete (a child died, a node did not answer, interrupted, bus failure);
- 4: the run is INVALID: the rig broke its real-time contract (profile ``realtime:``), no verdict.
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from typing import Annotated, Any, TypeVar

import typer

from bench.errors import BenchError, RunError, TransportError

EXIT_PASS, EXIT_FAIL, EXIT_INVALID, EXIT_ABORTED, EXIT_RUN_INVALID = 0, 1, 2, 3, 4

F = TypeVar("F", bound=Callable[..., Any])

InterfaceOpt = Annotated[str | None, typer.Option("--interface", "-i", help="python-can interface (default: host-local udp_multicast; e.g. socketcan)")]
ChannelOpt = Annotated[str | None, typer.Option("--channel", "-c", help="channel (e.g. vcan0, can0; host-local: an ff11:: group, default: a fresh one)")]
BitrateOpt = Annotated[int | None, typer.Option("--bitrate", "-b", help="nominal bitrate, bit/s")]
FdOpt = Annotated[bool, typer.Option("--fd", help="CAN FD")]
DataBitrateOpt = Annotated[int | None, typer.Option("--data-bitrate", help="CAN FD data-phase bitrate, bit/s")]
PortOpt = Annotated[int | None, typer.Option("--port", help="host-local bus UDP port (default: one per run)")]


def exit_code_for(exc: BaseException) -> int:
    """The exit code of an error raised by the library."""
    if isinstance(exc, (RunError, TransportError)):
        return EXIT_ABORTED
    return EXIT_INVALID  # ConfigError, ProtocolError, RecordingError, PlantError (plant_emulator.errors), ...


def handle_errors(fn: F) -> F:
    """Turn library errors into one line on stderr and an exit code (never a traceback)."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except BenchError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(exit_code_for(exc)) from None
        except KeyboardInterrupt:
            typer.echo("interrupted", err=True)
            raise typer.Exit(EXIT_ABORTED) from None

    return wrapper  # type: ignore[return-value]


def bus_config_from_options(interface: str | None, channel: str | None, bitrate: int | None, fd: bool,
                            data_bitrate: int | None, port: int | None):
    """Resolve the bus once from the usual options (python-can config and CAN_* env fill the gaps)."""
    from bench.transport import resolve_bus_config

    return resolve_bus_config(interface, channel, bitrate, fd or None, data_bitrate, port)


def echo_err(msg: str) -> None:
    """A line on stderr."""
    typer.echo(msg, err=True)


def is_tty() -> bool:
    """True when stderr is a terminal (progress bars only then)."""
    return sys.stderr.isatty()
