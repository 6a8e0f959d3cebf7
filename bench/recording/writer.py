"""MCAP writer for bench runs.

One run is one MCAP file (integer nanosecond log times):

- ``/can/raw``: every frame seen on the bus, in arrival order (``{"id", "data", "dlc"}``, data as
  base64, see :mod:`bench.recording.frame`); in capture mode (bus runs) only the control-plane frames,
  and ``/can/capture`` holds every frame in arrival order (compact binary batches, a custom message
  encoding Foxglove lists but cannot decode: ``/loop/tick`` is their plottable view, see
  :mod:`bench.recording.loop_topics`);
- ``/can/<MessageName>``: the decoded signals of each frame (JSON, one JSON schema per message, so
  Foxglove can plot them), with ``node_id``;
- ``/bench/events``: run and fault events (``{"kind", ...}``);
- ``/metrics``: the run's metrics, written once at the end;
- metadata records ``run``, ``profile``, ``versions``; attachments ``profile.yaml`` and the DBC text.

The writer never drops a frame it cannot decode: the raw frame is kept and a ``decode_error`` event
says why. Chunks are small (``chunk_size``) so a killed writer loses little; ``bench recover`` rebuilds
the index of a cut-off file.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import IO, Any, Protocol

from mcap.writer import CompressionType, Writer

from bench.errors import ProtocolError, RecordingError
from bench.recording.frame import RAW_SCHEMA, RawFrame, raw_message

RAW_TOPIC = "/can/raw"
CAPTURE_TOPIC = "/can/capture"
CAPTURE_ENCODING = "sea_bench.capture.v1"  # frames: <q log_time_ns, H id, B dlc, dlc bytes> repeated
#: the /can/capture channel's schema record: the payload layout, in words (a custom encoding: no
#: schema language describes it; a schema record rather than none, since Foxglove versions that read
#: an unindexed file refuse the whole file on a channel without schema, not just the topic)
CAPTURE_SCHEMA_NAME = "sea_bench.CaptureBlock"
CAPTURE_SCHEMA_ENCODING = "x-sea-bench-struct"
CAPTURE_SCHEMA = (b"little-endian frames, repeated to the end of the message: int64 log_time_ns, uint16 "
                  b"arbitration_id, uint8 dlc, dlc bytes of payload (Python struct '<qHB' + payload)")
CAPTURE_BATCH = 512
#: the header of one frame in a /can/capture payload (log time ns, id, dlc), followed by its bytes
CAPTURE_HEAD = struct.Struct("<qHB")
EVENTS_TOPIC = "/bench/events"
METRICS_TOPIC = "/metrics"
DECODED_PREFIX = "/can/"

EVENT_SCHEMA = {
    "title": "BenchEvent",
    "type": "object",
    "properties": {"kind": {"type": "string"}},
    "additionalProperties": True,
}
_METRICS_SCHEMA = {"title": "RunMetrics", "type": "object", "properties": {}, "additionalProperties": True}


def pack_capture(batch: list[RawFrame]) -> bytes:
    """Frames as one /can/capture payload."""
    head = CAPTURE_HEAD.pack
    return b"".join(head(f.log_time_ns, f.arbitration_id, len(f.data)) + f.data for f in batch)


def unpack_capture(blob: bytes) -> list[RawFrame]:
    """The frames of one /can/capture payload (a truncated tail is dropped)."""
    out, i, n, size = [], 0, len(blob), CAPTURE_HEAD.size
    while i + size <= n:
        t, fid, dlc = CAPTURE_HEAD.unpack_from(blob, i)
        i += size
        if i + dlc > n:
            break
        out.append(RawFrame(t, fid, bytes(blob[i:i + dlc])))
        i += dlc
    return out


#: messages a capture-mode recording keeps in /can/capture only (the 5 kHz loop and its companions)
CAPTURE_ONLY_MESSAGES = frozenset({"EncoderFeedback", "MotorCommand", "TorqueSetpoint", "PlantTruth",
                                   "DriverTelemetry"})


def _loop_frame(codec: Any, arbitration_id: int) -> bool:
    identify = getattr(codec, "identify", None)
    if identify is None:
        return True
    try:
        return identify(arbitration_id)[0] in CAPTURE_ONLY_MESSAGES
    except Exception:  # noqa: BLE001 - an unknown id: a control-plane frame (recorded per frame, decode_error)
        return False


def _finite_or_none(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Mapping):
        return {k: _finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_or_none(v) for v in obj]
    return obj


class FrameDecoder(Protocol):
    """What the writer needs from the protocol codec."""

    def decode(self, arbitration_id: int, data: bytes) -> Any:  # returns .name, .node_id, .signals
        ...

    def json_schema(self, name: str) -> dict[str, Any]:
        ...


class RunWriter:
    """Writes one run to an MCAP file; use as a context manager or call :meth:`close`."""

    def __init__(
        self,
        output: str | Path | IO[bytes],
        *,
        codec: FrameDecoder,
        metadata: Mapping[str, Mapping[str, str]] = (),  # type: ignore[assignment]
        attachments: Mapping[str, tuple[str, bytes]] = (),  # type: ignore[assignment]
        chunk_size: int = 64 * 1024,
        capture: bool = False,
    ) -> None:
        self._own_stream = not hasattr(output, "write")
        try:
            self._stream: IO[bytes] = open(output, "wb") if self._own_stream else output  # type: ignore[arg-type]
        except OSError as exc:
            raise RecordingError(f"{output}: cannot open for writing: {exc.strerror}") from exc
        self.path = Path(output) if self._own_stream else None
        self._codec = codec
        self._writer = Writer(self._stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="sea-bench")
        self._raw_ch = self._channel(RAW_TOPIC, RAW_SCHEMA)
        self._event_ch = self._channel(EVENTS_TOPIC, EVENT_SCHEMA)
        self._metrics_ch = self._channel(METRICS_TOPIC, _METRICS_SCHEMA)
        self._decoded: dict[str, int] = {}
        self._seq = 0
        self._last_t = 0
        self.frames_written = 0
        self.kept_events: list[tuple[int, dict[str, Any]]] = []
        #: called as listener(kind, **fields) for every event written (e.g. the live view)
        self.event_listeners: list[Callable[..., None]] = []
        # capture mode (realtime runs): every frame goes to /can/capture, CAPTURE_BATCH frames per
        # compact binary message, as the run goes; only the control plane (heartbeats, DriverControl,
        # ParamSet/ParamAck, ...: tens of frames a second) is also written per frame (/can/raw and
        # decoded topics). The 5 kHz loop frames are never kept in memory nor decoded here: the
        # recorder's memory stays flat and close() takes the same time after a run of any length.
        self._deferred: list[RawFrame] | None = [] if capture else None
        self._capture_only: dict[int, bool] = {}
        self.capture_frames = 0
        #: frames recorded per payload length while ``count_traffic`` is set (the run's bus load)
        self.traffic: dict[int, int] = {}
        self.count_traffic = False
        self._capture_ch = self._capture_channel() if capture else None
        self.decode_errors = 0
        self._closed = False
        for name, data in dict(metadata).items():
            self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})
        for name, (media_type, blob) in dict(attachments).items():
            self._writer.add_attachment(0, 0, name, media_type, blob)

    def _channel(self, topic: str, schema: Mapping[str, Any]) -> int:
        sid = self._writer.register_schema(
            name=str(schema.get("title", topic)), encoding="jsonschema", data=json.dumps(schema).encode()
        )
        return self._writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)

    def _capture_channel(self) -> int:
        sid = self._writer.register_schema(name=CAPTURE_SCHEMA_NAME, encoding=CAPTURE_SCHEMA_ENCODING,
                                           data=CAPTURE_SCHEMA)
        return self._writer.register_channel(topic=CAPTURE_TOPIC, message_encoding=CAPTURE_ENCODING, schema_id=sid)

    @property
    def mcap_writer(self) -> Writer:
        """The underlying mcap writer, for writers of more topics before :meth:`close` (the loop topics,
        :mod:`bench.recording.loop_topics`)."""
        return self._writer

    def _put(self, channel: int, log_time_ns: int, obj: Mapping[str, Any]) -> None:
        self._seq += 1
        self._last_t = max(self._last_t, log_time_ns)
        try:
            text = json.dumps(obj, separators=(",", ":"), allow_nan=False)
        except ValueError:  # NaN/inf are not JSON: write null (Foxglove and every JSON reader accept it)
            text = json.dumps(_finite_or_none(obj), separators=(",", ":"), allow_nan=False)
        self._writer.add_message(channel, log_time_ns, text.encode(), log_time_ns, self._seq)

    def frame(self, log_time_ns: int, arbitration_id: int, data: bytes) -> None:
        """Record one bus frame: raw, and decoded on its message topic when it decodes.

        In capture mode the frame is only kept (and batched to /can/capture); :meth:`close` writes
        the raw and decoded topics.
        """
        self.frames_written += 1
        if log_time_ns > self._last_t:
            self._last_t = log_time_ns
        if self.count_traffic:
            self.traffic[len(data)] = self.traffic.get(len(data), 0) + 1
        deferred = self._deferred
        if deferred is not None:
            rf = RawFrame(log_time_ns, arbitration_id, bytes(data))
            deferred.append(rf)
            if len(deferred) >= CAPTURE_BATCH:
                self.flush_capture()
            only = self._capture_only.get(arbitration_id)
            if only is None:
                only = self._capture_only[arbitration_id] = _loop_frame(self._codec, arbitration_id)
            if not only:
                self._raw_message(log_time_ns, arbitration_id, data)
                self._decoded_frame(log_time_ns, arbitration_id, data)
            return
        self._raw_message(log_time_ns, arbitration_id, data)
        self._decoded_frame(log_time_ns, arbitration_id, data)

    def flush_capture(self) -> None:
        """Write the frames captured since the last flush as one /can/capture message."""
        batch = self._deferred
        if not batch:
            return
        self._deferred = []
        self.capture_frames += len(batch)
        self._seq += 1
        self._writer.add_message(self._capture_ch, batch[0].log_time_ns, pack_capture(batch),
                                 batch[-1].log_time_ns, self._seq)

    def capture_block(self, first_ns: int, last_ns: int, n_frames: int, payload: bytes) -> None:
        """Write ``n_frames`` frames recorded elsewhere (a rig capture's block, already in the
        /can/capture payload format) as one /can/capture message, after what this writer captured."""
        self.flush_capture()
        self.frames_written += n_frames
        self.capture_frames += n_frames
        if last_ns > self._last_t:
            self._last_t = last_ns
        self._seq += 1
        self._writer.add_message(self._capture_ch, first_ns, payload, last_ns, self._seq)

    def control_frame(self, log_time_ns: int, arbitration_id: int, data: bytes) -> None:
        """Record a frame on the raw and decoded topics only (its copy in /can/capture came with a
        :meth:`capture_block`)."""
        self._raw_message(log_time_ns, arbitration_id, data)
        self._decoded_frame(log_time_ns, arbitration_id, data)

    def flush(self) -> None:
        """Put everything recorded so far into the file: captured frames, the open chunk, the stream."""
        self.flush_capture()
        self._writer.flush()  # ends the open chunk (mcap >= 1.2) and flushes the stream
        self._stream.flush()

    def _raw_message(self, log_time_ns: int, arbitration_id: int, data: bytes) -> None:
        self._seq += 1
        self._writer.add_message(self._raw_ch, log_time_ns, raw_message(arbitration_id, data), log_time_ns,
                                 self._seq)

    def _decoded_frame(self, log_time_ns: int, arbitration_id: int, data: bytes) -> None:
        try:
            decoded = self._codec.decode(arbitration_id, bytes(data))
        except ProtocolError as exc:
            self.decode_errors += 1
            self.event(log_time_ns, "decode_error", id=arbitration_id, data=data.hex(), reason=str(exc))
            return
        ch = self._decoded.get(decoded.name)
        if ch is None:
            ch = self._channel(DECODED_PREFIX + decoded.name, self._codec.json_schema(decoded.name))
            self._decoded[decoded.name] = ch
        payload = dict(decoded.signals)
        payload["node_id"] = decoded.node_id
        self._put(ch, log_time_ns, payload)

    def event(self, log_time_ns: int, kind: str, **fields: Any) -> None:
        """Record a run or fault event (``kind`` plus JSON-serialisable fields)."""
        obj = {"kind": kind, **fields}
        self._put(self._event_ch, log_time_ns, obj)
        self.kept_events.append((log_time_ns, obj))
        for listener in self.event_listeners:
            listener(kind, **fields)

    def close(self, metrics: Mapping[str, Any] | None = None) -> None:
        """Write the metrics (if any), the summary and the index; close the file."""
        if self._closed:
            return
        self._closed = True
        try:
            self.flush_capture()
            if metrics is not None:
                self._put(self._metrics_ch, self._last_t, metrics)
            self._writer.finish()
        finally:
            if self._own_stream:
                self._stream.close()

    def __enter__(self) -> RunWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
