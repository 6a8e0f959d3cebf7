"""Check a recording the way ``mcap doctor`` does, and that Foxglove can plot its topics.

:func:`mcap_problems` reads the file with the mcap library's reader with every CRC check on (chunk
CRCs, the data section CRC in DataEnd) plus the summary CRC in the footer, then checks what
``mcap doctor`` checks of the structure: a DataEnd and a Footer; no schema id 0; schemas and channels
defined before use, redefined only identically, and repeated in the summary for indexed chunks; each
chunk's start/end times those of its messages; each chunk index pointing at a chunk of that length,
compression, sizes and times; the statistics (message count, start and end time, per channel).

:func:`foxglove_problems` checks every channel against what Foxglove's MCAP loader decodes
(``@foxglove/mcap-support`` ``parseChannel`` / ``parseJsonSchema``): message encoding ``json`` with a
``jsonschema`` schema whose root is an object with ``properties``, every field a boolean, number,
integer, string (plain or ``contentEncoding: base64``), object or array of those; and every message
JSON that parses. Channels listed in ``opaque`` (the binary ``/can/capture``) are only required to
have a schema record with a non-empty encoding (Foxglove reports their topic as unsupported and plots
the rest).
"""

from __future__ import annotations

import io
import json
import struct
import zlib
from collections.abc import Collection
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, ChunkIndex, DataEnd, Footer, Message, Schema, Statistics
from mcap.stream_reader import StreamReader, breakup_chunk

_FOOTER_TAIL = 8 + 4  # the footer's summary_crc (4 bytes), then the closing magic (8 bytes)
_SCALARS = ("boolean", "number", "integer")


def mcap_problems(path: str | Path) -> list[str]:
    """What is wrong with the MCAP file ``path`` (empty: nothing), ``mcap doctor``-style."""
    blob = Path(path).read_bytes()
    try:
        for _rec in StreamReader(io.BytesIO(blob), validate_crcs=True).records:
            pass
    except (McapError, ValueError, EOFError, struct.error) as exc:
        return [f"{path}: {type(exc).__name__}: {exc}"]
    return [f"{path}: {p}" for p in _Structure(blob).check()]


class _Structure:
    """One pass over the top-level records of a file that read without CRC errors."""

    def __init__(self, blob: bytes) -> None:
        self.blob = blob
        self.problems: list[str] = []
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.summary_schemas: set[int] = set()
        self.summary_channels: set[int] = set()
        self.chunks: dict[int, tuple[Chunk, set[int]]] = {}
        self.indexes: list[ChunkIndex] = []
        self.stats: Statistics | None = None
        self.counts: dict[int, int] = {}
        self.times: list[int] = []
        self.in_summary = self.saw_end = False
        self.footer: Footer | None = None

    def check(self) -> list[str]:
        stream = StreamReader(io.BytesIO(self.blob), emit_chunks=True)
        offset = 8  # after the opening magic
        for rec in stream.records:
            length = struct.unpack_from("<Q", self.blob, offset + 1)[0]
            self._record(rec, offset)
            offset += 9 + length
        if not self.saw_end:
            self.problems.append("no DataEnd record")
        if self.footer is None:
            self.problems.append("no Footer record")
        else:
            self._summary_crc()
        self._chunk_indexes()
        self._statistics()
        return self.problems

    def _record(self, rec: Any, offset: int) -> None:
        if isinstance(rec, Schema):
            self._schema(rec)
        elif isinstance(rec, Channel):
            self._channel(rec)
        elif isinstance(rec, Chunk):
            self._chunk(rec, offset)
        elif isinstance(rec, Message):
            self._message(rec)
        elif isinstance(rec, ChunkIndex):
            self.indexes.append(rec)
        elif isinstance(rec, Statistics):
            if self.stats is not None:
                self.problems.append("more than one Statistics record")
            self.stats = rec
        elif isinstance(rec, DataEnd):
            self.saw_end = self.in_summary = True
        elif isinstance(rec, Footer):
            self.footer = rec

    def _schema(self, s: Schema) -> None:
        if s.id == 0:
            self.problems.append("a Schema record with the reserved id 0")
        if not s.encoding and s.data:
            self.problems.append(f"schema {s.id} has no encoding but data")
        old = self.schemas.get(s.id)
        if old is not None and (old.name, old.encoding, old.data) != (s.name, s.encoding, s.data):
            self.problems.append(f"two different schema records with id {s.id}")
        if self.in_summary:
            if old is None:
                self.problems.append(f"schema {s.id} in the summary is not in the data section")
            self.summary_schemas.add(s.id)
        else:
            self.schemas.setdefault(s.id, s)

    def _channel(self, c: Channel) -> None:
        old = self.channels.get(c.id)
        if old is not None and (old.topic, old.message_encoding, old.schema_id, old.metadata) != (
                c.topic, c.message_encoding, c.schema_id, c.metadata):
            self.problems.append(f"two different channel records with id {c.id}")
        if c.schema_id != 0 and c.schema_id not in self.schemas:
            self.problems.append(f"channel {c.id} ({c.topic}) refers to schema {c.schema_id}, not defined before it")
        if self.in_summary:
            if old is None:
                self.problems.append(f"channel {c.id} in the summary is not in the data section")
            self.summary_channels.add(c.id)
        else:
            self.channels.setdefault(c.id, c)

    def _message(self, m: Message) -> None:
        if m.channel_id not in self.channels:
            self.problems.append(f"a message on channel {m.channel_id} before its channel record")
        self.counts[m.channel_id] = self.counts.get(m.channel_id, 0) + 1
        self.times.append(m.log_time)

    def _chunk(self, chunk: Chunk, offset: int) -> None:
        used: set[int] = set()
        times = []
        for rec in breakup_chunk(chunk):
            if isinstance(rec, (Schema, Channel)):
                self._record(rec, offset)
            elif isinstance(rec, Message):
                self._message(rec)
                used.add(rec.channel_id)
                times.append(rec.log_time)
            else:
                self.problems.append(f"a {type(rec).__name__} record inside the chunk at {offset}")
        if times and (min(times), max(times)) != (chunk.message_start_time, chunk.message_end_time):
            self.problems.append(f"chunk at {offset}: start/end time {chunk.message_start_time}/"
                                 f"{chunk.message_end_time}, its messages {min(times)}/{max(times)}")
        self.chunks[offset] = (chunk, used)

    def _summary_crc(self) -> None:
        f = self.footer
        if f.summary_crc and f.summary_start:
            crc = zlib.crc32(self.blob[f.summary_start:len(self.blob) - _FOOTER_TAIL])
            if crc != f.summary_crc:
                self.problems.append(f"summary CRC {crc:#010x}, the footer says {f.summary_crc:#010x}")

    def _chunk_indexes(self) -> None:
        for ix in self.indexes:
            found = self.chunks.get(ix.chunk_start_offset)
            if found is None:
                self.problems.append(f"a chunk index points at {ix.chunk_start_offset}, where no chunk starts")
                continue
            chunk, used = found
            length = 9 + struct.unpack_from("<Q", self.blob, ix.chunk_start_offset + 1)[0]
            if (ix.chunk_length, ix.message_start_time, ix.message_end_time, ix.compression,
                    ix.compressed_size, ix.uncompressed_size) != (
                    length, chunk.message_start_time, chunk.message_end_time, chunk.compression,
                    len(chunk.data), chunk.uncompressed_size):
                self.problems.append(f"the chunk index of the chunk at {ix.chunk_start_offset} does not match it")
            for cid in used:
                if cid not in self.summary_channels:
                    self.problems.append(f"channel {cid} of an indexed chunk is not repeated in the summary")
                sid = self.channels[cid].schema_id if cid in self.channels else 0
                if sid and sid not in self.summary_schemas:
                    self.problems.append(f"schema {sid} of an indexed chunk is not repeated in the summary")

    def _statistics(self) -> None:
        st = self.stats
        if st is None:
            return
        n = len(self.times)
        if st.message_count != n:
            self.problems.append(f"statistics: {st.message_count} messages, the file has {n}")
        if n and (st.message_start_time, st.message_end_time) != (min(self.times), max(self.times)):
            self.problems.append("statistics: message start/end time are not those of the messages")
        if st.channel_message_counts and dict(st.channel_message_counts) != self.counts:
            self.problems.append("statistics: per-channel message counts are not those of the file")


def foxglove_problems(path: str | Path, *, opaque: Collection[str] = ()) -> list[str]:
    """What in ``path`` Foxglove could not plot (empty: every topic but ``opaque`` ones)."""
    blob = Path(path).read_bytes()
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    problems: list[str] = []
    bad: set[int] = set()
    for rec in StreamReader(io.BytesIO(blob)).records:
        if isinstance(rec, DataEnd):  # the summary repeats what the data section defined
            break
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel) and rec.id not in channels:
            channels[rec.id] = rec
            why = _channel_problem(rec, schemas.get(rec.schema_id), opaque)
            if why:
                problems.append(f"{path}: {rec.topic}: {why}")
                bad.add(rec.id)
        elif isinstance(rec, Message) and rec.channel_id not in bad and channels[rec.channel_id].topic not in opaque:
            try:
                if not isinstance(json.loads(rec.data), dict):
                    raise ValueError("not a JSON object")
            except ValueError as exc:
                problems.append(f"{path}: {channels[rec.channel_id].topic}: a message is not JSON: {exc}")
                bad.add(rec.channel_id)
    return problems


def _channel_problem(c: Channel, schema: Schema | None, opaque: Collection[str]) -> str | None:
    if c.topic in opaque:
        return None if schema is not None and schema.encoding else "no schema record (or one without encoding)"
    if c.message_encoding != "json":
        return f"message encoding {c.message_encoding!r} (Foxglove decodes json)"
    if schema is None or schema.encoding != "jsonschema":
        return "no jsonschema schema"
    try:
        root = json.loads(schema.data)
    except ValueError as exc:
        return f"the schema is not JSON: {exc}"
    return _object_problem(root, schema.name)


def _object_problem(node: Any, where: str) -> str | None:
    """Foxglove's ``parseJsonSchema``: an object with properties of the types it maps."""
    if not isinstance(node, dict) or node.get("type") != "object" or not isinstance(node.get("properties"), dict):
        return f"{where}: not a JSON schema object with properties"
    for name, field in node["properties"].items():
        why = _field_problem(field, f"{where}.{name}")
        if why:
            return why
    return None


def _field_problem(field: Any, where: str) -> str | None:
    if not isinstance(field, dict):
        return f"{where}: not a schema"
    if isinstance(field.get("oneOf"), list):
        ok = all(isinstance(a, dict) and isinstance(a.get("const"), (int, float)) for a in field["oneOf"])
        return None if ok else f"{where}: oneOf alternatives must be numbers"
    kind = field.get("type")
    if kind in _SCALARS:
        return None
    if kind == "string":
        enc = field.get("contentEncoding")
        return None if enc in (None, "base64") else f"{where}: contentEncoding {enc!r}"
    if kind == "object":
        return _object_problem(field, where)
    if kind == "array":
        items = field.get("items") if isinstance(field.get("items"), dict) else {}
        if items.get("type") == "object":
            return _object_problem(items, where)
        if items.get("type") in (*_SCALARS, "string") and "contentEncoding" not in items:
            return None
        return f"{where}: array items of type {items.get('type')!r}"
    return f"{where}: type {kind!r} (Foxglove maps boolean, number, integer, string, object, array)"
