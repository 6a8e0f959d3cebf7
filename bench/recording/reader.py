"""Read a bench MCAP recording back: raw frames, events, metadata, attachments, metrics."""

from __future__ import annotations

import json
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import EndOfFile, McapError
from mcap.reader import make_reader
from mcap.records import Channel, DataEnd, Message, Schema
from mcap.stream_reader import StreamReader

from bench.errors import RecordingError
from bench.recording.frame import RawFrame, raw_decoder, schema_bytes
from bench.recording.writer import CAPTURE_TOPIC, EVENTS_TOPIC, METRICS_TOPIC, RAW_TOPIC, unpack_capture


@dataclass(frozen=True)
class Recording:
    """Everything a report needs, read from one MCAP file."""

    path: Path
    frames: list[RawFrame]
    events: list[tuple[int, dict[str, Any]]]
    metadata: dict[str, dict[str, str]]
    attachments: dict[str, bytes]
    metrics: dict[str, Any] | None
    topics: dict[str, int] = field(default_factory=dict)

    @property
    def run(self) -> dict[str, str]:
        """The ``run`` metadata record (mode, transport, versions of the run)."""
        return self.metadata.get("run", {})


class _RawFrames:
    """``/can/raw`` messages as the frames they record, each read in the form its channel's schema
    says (base64; hex in recordings made before base64)."""

    def __init__(self) -> None:
        self._by_schema: dict[int, Any] = {}

    def __call__(self, schema: Any, message: Any) -> RawFrame:
        sid = schema.id if schema is not None else 0
        decode = self._by_schema.get(sid)
        if decode is None:
            decode = self._by_schema[sid] = raw_decoder(schema_bytes(schema))
        return decode(message.log_time, message.data)


def _summary(reader: Any, p: Path) -> Any:
    """The file's summary; a file without one was cut off (RecordingError naming it)."""
    summary = reader.get_summary()
    if summary is None:
        raise RecordingError(f"{p}: recording has no summary (cut off?); try `bench recover {p}`")
    return summary


#: what a recording's messages give: frames, events, the last metrics record, messages per topic
_Messages = tuple[list[RawFrame], list[tuple[int, dict[str, Any]]], dict[str, Any] | None, dict[str, int]]


def read_recording(path: str | Path) -> Recording:
    """Read a recording written by :class:`bench.recording.writer.RunWriter`.

    Raises :class:`RecordingError` naming the file when it is missing, not MCAP, or cut off (then
    ``bench recover`` can rebuild it).
    """
    return _read(path, streamed=False)


class StreamedFrames:
    """The frames of a recording, read from the file each time they are iterated (a recording of any
    length judged without holding its frames in memory): chunk by chunk in file order, which is the
    order they were recorded in. The file may still be open for writing (flushed, not finished): the
    frames up to its last complete record are read."""

    def __init__(self, path: Path, topic: str) -> None:
        self.path, self.topic = path, topic

    def __iter__(self) -> Iterator[RawFrame]:
        raw = _RawFrames()
        capture = self.topic == CAPTURE_TOPIC
        for schema, msg in iter_topic_messages(self.path, self.topic):
            if capture:
                yield from unpack_capture(msg.data)
            else:
                yield raw(schema, msg)


def iter_topic_messages(path: Path, topic: str) -> Iterator[tuple[Schema | None, Message]]:
    """The messages of one topic, with their channel's schema, in file order, one chunk in memory at a
    time. (The mcap library's indexed reader, even without log-time order, decodes every chunk of the
    file before it yields the first message: 228 MB for a 40 s offline recording.) A file cut after its
    last complete record (one being written, flushed) ends there; the summary is not read again."""
    schemas: dict[int, Schema] = {}
    wanted: dict[int, Schema | None] = {}
    with path.open("rb") as fh:
        try:
            for rec in StreamReader(fh, validate_crcs=False).records:
                if isinstance(rec, Message):
                    if rec.channel_id in wanted:
                        yield wanted[rec.channel_id], rec
                elif isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    if rec.topic == topic:
                        wanted[rec.id] = schemas.get(rec.schema_id)
                elif isinstance(rec, DataEnd):  # the summary repeats what came before
                    return
        except EndOfFile:
            return


def stream_recording(path: str | Path) -> Recording:
    """Like :func:`read_recording`, but ``frames`` is a :class:`StreamedFrames` read on iteration."""
    return _read(path, streamed=True)


def _read(path: str | Path, *, streamed: bool) -> Recording:
    """Both readers: the file's summary, its messages (``streamed``: the frames are left in the file),
    metadata and attachments; :class:`RecordingError` naming the file if missing, not MCAP or cut off."""
    p = Path(path)
    try:
        with p.open("rb") as stream:
            reader = make_reader(stream)
            summary = _summary(reader, p)
            if streamed:
                frames, events, metrics, topics = _streamed_messages(reader, summary, p)
            else:
                frames, events, metrics, topics = _read_messages(reader, None)
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            attachments = {a.name: bytes(a.data) for a in reader.iter_attachments()}
    except FileNotFoundError as exc:
        raise RecordingError(f"{p}: no such recording") from exc
    except (McapError, ValueError, KeyError, OSError, EOFError, struct.error) as exc:
        raise RecordingError(f"{p}: not a readable bench recording: {exc}") from exc
    return Recording(p, frames, events, metadata, attachments, metrics, topics)


def _read_messages(reader: Any, topics: list[str] | None) -> _Messages:
    """One pass over the messages of ``topics`` (None: all): the frames (a capture-mode, realtime run's
    /can/capture blocks when there are any: every frame, in arrival order), events, metrics, counts."""
    frames: list[RawFrame] = []
    captured: list[RawFrame] = []
    events: list[tuple[int, dict[str, Any]]] = []
    metrics: dict[str, Any] | None = None
    counts: dict[str, int] = {}
    raw = _RawFrames()
    for schema, channel, message in reader.iter_messages(topics=topics, log_time_order=False):
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        if channel.topic == RAW_TOPIC:
            frames.append(raw(schema, message))
        elif channel.topic == CAPTURE_TOPIC:
            captured.extend(unpack_capture(message.data))
        elif channel.topic == EVENTS_TOPIC:
            events.append((message.log_time, json.loads(message.data)))
        elif channel.topic == METRICS_TOPIC:
            metrics = json.loads(message.data)
    return captured or frames, events, metrics, counts


def _streamed_messages(reader: Any, summary: Any, p: Path) -> _Messages:
    """Events and metrics read now, the frames (of /can/capture if the run has any, else /can/raw) on
    iteration; the counts per topic from the summary's statistics."""
    counts = summary.statistics.channel_message_counts if summary.statistics else {}
    topics = {summary.channels[cid].topic: n for cid, n in counts.items() if cid in summary.channels}
    _frames, events, metrics, _counts = _read_messages(reader, [EVENTS_TOPIC, METRICS_TOPIC])
    frames = StreamedFrames(p, CAPTURE_TOPIC if topics.get(CAPTURE_TOPIC) else RAW_TOPIC)
    return frames, events, metrics, topics  # type: ignore[return-value]
