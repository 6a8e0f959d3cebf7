"""The recorded-frame record shared by the writer and the reader, and its ``/can/raw`` JSON form.

A ``/can/raw`` message is ``{"id": <11-bit id>, "dlc": <payload length>, "data": <payload>}``, the
payload as base64, the way Foxglove's own schemas carry bytes (``{"type": "string", "contentEncoding":
"base64"}``, e.g. ``foxglove.CompressedImage.data``). Recordings made before that carried the payload
as hex; the channel's schema tells which (:func:`raw_decoder`), so both read back alike.
"""

from __future__ import annotations

import binascii
import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True, slots=True)
class RawFrame:
    """One recorded bus frame (log time in integer nanoseconds)."""

    log_time_ns: int
    arbitration_id: int
    data: bytes


#: The JSON schema of ``/can/raw`` (payload base64, as Foxglove's schemas carry bytes).
RAW_SCHEMA = {
    "title": "CanFrame",
    "type": "object",
    "properties": {
        "id": {"type": "integer", "description": "11-bit arbitration id"},
        "dlc": {"type": "integer", "description": "payload length [bytes]"},
        "data": {"type": "string", "contentEncoding": "base64", "description": "payload"},
    },
    "required": ["id", "dlc", "data"],
}


def raw_message(arbitration_id: int, data: bytes) -> bytes:
    """The ``/can/raw`` JSON message of one frame (formatted directly: it is written for every frame)."""
    return b'{"id":%d,"dlc":%d,"data":"%s"}' % (arbitration_id, len(data),
                                                 binascii.b2a_base64(data, newline=False))


def raw_message_hex(arbitration_id: int, data: bytes) -> bytes:
    """The ``/can/raw`` message in the form recordings had before base64 (payload as hex)."""
    return b'{"id":%d,"dlc":%d,"data":"%s"}' % (arbitration_id, len(data), data.hex().encode())


def _is_hex_schema(schema_data: bytes | None) -> bool:
    """True when a ``/can/raw`` channel's schema is the old one (no ``contentEncoding``: hex)."""
    if not schema_data:
        return False
    try:
        prop = json.loads(schema_data)["properties"]["data"]
    except (ValueError, KeyError, TypeError):
        return False
    return isinstance(prop, dict) and prop.get("contentEncoding") != "base64"


def raw_decoder(schema_data: bytes | None) -> Callable[[int, bytes], RawFrame]:
    """The reader of the ``/can/raw`` messages of a channel with schema ``schema_data``: (log time,
    message bytes) -> :class:`RawFrame`. Raises ValueError/KeyError on a malformed message."""
    if _is_hex_schema(schema_data):
        def old(log_time_ns: int, message: bytes) -> RawFrame:
            obj = json.loads(message)
            return RawFrame(log_time_ns, int(obj["id"]), bytes.fromhex(obj["data"]))
        return old

    def new(log_time_ns: int, message: bytes) -> RawFrame:
        obj = json.loads(message)
        return RawFrame(log_time_ns, int(obj["id"]), binascii.a2b_base64(obj["data"], strict_mode=True))
    return new


def raw_encoder(schema_data: bytes | None) -> Callable[[int, bytes], bytes]:
    """The writer of ``/can/raw`` messages matching a channel's schema (old recordings: hex)."""
    return raw_message_hex if _is_hex_schema(schema_data) else raw_message


def schema_bytes(schema: Any) -> bytes | None:
    """The data of an mcap Schema record (None for a channel without one)."""
    return None if schema is None else bytes(schema.data)
