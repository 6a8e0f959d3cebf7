"""``bench recover``: turn a cut-off recording (the bench was killed) into a valid, indexed MCAP.

A killed writer leaves the header, schemas, channels, metadata, attachments and every chunk it had
flushed (the writer flushes a chunk every 64 kB, well under 100 ms of a 5 kHz run), but no summary,
index or footer. This reads the file record by record up to the first damaged byte and writes
everything it could read to a new, finished file, with a ``recovered`` event saying how much. In a
realtime run the rig records the streaming window (bench/runner/rigstream.py): its capture, left
behind when the bench was killed (:func:`bench.recording.rigcapture.rig_capture_path`), is added after
the bench's frames, then removed.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, DataEnd, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from bench.errors import RecordingError
from bench.recording.frame import raw_encoder, schema_bytes
from bench.recording.writer import CAPTURE_TOPIC, EVENTS_TOPIC, RAW_TOPIC


@dataclass(frozen=True)
class RecoveryResult:
    """What a recovery kept."""

    output: Path
    messages: int
    channels: int
    truncated: bool
    reason: str


def _add_rig_capture(w: Writer, src: Path, channels: dict[int, Channel], cid: dict[int, int],
                     messages: list[Message], schemas: dict[int, Schema]) -> int:
    """A realtime run's frames recorded by the rig (``<src>.rig``, see bench.recording.rigcapture) after
    the last frame the bench itself recorded: added as /can/capture and /can/raw messages. Returns how
    many frames were added."""
    from bench.recording.rigcapture import control_path, iter_blocks, iter_control, rig_capture_path

    rig = rig_capture_path(src)
    by_topic = {c.topic: cid[old] for old, c in channels.items()}
    cap_ch, raw_ch = by_topic.get(CAPTURE_TOPIC), by_topic.get(RAW_TOPIC)
    if not rig.exists() or cap_ch is None:
        return 0
    frame_ids = {old for old, c in channels.items() if c.topic in (CAPTURE_TOPIC, RAW_TOPIC)}
    raw_schema = next((schemas.get(c.schema_id) for c in channels.values() if c.topic == RAW_TOPIC), None)
    raw_message = raw_encoder(schema_bytes(raw_schema))  # the form of the file's own /can/raw
    after = max((m.publish_time if m.channel_id in frame_ids else 0 for m in messages), default=0) + 1
    n = 0
    try:
        for k, first, last, payload in iter_blocks(rig, after_ns=after):
            w.add_message(cap_ch, first, payload, last, 0)
            n += k
        if raw_ch is not None:
            for t, fid, data in iter_control(rig):
                if t >= after:
                    w.add_message(raw_ch, t, raw_message(fid, data), t, 0)
    except (RecordingError, OSError, ValueError):  # what was added before the damage stays
        return n
    for p in (rig, control_path(rig)):  # it is in the recovered file now (and it takes RAM)
        p.unlink(missing_ok=True)
    return n


def recover(src: str | Path, dst: str | Path | None = None) -> RecoveryResult:
    """Rebuild ``src`` into ``dst`` (default: ``<src stem>.recovered.mcap`` beside it)."""
    src = Path(src)
    dst = Path(dst) if dst is not None else src.with_name(src.stem + ".recovered.mcap")
    if dst.resolve() == src.resolve():
        raise RecordingError(f"{dst}: the recovered file must not overwrite the original")
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[Message] = []
    metadata: list[Metadata] = []
    attachments: list[Attachment] = []
    truncated, reason = False, "complete"
    try:
        with src.open("rb") as fh:
            try:
                for rec in StreamReader(fh, validate_crcs=False).records:
                    if isinstance(rec, DataEnd):  # a finished file: the summary only repeats what came
                        break
                    if isinstance(rec, Schema):
                        schemas[rec.id] = rec
                    elif isinstance(rec, Channel):
                        channels[rec.id] = rec
                    elif isinstance(rec, Message):
                        messages.append(rec)
                    elif isinstance(rec, Metadata):
                        metadata.append(rec)
                    elif isinstance(rec, Attachment):
                        attachments.append(rec)
            except (McapError, ValueError, EOFError, OSError, KeyError, struct.error) as exc:  # the cut-off tail
                truncated, reason = True, f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
    except FileNotFoundError as exc:
        raise RecordingError(f"{src}: no such recording") from exc
    if not channels:
        raise RecordingError(f"{src}: nothing recoverable (no MCAP channel records before the damage: {reason})")
    with dst.open("wb") as out:
        w = Writer(out, compression=CompressionType.ZSTD)
        w.start(profile="", library="sea-bench recover")
        sid = {old: w.register_schema(s.name, s.encoding, s.data) for old, s in schemas.items()}
        cid = {old: w.register_channel(c.topic, c.message_encoding, sid.get(c.schema_id, 0), dict(c.metadata))
               for old, c in channels.items()}
        events_ch = next((cid[o] for o, c in channels.items() if c.topic == EVENTS_TOPIC), None)
        last_t = 0
        kept = 0
        for m in messages:
            if m.channel_id in cid:
                w.add_message(cid[m.channel_id], m.log_time, m.data, m.publish_time, m.sequence)
                last_t = max(last_t, m.log_time)
                kept += 1
        rig = _add_rig_capture(w, src, channels, cid, messages, schemas)
        kept += rig
        if events_ch is not None:
            note = {"kind": "recovered", "from": str(src), "messages": kept, "truncated": truncated, "reason": reason,
                    "rig_capture_frames": rig}
            w.add_message(events_ch, last_t, json.dumps(note).encode(), last_t, 0)
        for md in metadata:
            w.add_metadata(md.name, dict(md.metadata))
        for a in attachments:
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        w.finish()
    return RecoveryResult(dst, kept, len(channels), truncated, reason)
