"""The bench's CAN codec: the DBC is loaded once with cantools (strict) and compiled to fast packers.

Pure: SI values and bytes in/out, never imports ``can`` (the transport wraps frames into
``can.Message``). Standard 11-bit IDs only.

Everything comes from ``dbc/sea_bench.dbc``: IDs, layouts, scalings, ranges, value tables, node ids,
protocol version and E2E data ids. Nothing here hard-codes an ID or a scaling.

ID structure: ``arbitration_id = (message_class << 4) | node_id``. The DBC holds the IDs for node
id 1; ``encode(..., node_id=n)`` replaces the low 4 bits, ``decode`` maps any node id back.

Encoding (strict, never clamps; every failure is a ``ProtocolError`` naming message, id, signal and
reason):

* a physical value ``v`` becomes ``raw = round((v - offset) / scale)``: exactly cantools'
  conversion (Python ``round``: nearest step, ties to even), so the bytes equal cantools' encode;
* ``v`` must lie in the DBC ``[minimum, maximum]``, with cantools' tolerance of ``1e-6 * scale``
  for float noise (``32.767`` passes for TauM, ``32.768`` does not); NaN and infinities always fail;
* scale-1 signals round like any other (``TauDDdot = 78956.8`` -> 78957); they decode to ints;
* value-table signals also take the label (``"ENABLE"``); decode returns the raw int;
* float32 signals (``SIG_VALTYPE_ 1``) take any finite value within the float32 range; it is
  rounded to the nearest float32 (``struct`` ``'<f'``, the same as cantools/bitstruct);
* every signal of the message must be given, no unknown ones; for E2E protected messages pass
  ``counter=`` (and ``session=`` for session-bound messages) and the codec fills AliveCounter and CRC
  (or pass AliveCounter in ``signals`` and the codec computes the CRC; pass CRC too to forge a frame
  verbatim, e.g. for fault injection). For streams with 12 freshness bits ``counter`` is the sender's
  frame count (any int >= 0: its low 4 bits go on the wire, bits 4..11 into the CRC); otherwise 0..15.

Decoding: wrong length, an unknown or non-11-bit ID, or a raw value outside the DBC range (e.g. a
command missing from the value table) raise ``ProtocolError``. Decoding does not check the CRC; call
``check_e2e`` or use an ``E2EReceiver``.

The DBC's layout (ID structure, :class:`MessageSpec`, :class:`SignalSpec`) and the compiler of the fast
path live in :mod:`bench.protocol.layout`. Fast path: each message is compiled once, from the cantools ``Signal`` definitions (start bit,
length, signedness, scale, offset, float), into generated Python that packs/unpacks a 64-bit int
with shifts; the tests check it equals cantools' ``Message.encode``/``decode`` byte for byte on random
values. ``reference_encode``/``reference_decode`` expose cantools' own path for comparison.
"""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, NamedTuple

import cantools

from bench.errors import ProtocolError
from bench.resources import shipped_dir
from bench.protocol.e2e import E2EReceiver, e2e_context, e2e_crc
from bench.protocol.layout import (
    COUNTER_SIGNAL,
    CRC_SIGNAL,
    FLOAT32_MAX,
    MAX_STD_ID,
    NODE_BITS,
    NODE_MASK,
    BadValue,
    MessageSpec,
    SignalSpec,
    compile_message,
    signal_spec,
    split_id,
)

__all__ = ["Codec", "Decoded", "MessageSpec", "SignalSpec", "default_dbc_path"]

_DBC_NAME = "sea_bench.dbc"
_ENV_DBC = "SEA_BENCH_DBC"


class Decoded(NamedTuple):
    """A decoded frame: message name, node id (low 4 bits of the ID) and raw-to-SI signal values."""

    name: str
    node_id: int
    signals: dict[str, Any]


def _new_decoded(name: str, node_id: int, signals: dict[str, Any], _new=tuple.__new__) -> Decoded:
    return _new(Decoded, (name, node_id, signals))  # NamedTuple.__new__ without its Python overhead


def default_dbc_path() -> Path:
    """Where the DBC is: ``$SEA_BENCH_DBC``, else the shipped one (the installed package's copy, or
    ``<repo>/dbc/sea_bench.dbc`` in a checkout: :func:`bench.resources.shipped_dir`), else
    ``./dbc/sea_bench.dbc`` or the same under any parent of the cwd."""
    env = os.environ.get(_ENV_DBC)
    if env:
        return Path(env)
    candidates = [shipped_dir("dbc") / _DBC_NAME]
    cwd = Path.cwd().resolve()
    candidates += [p / "dbc" / _DBC_NAME for p in (cwd, *cwd.parents)]
    for c in candidates:
        if c.is_file():
            return c
    raise ProtocolError(
        f"protocol DBC {_DBC_NAME} not found: set ${_ENV_DBC} or pass a path; looked in "
        + ", ".join(str(c.parent) for c in candidates[:4]) + ", ..."
    )


class Codec:
    """The protocol codec. Build it with ``Codec.load(path=None)`` (cached per path)."""

    def __init__(self, db: Any, path: Path, dbc_text: str | None = None) -> None:
        self.path = path
        self.db = db
        self.dbc_text = path.read_text(encoding="utf-8") if dbc_text is None else dbc_text
        attrs = db.dbc.attributes if db.dbc is not None else {}
        if "ProtocolVersion" not in attrs:
            raise ProtocolError(f"{path}: DBC has no ProtocolVersion attribute")
        self.protocol_version: int = int(attrs["ProtocolVersion"].value)
        self.node_ids: dict[str, int] = {}
        for node in db.nodes:
            na = node.dbc.attributes if node.dbc is not None else {}
            if "NodeId" not in na:
                raise ProtocolError(f"{path}: node {node.name} has no NodeId attribute")
            self.node_ids[node.name] = int(na["NodeId"].value)
        self.messages: dict[str, MessageSpec] = {}
        self._by_class: dict[int, MessageSpec] = {}
        self._fast: dict[str, tuple[Callable, Callable, int]] = {}
        for m in db.messages:
            spec = self._message_spec(m)
            if spec.message_class in self._by_class:
                other = self._by_class[spec.message_class].name
                raise ProtocolError(f"{path}: {m.name} and {other} share message class "
                                    f"{spec.message_class:#x}")
            self.messages[spec.name] = spec
            self._by_class[spec.message_class] = spec
            self._fast[spec.name] = compile_message(spec)
        self._cantools = {m.name: m for m in db.messages}
        self._dec_by_class = {k: (v, self._fast[v.name][1]) for k, v in self._by_class.items()}

    # ------------------------------------------------------------------ loading
    @classmethod
    def load(cls, path: str | os.PathLike[str] | None = None) -> Codec:
        """Load (once per resolved path) and compile the DBC; ``None`` finds the repo's DBC."""
        p = default_dbc_path() if path is None else Path(path)
        try:
            p = p.resolve(strict=True)
        except OSError as exc:
            raise ProtocolError(f"protocol DBC {p} not found: {exc}") from exc
        return cls._load_cached(p)

    @classmethod
    @functools.lru_cache(maxsize=8)
    def _load_cached(cls, path: Path) -> Codec:
        try:
            db = cantools.database.load_file(str(path), database_format="dbc", strict=True)
        except Exception as exc:  # cantools raises many types on a bad file
            raise ProtocolError(f"protocol DBC {path} cannot be loaded: {exc}") from exc
        return cls(db, path)

    @classmethod
    def from_string(cls, text: str, source: str = "<dbc text>") -> Codec:
        """Compile a DBC given as text (e.g. the copy attached to a recording)."""
        try:
            db = cantools.database.load_string(text, database_format="dbc", strict=True)
        except Exception as exc:  # cantools raises many types on bad text
            raise ProtocolError(f"protocol DBC {source} cannot be loaded: {exc}") from exc
        return cls(db, Path(source), dbc_text=text)

    def json_schema(self, name: str) -> dict[str, Any]:
        """JSON schema of the decoded signals of ``name`` (for Foxglove), units and comments included."""
        spec = self.spec(name)
        props: dict[str, Any] = {"node_id": {"type": "integer", "description": "low 4 bits of the CAN ID"}}
        for sg in spec.signals:
            desc = " ".join(x for x in (sg.comment or "", f"[{sg.unit}]" if sg.unit else "") if x)
            props[sg.name] = {"type": "integer" if sg.is_integer else "number", "description": desc}
        return {"title": name, "description": spec.comment or name, "type": "object", "properties": props}

    def _message_spec(self, m: Any) -> MessageSpec:
        where = f"{self.path}: {m.name} ({m.frame_id:#05x})"
        if m.is_extended_frame or m.frame_id > MAX_STD_ID:
            raise ProtocolError(f"{where}: not a standard 11-bit ID")
        if m.length != 8:
            raise ProtocolError(f"{where}: length {m.length}, every frame must be 8 bytes")
        if m.frame_id & NODE_MASK != 1:
            raise ProtocolError(f"{where}: DBC IDs must be given for node id 1")
        signals = tuple(signal_spec(s, m.name) for s in sorted(m.signals, key=lambda s: s.start))
        by_name = {s.name: s for s in signals}
        ma = m.dbc.attributes if m.dbc is not None else {}
        data_id = int(ma["E2EDataId"].value) if "E2EDataId" in ma else None
        session_bound = bool(int(ma["E2ESession"].value)) if "E2ESession" in ma else False
        bits = int(ma["E2EFreshnessBits"].value) if "E2EFreshnessBits" in ma else 4
        if bits not in (4, 12):
            raise ProtocolError(f"{where}: E2EFreshnessBits must be 4 or 12, got {bits}")
        if data_id is None and (session_bound or bits != 4):
            raise ProtocolError(f"{where}: E2ESession / E2EFreshnessBits need an E2EDataId")
        if data_id is not None:
            crc, ctr = by_name.get(CRC_SIGNAL), by_name.get(COUNTER_SIGNAL)
            if (crc is None or (crc.start, crc.length, crc.is_signed) != (0, 8, False)
                    or ctr is None or (ctr.start, ctr.length, ctr.is_signed) != (8, 4, False)):
                raise ProtocolError(f"{where}: E2E protected messages need CRC at 0|8 and "
                                    "AliveCounter at 8|4 (AUTOSAR profile 2)")
        return MessageSpec(
            name=m.name, frame_id=m.frame_id, message_class=m.frame_id >> NODE_BITS,
            length=m.length, senders=tuple(m.senders), comment=m.comment, signals=signals,
            e2e_data_id=data_id, by_name=by_name, e2e_session=session_bound, e2e_extended=bits == 12,
        )

    # ------------------------------------------------------------------ metadata
    def spec(self, name: str) -> MessageSpec:
        try:
            return self.messages[name]
        except KeyError:
            raise ProtocolError(f"unknown message {name!r} (DBC has {', '.join(self.messages)})") from None

    def frame_id(self, name: str, node_id: int | None = None) -> int:
        """Arbitration id of ``name`` for ``node_id`` (default: the DBC's, node id 1)."""
        spec = self.spec(name)
        return spec.frame_id if node_id is None else spec.frame_id_for(self._node(spec, node_id))

    def identify(self, arbitration_id: int) -> tuple[str, int]:
        """``(message name, node id)`` of an arbitration id; ProtocolError if unknown."""
        if not isinstance(arbitration_id, int) or not 0 <= arbitration_id <= MAX_STD_ID:
            raise ProtocolError(f"frame {arbitration_id!r}: not a standard 11-bit arbitration id")
        spec = self._by_class.get(arbitration_id >> NODE_BITS)
        if spec is None:
            raise ProtocolError(f"frame {arbitration_id:#05x}: unknown ID (message class "
                                f"{arbitration_id >> NODE_BITS:#x} is not in the DBC)")
        return spec.name, arbitration_id & NODE_MASK

    def data_id(self, name: str) -> int | None:
        return self.spec(name).e2e_data_id

    @staticmethod
    def split_id(arbitration_id: int) -> tuple[int, int]:
        """``(message class, node id)`` of an 11-bit arbitration id (the DBC's ID structure)."""
        return split_id(arbitration_id)

    def signal_range(self, name: str, signal: str) -> tuple[float, float]:
        """The physical ``(minimum, maximum)`` of a signal, from the DBC."""
        sg = self._signal(self.spec(name), signal)
        if sg.minimum is None or sg.maximum is None:
            raise ProtocolError(f"{name}.{signal}: the DBC gives it no range")
        return float(sg.minimum), float(sg.maximum)

    def field_reader(self, name: str, signal: str) -> Callable[[bytes], int]:
        """A fast reader of one unsigned integer signal's raw value from a payload (e.g. a MotorCommand's
        EchoSeq on the recorder's hot path): the bit layout comes from the DBC, no scaling, no checks."""
        sg = self._signal(self.spec(name), signal)
        if sg.is_signed or sg.is_float or sg.scale != 1 or sg.offset != 0:
            raise ProtocolError(f"{name}.{signal}: field_reader is for unsigned integer signals")
        start, mask = sg.start, (1 << sg.length) - 1
        from_bytes = int.from_bytes
        return lambda data: (from_bytes(data, "little") >> start) & mask

    def symmetric_limit(self, name: str, signal: str) -> float:
        """The largest magnitude a signal carries in both directions (e.g. 32.767 N m for TauD)."""
        lo, hi = self.signal_range(name, signal)
        return min(-lo, hi)

    def choices(self, name: str, signal: str) -> dict[int, str]:
        return dict(self._signal(self.spec(name), signal).choices)

    def choice_value(self, name: str, signal: str, label: str) -> int:
        sg = self._signal(self.spec(name), signal)
        for k, v in sg.choices.items():
            if v == label:
                return k
        raise ProtocolError(f"{name}: {label!r} is not a value of {signal} "
                            f"(one of {', '.join(sg.choices.values())})")

    def choice_label(self, name: str, signal: str, raw: int) -> str:
        sg = self._signal(self.spec(name), signal)
        try:
            return sg.choices[int(raw)]
        except (KeyError, TypeError, ValueError):
            raise ProtocolError(f"{name}: {raw!r} is not in the value table of {signal}") from None

    def _signal(self, spec: MessageSpec, signal: str) -> SignalSpec:
        try:
            return spec.by_name[signal]
        except KeyError:
            raise ProtocolError(f"{spec.name}: unknown signal {signal!r}") from None

    @staticmethod
    def _node(spec: MessageSpec, node_id: Any) -> int:
        if node_id.__class__ is not int or not 0 <= node_id <= NODE_MASK:
            raise ProtocolError(f"{spec.name}: node id must be an int in 0..{NODE_MASK}, got {node_id!r}")
        return node_id

    # ------------------------------------------------------------------ encode / decode
    def encode(self, name: str, signals: Mapping[str, Any], node_id: int | None = None,
               counter: int | None = None, session: int = 0) -> tuple[int, bytes]:
        """SI signal values -> ``(arbitration_id, 8 bytes)``. See the module doc for the rules."""
        spec = self.messages.get(name)
        if spec is None:
            self.spec(name)  # raises
        enc, _, n_enc = self._fast[name]
        if node_id is None:
            fid = spec.frame_id
        else:
            fid = spec.frame_id_for(self._node(spec, node_id))
        try:
            x = enc(signals)
        except Exception:
            raise self._diagnose(spec, signals) from None
        extra = len(signals) - n_enc
        if spec.e2e_data_id is None:
            if extra:
                raise self._diagnose(spec, signals)
            return fid, x.to_bytes(8, "little")
        # E2E protected: alive counter and CRC
        given_crc = None
        allow: frozenset[str] = frozenset()
        if counter is None:
            allow = frozenset((CRC_SIGNAL, COUNTER_SIGNAL))
            if COUNTER_SIGNAL not in signals:
                raise ProtocolError(f"{name} ({fid:#05x}): E2E protected; pass counter= or an "
                                    f"{COUNTER_SIGNAL} signal")
            counter = signals[COUNTER_SIGNAL]
            extra -= 1
            if CRC_SIGNAL in signals:
                given_crc = signals[CRC_SIGNAL]
                extra -= 1
        if extra:
            raise self._diagnose(spec, signals, allow=allow)
        if counter.__class__ is not int or counter < 0 or (counter > 15 and not spec.e2e_extended):
            raise ProtocolError(f"{name} ({fid:#05x}): alive counter must be an int in 0..15"
                                f"{' (or a frame count >= 0)' if spec.e2e_extended else ''}, got {counter!r}")
        data = (x | ((counter & 0x0F) << 8)).to_bytes(8, "little")
        if given_crc is None:
            crc = e2e_crc(data, self._context(spec, fid & NODE_MASK, session, counter))
        else:
            if given_crc.__class__ is not int or not 0 <= given_crc <= 255:
                raise ProtocolError(f"{name} ({fid:#05x}): CRC must be an int in 0..255, "
                                    f"got {given_crc!r}")
            crc = given_crc
        return fid, bytes((crc,)) + data[1:]

    def decode(self, arbitration_id: int, data: bytes) -> Decoded:
        """``(arbitration_id, bytes)`` -> ``Decoded(name, node_id, signals)`` (layout only, no CRC check)."""
        entry = None
        if arbitration_id.__class__ is int and 0 <= arbitration_id <= MAX_STD_ID:
            entry = self._dec_by_class.get(arbitration_id >> NODE_BITS)
        if entry is None:
            self.identify(arbitration_id)  # raises with the reason
        spec, dec = entry
        try:
            if len(data) == spec.length:
                return _new_decoded(spec.name, arbitration_id & NODE_MASK, dec(data))
        except (BadValue, TypeError):
            pass  # the slow path below names the reason
        return Decoded(spec.name, arbitration_id & NODE_MASK,
                       self._decode(spec, data, arbitration_id))

    def decode_message(self, name: str, data: bytes) -> dict[str, Any]:
        """Decode the payload of a known message (no ID needed)."""
        spec = self.spec(name)
        return self._decode(spec, data, spec.frame_id)

    def _decode(self, spec: MessageSpec, data: bytes, fid: int) -> dict[str, Any]:
        try:
            if len(data) != spec.length:
                raise ProtocolError(f"{spec.name} ({fid:#05x}): wrong length {len(data)}, "
                                    f"expected {spec.length} bytes")
            return self._fast[spec.name][1](data)
        except BadValue as exc:
            sg = spec.by_name[exc.args[0]]
            raw = self._raw_of(sg, data)
            raise ProtocolError(f"{spec.name} ({fid:#05x}): signal {sg.name} raw value {raw} is outside "
                                f"the DBC range [{sg.raw_min}, {sg.raw_max}]") from None
        except TypeError as exc:
            raise ProtocolError(f"{spec.name} ({fid:#05x}): data must be bytes, got "
                                f"{type(data).__name__}") from exc

    @staticmethod
    def _raw_of(sg: SignalSpec, data: bytes) -> int:
        r = (int.from_bytes(data, "little") >> sg.start) & ((1 << sg.length) - 1)
        if sg.is_signed and r >> (sg.length - 1):
            r -= 1 << sg.length
        return r

    def _diagnose(self, spec: MessageSpec, signals: Mapping[str, Any],
                  allow: set[str] | frozenset[str] = frozenset()) -> ProtocolError:
        """Slow path: find why ``signals`` cannot be encoded and say so."""
        where = f"{spec.name} ({spec.frame_id:#05x})"
        if not isinstance(signals, Mapping):
            return ProtocolError(f"{where}: signals must be a mapping, got {type(signals).__name__}")
        skip = {CRC_SIGNAL, COUNTER_SIGNAL} if spec.protected else set()
        unknown = [k for k in signals if k not in spec.by_name]
        if unknown:
            return ProtocolError(f"{where}: unknown signal(s) {', '.join(map(repr, unknown))}")
        extra = [k for k in signals if k in skip and k not in allow]
        if extra:
            return ProtocolError(f"{where}: {', '.join(extra)} are filled from counter=; do not pass them too")
        missing = [sg.name for sg in spec.signals if sg.name not in skip and sg.name not in signals]
        if missing:
            return ProtocolError(f"{where}: missing signal(s) {', '.join(missing)}")
        for sg in spec.signals:
            if sg.name in skip:
                continue
            reason = self._value_problem(sg, signals[sg.name])
            if reason:
                return ProtocolError(f"{where}: signal {sg.name}: {reason}")
        return ProtocolError(f"{where}: cannot encode {dict(signals)!r}")

    @staticmethod
    def _value_problem(sg: SignalSpec, v: Any) -> str | None:
        if isinstance(v, str):
            if not sg.choices:
                return f"got the string {v!r} but the signal has no value table"
            if v not in sg.choices.values():
                return f"{v!r} is not in the value table ({', '.join(sg.choices.values())})"
            return None
        if not isinstance(v, (int, float)):
            return f"value must be a number, got {type(v).__name__}"
        if not math.isfinite(v):
            return f"value {v!r} is not finite"
        unit = f" {sg.unit}" if sg.unit else ""
        if sg.is_float:
            if abs(v) > FLOAT32_MAX:
                return f"value {v!r} exceeds the float32 range (+-{FLOAT32_MAX:.6g})"
            return None
        tol = abs(sg.scale) * 1e-6
        if sg.minimum is not None and v < sg.minimum - tol:
            return f"value {v!r}{unit} is below the minimum {sg.minimum}{unit}"
        if sg.maximum is not None and v > sg.maximum + tol:
            return f"value {v!r}{unit} is above the maximum {sg.maximum}{unit}"
        return None

    # ------------------------------------------------------------------ E2E
    @staticmethod
    def _context(spec: MessageSpec, node_id: int, session: int, freshness: int) -> bytes:
        assert spec.e2e_data_id is not None
        return e2e_context(spec.e2e_data_id, node_id, session if spec.e2e_session else 0,
                           freshness if spec.e2e_extended else 0)

    def _protected(self, name: str) -> MessageSpec:
        spec = self.spec(name)
        if spec.e2e_data_id is None:
            raise ProtocolError(f"{name} ({spec.frame_id:#05x}): not E2E protected (no E2EDataId)")
        return spec

    def compute_crc(self, name: str, data: bytes, node_id: int = 1, session: int = 0,
                    freshness: int = 0) -> int:
        """The CRC byte ``data`` needs as a frame of ``name`` for ``node_id`` in ``session``."""
        spec = self._protected(name)
        if len(data) != spec.length:
            raise ProtocolError(f"{name} ({spec.frame_id:#05x}): wrong length {len(data)}, "
                                f"expected {spec.length} bytes")
        return e2e_crc(data, self._context(spec, node_id, session, freshness))

    def check_e2e(self, name: str, data: bytes, node_id: int = 1, session: int = 0) -> bool:
        """True iff ``data`` has the right length and a valid CRC as a frame of ``name`` for
        ``node_id`` in ``session``. Stateless, so not for streams with 12 freshness bits (their CRC
        depends on the frame count: use an :meth:`e2e_receiver`)."""
        spec = self._protected(name)
        if spec.e2e_extended:
            raise ProtocolError(f"{name}: its CRC depends on the stream's frame count; use e2e_receiver")
        return len(data) == spec.length and e2e_crc(data, self._context(spec, node_id, session, 0)) == data[0]

    def e2e_receiver(self, name: str, *, max_delta: int = 2, max_age_s: float | None = None,
                     node_id: int | None = None, session: int = 0) -> E2EReceiver:
        """A receiver for the stream of ``name`` for ``node_id`` (default 1) in ``session``."""
        spec = self._protected(name)
        node = 1 if node_id is None else node_id
        label = spec.name if node_id is None else f"{spec.name} node {node_id}"
        assert spec.e2e_data_id is not None
        return E2EReceiver(spec.e2e_data_id, node_id=node, session=session if spec.e2e_session else 0,
                           extended=spec.e2e_extended, max_delta=max_delta, max_age_s=max_age_s,
                           length=spec.length, name=label)

    # ------------------------------------------------------------------ cantools reference path
    def reference_encode(self, name: str, signals: Mapping[str, Any]) -> bytes:
        """cantools' ``Message.encode`` (strict, scaling), errors mapped to ProtocolError."""
        m = self._cantools.get(name)
        if m is None:
            self.spec(name)
        try:
            return bytes(m.encode(dict(signals), scaling=True, padding=False, strict=True))
        except Exception as exc:
            raise ProtocolError(f"{name} ({m.frame_id:#05x}): {exc}") from exc

    def reference_decode(self, name: str, data: bytes) -> dict[str, Any]:
        """cantools' ``Message.decode`` (raw value-table ints, like ``decode``)."""
        m = self._cantools.get(name)
        if m is None:
            self.spec(name)
        try:
            return dict(m.decode(data, decode_choices=False, scaling=True))
        except Exception as exc:
            raise ProtocolError(f"{name} ({m.frame_id:#05x}): {exc}") from exc
