"""Read a bench MCAP recording back: raw frames, events, metadata, attachments, metrics."""

from __future__ import annotations

import json
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import EndOfFile, McapError
from mcap.records import Channel, Message
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader

from bench.errors import RecordingError
from bench.recording.frame import RawFrame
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


def _raw_frame(message: Any) -> RawFrame:
    """One ``/can/raw`` message as the frame it records."""
    obj = json.loads(message.data)
    return RawFrame(message.log_time, int(obj["id"]), bytes.fromhex(obj["data"]))


def _summary(reader: Any, p: Path) -> Any:
    """The file's summary; a file without one was cut off (RecordingError naming it)."""
    summary = reader.get_summary()
    if summary is None:
        raise RecordingError(f"{p}: recording has no summary (cut off?); try `bench recover {p}`")
    return summary


def read_recording(path: str | Path) -> Recording:
    """Read a recording written by :class:`bench.recording.writer.RunWriter`.

    Raises :class:`RecordingError` naming the file when it is missing, not MCAP, or cut off (then
    ``bench recover`` can rebuild it).
    """
    p = Path(path)
    try:
        with p.open("rb") as stream:
            reader = make_reader(stream)
            _summary(reader, p)
            frames: list[RawFrame] = []
            events: list[tuple[int, dict[str, Any]]] = []
            metrics: dict[str, Any] | None = None
            topics: dict[str, int] = {}
            captured: list[RawFrame] = []
            for _schema, channel, message in reader.iter_messages(log_time_order=False):
                topics[channel.topic] = topics.get(channel.topic, 0) + 1
                if channel.topic == RAW_TOPIC:
                    frames.append(_raw_frame(message))
                elif channel.topic == CAPTURE_TOPIC:
                    captured.extend(unpack_capture(message.data))
                elif channel.topic == EVENTS_TOPIC:
                    events.append((message.log_time, json.loads(message.data)))
                elif channel.topic == METRICS_TOPIC:
                    metrics = json.loads(message.data)
            if captured:  # a capture-mode (realtime) run: every frame, in arrival order
                frames = captured
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            attachments = {a.name: bytes(a.data) for a in reader.iter_attachments()}
    except FileNotFoundError as exc:
        raise RecordingError(f"{p}: no such recording") from exc
    except (McapError, ValueError, KeyError, OSError, EOFError, struct.error) as exc:
        raise RecordingError(f"{p}: not a readable bench recording: {exc}") from exc
    return Recording(p, frames, events, metadata, attachments, metrics, topics)


class StreamedFrames:
    """The frames of a recording, read from the file each time they are iterated (a recording of any
    length judged without holding its frames in memory): chunk by chunk in file order, which is the
    order they were recorded in. The file may still be open for writing (flushed, not finished): the
    frames up to its last complete record are read."""

    def __init__(self, path: Path, topic: str) -> None:
        self.path, self.topic = path, topic

    def __iter__(self) -> Iterator[RawFrame]:
        for msg in iter_topic_messages(self.path, self.topic):
            if self.topic == CAPTURE_TOPIC:
                yield from unpack_capture(msg.data)
            else:
                yield _raw_frame(msg)


def iter_topic_messages(path: Path, topic: str) -> Iterator[Any]:
    """The messages of one topic in file order, one chunk in memory at a time.

    (The mcap library's indexed reader, even without log-time order, queues every message of the file
    before it yields the first: 228 MB for a 40 s offline recording.) A file cut after its last
    complete record (one being written, flushed) ends there."""
    channels: set[int] = set()
    with path.open("rb") as fh:
        try:
            for record in StreamReader(fh, skip_magic=False).records:
                if isinstance(record, Channel) and record.topic == topic:
                    channels.add(record.id)
                elif isinstance(record, Message) and record.channel_id in channels:
                    yield record
        except EndOfFile:
            return


def stream_recording(path: str | Path) -> Recording:
    """Like :func:`read_recording`, but ``frames`` is a :class:`StreamedFrames` read on iteration."""
    p = Path(path)
    try:
        with p.open("rb") as stream:
            reader = make_reader(stream)
            summary = _summary(reader, p)
            counts = summary.statistics.channel_message_counts if summary.statistics else {}
            topics = {summary.channels[cid].topic: n for cid, n in counts.items() if cid in summary.channels}
            events: list[tuple[int, dict[str, Any]]] = []
            metrics: dict[str, Any] | None = None
            for _schema, channel, message in reader.iter_messages(topics=[EVENTS_TOPIC, METRICS_TOPIC],
                                                                  log_time_order=False):
                if channel.topic == EVENTS_TOPIC:
                    events.append((message.log_time, json.loads(message.data)))
                else:
                    metrics = json.loads(message.data)
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            attachments = {a.name: bytes(a.data) for a in reader.iter_attachments()}
    except FileNotFoundError as exc:
        raise RecordingError(f"{p}: no such recording") from exc
    except (McapError, ValueError, KeyError, OSError, EOFError, struct.error) as exc:
        raise RecordingError(f"{p}: not a readable bench recording: {exc}") from exc
    topic = CAPTURE_TOPIC if topics.get(CAPTURE_TOPIC) else RAW_TOPIC
    return Recording(p, StreamedFrames(p, topic), events, metadata, attachments, metrics, topics)  # type: ignore[arg-type]
