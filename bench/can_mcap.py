"""python-can file-format plugin: ``.mcap`` for ``can.logger``, ``can.player`` and ``can.logconvert``.

Registered through python-can's entry-point groups ``can.io.message_writer`` and
``can.io.message_reader`` (``pyproject.toml``), so once the bench is installed::

    python -m can.logger -i udp_multicast -c GROUP --bus-kwargs port=P hop_limit=0 -f capture.mcap
    python -m can.logger ... -f capture.mcap --dbc=dbc/sea_bench.dbc     # also decoded topics
    python -m can.player -i udp_multicast -c GROUP --bus-kwargs port=P hop_limit=0 run.mcap
    python -m can.logconvert run.mcap run.asc

The writer records every frame on ``/can/raw`` with the bench's own schema (:class:`RunWriter`), and
with a DBC (``--dbc=PATH``, ``--dbc=shipped`` for the bench's, or ``$SEA_BENCH_LOG_DBC``) every frame
the DBC decodes on its ``/can/<Message>`` topic, the DBC attached. The reader gives the raw frames of
any bench recording or capture (a cut-off one: what its ``/can/capture`` batches hold) as
``can.Message`` objects in log-time order. Like :mod:`bench.transport`, this module is a seam to
python-can and imports it; nothing else in the bench does.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Iterator

import can
from can.io.generic import MessageReader, MessageWriter

from bench import __version__
from bench.errors import ProtocolError, RecordingError
from bench.protocol import Codec
from bench.recording.reader import read_recording
from bench.recording.writer import RunWriter

__all__ = ["ENV_DBC", "McapReader", "McapWriter"]

#: Environment variable naming the DBC the ``.mcap`` writer decodes with (``shipped``: the bench's).
ENV_DBC = "SEA_BENCH_LOG_DBC"


class _RawOnly:
    """A decoder that decodes nothing: only ``/can/raw`` is written."""

    def decode(self, arbitration_id: int, data: bytes) -> Any:
        raise ProtocolError("no DBC given")

    def json_schema(self, name: str) -> dict[str, Any]:  # pragma: no cover - never asked: nothing decodes
        raise ProtocolError("no DBC given")


def _codec(dbc: str | None) -> Codec | None:
    if not dbc:
        return None
    return Codec.load(None if dbc == "shipped" else dbc)


class McapWriter(MessageWriter):
    """``can.logger -f x.mcap``: one MCAP file in the bench's recording layout."""

    def __init__(self, file: Any, dbc: str | None = None, **kwargs: Any) -> None:
        codec = _codec(dbc if dbc is not None else os.environ.get(ENV_DBC))
        meta = {"capture": {"tool": "python-can logger", "sea_bench": __version__,
                            "dbc": "" if codec is None else str(codec.path)}}
        attachments = {} if codec is None else {"sea_bench.dbc": ("text/plain", codec.dbc_text.encode())}
        self._writer = RunWriter(file, codec=codec or _RawOnly(), metadata=meta, attachments=attachments)
        self.frames = 0

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return  # the bench's protocol is 11-bit data frames; the others have no place in its schema
        self._writer.frame(int(round(msg.timestamp * 1e9)), msg.arbitration_id, bytes(msg.data))
        self.frames += 1

    def stop(self) -> None:
        self._writer.close()

    def file_size(self) -> int:
        """Bytes written so far (for python-can's rotating loggers)."""
        path = self._writer.path
        return path.stat().st_size if path is not None and path.exists() else 0


class McapReader(MessageReader):
    """``can.player x.mcap`` / ``can.logconvert x.mcap y.asc``: the raw frames of a recording."""

    def __init__(self, file: Any, **kwargs: Any) -> None:
        self.path = Path(file)
        try:
            self._frames = read_recording(self.path).frames
        except RecordingError as exc:
            raise ValueError(str(exc)) from exc  # python-can's tools report a ValueError in one line

    def __iter__(self) -> Iterator[can.Message]:
        for f in sorted(self._frames, key=lambda fr: fr.log_time_ns):
            yield can.Message(timestamp=f.log_time_ns / 1e9, arbitration_id=f.arbitration_id, data=f.data,
                              is_extended_id=False, is_fd=len(f.data) > 8)

    def stop(self) -> None:
        """Nothing to close: the recording was read at construction."""
