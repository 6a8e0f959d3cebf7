"""Add the run's metrics to a finished recording (the recording is finished first, judged after).

The file is copied record by record, as it streams, into a new file with one more ``/metrics``
message, which then replaces the original: at every instant the path holds a finished, valid MCAP.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Collection, Mapping
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, DataEnd, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from bench.errors import RecordingError
from bench.recording.writer import METRICS_TOPIC, _finite_or_none


def add_metrics(path: str | Path, metrics: Mapping[str, Any] | None, *,
                more: Callable[[Writer], Any] | None = None, replace_topics: Collection[str] = ()) -> None:
    """Rewrite ``path`` with ``metrics`` on its ``/metrics`` topic (replacing the file atomically;
    None: no metrics message).

    ``more``: called with the new file's writer after the copy, to write more topics (the loop topics,
    :mod:`bench.recording.loop_topics`); ``replace_topics``: topics not copied (what ``more`` writes
    anew, so that amending twice gives the same file)."""
    src = Path(path)
    tmp = src.with_name(src.name + ".metrics.tmp")
    last_t = 0
    seq = 0
    try:
        with src.open("rb") as fh, tmp.open("wb") as out:
            w = Writer(out, chunk_size=1024 * 1024, compression=CompressionType.ZSTD)
            w.start(profile="", library="sea-bench")
            sid: dict[int, int] = {0: 0}
            cid: dict[int, int] = {}
            metrics_ch = None
            for rec in StreamReader(fh, validate_crcs=False).records:
                if isinstance(rec, DataEnd):  # the summary only repeats schemas and channels: copying them
                    break                     # too would define every channel twice
                if isinstance(rec, Schema):
                    sid[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
                elif isinstance(rec, Channel):
                    if rec.topic in replace_topics:
                        continue
                    cid[rec.id] = w.register_channel(rec.topic, rec.message_encoding, sid.get(rec.schema_id, 0),
                                                     dict(rec.metadata))
                    if rec.topic == METRICS_TOPIC:
                        metrics_ch = cid[rec.id]
                elif isinstance(rec, Message) and rec.channel_id in cid:
                    w.add_message(cid[rec.channel_id], rec.log_time, rec.data, rec.publish_time, rec.sequence)
                    last_t, seq = max(last_t, rec.log_time), max(seq, rec.sequence)
                elif isinstance(rec, Metadata):
                    w.add_metadata(rec.name, dict(rec.metadata))
                elif isinstance(rec, Attachment):
                    w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
            if metrics_ch is None:
                raise RecordingError(f"{src}: no {METRICS_TOPIC} channel; not a bench recording")
            if metrics is not None:
                text = json.dumps(_finite_or_none(dict(metrics)), separators=(",", ":"), allow_nan=False)
                w.add_message(metrics_ch, last_t, text.encode(), last_t, seq + 1)
            if more is not None:
                more(w)
            w.finish()
        os.replace(tmp, src)
    except (McapError, ValueError, OSError, EOFError) as exc:
        tmp.unlink(missing_ok=True)
        raise RecordingError(f"{src}: cannot add the metrics: {exc}") from exc
