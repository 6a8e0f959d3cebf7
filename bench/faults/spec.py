"""Fault specifications: what to inject, where, when (frozen dataclasses, validated).

A fault list comes from a profile's ``faults:`` section, a JSON faults file
(:func:`bench.faults.load_faults_file`) or Python (``parse_faults([{...}, ...])`` or the dataclasses
themselves, checked by :func:`~bench.faults.parse.check_faults`; the validator is
:mod:`bench.faults.parse`). Validation errors are
:class:`bench.errors.ConfigError` naming the dotted field (``faults[2].delay_s``), exactly like the
rest of the profile loader. Message names, senders and signal names are checked against the DBC.

Common keys (every type except the process faults):

* ``type``: one of :data:`FAULT_TYPES`;
* ``t_start_s`` (default 0) and ``t_end_s`` (null: to the end): the window, seconds since the
  injector's ``t0``; a fault acts on frames sent at ``t_start_s <= t < t_end_s``;
* ``node``: ``plant``, ``driver`` or ``bench``: the node whose bus path the injector sits on; for frame
  faults that is the sender of the targeted frames (checked against the DBC's senders).

Frame faults (``drop``, ``delay``, ``duplicate``, ``reorder``, ``corrupt``, and ``out_of_range`` /
``nonfinite`` without ``rate_hz``) act on the node's outgoing frames of ``message`` (a DBC message
name, any node id; ``"*"``: every frame) and take a selector: ``every_n`` (int >= 1, default 1: every
matching frame; n: the n-th, 2n-th, ... matching frame in the window) or ``probability`` (0..1,
drawn from ``random.Random(seed)``; ``seed`` default 0). Giving both is an error.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Optional, Union

from bench.errors import ConfigError

if TYPE_CHECKING:
    from bench.faults.attack_spec import ClockStep, ControlInject, CrossNode, ForeignUnicast, Replay, SetSignals

__all__ = [
    "ATTACK_TYPES", "CORRUPT_HOW", "EXTREMES", "FAULT_TYPES", "FRAME_TYPES", "GENERATOR_TYPES", "NODES",
    "NONFINITE_VALUES", "PROCESS_TYPES", "VALUE_TYPES",
    "Corrupt", "Delay", "Drop", "Duplicate", "Fault", "Flood", "Foreign", "FrameFault", "NonFinite",
    "OutOfRange", "ProcessFault", "Reorder",
    "fault_to_dict", "faults_for_node", "faults_to_list", "process_faults",
]

NODES: tuple[str, ...] = ("plant", "driver", "bench")
#: DBC node (``BU_``) name of each injector node.
NODE_DBC: dict[str, str] = {"plant": "PLANT", "driver": "DRIVER", "bench": "BENCH"}
FRAME_TYPES: tuple[str, ...] = ("drop", "delay", "duplicate", "reorder", "corrupt")
VALUE_TYPES: tuple[str, ...] = ("out_of_range", "nonfinite")
GENERATOR_TYPES: tuple[str, ...] = ("flood", "foreign")
PROCESS_TYPES: tuple[str, ...] = ("stop_process", "kill_process")
#: the attacks of issue 12: specs in :mod:`bench.faults.attack_spec`, stages in :mod:`bench.faults.attacks`
ATTACK_TYPES: tuple[str, ...] = ("control_inject", "replay", "cross_node", "set_signals", "clock_step",
                                 "foreign_unicast")
FAULT_TYPES: tuple[str, ...] = FRAME_TYPES + VALUE_TYPES + GENERATOR_TYPES + PROCESS_TYPES + ATTACK_TYPES
CORRUPT_HOW: tuple[str, ...] = ("bit_flip", "wrong_dlc", "stale_counter", "bad_crc")
#: ``out_of_range.extreme``: ``max``/``min`` are the DBC range's raw limits (the frame decodes, only
#: a value check catches it); ``field_max``/``field_min`` the bit field's (may be outside the DBC
#: range, so decode itself refuses). Float32 signals: +-float32 max for all four.
EXTREMES: tuple[str, ...] = ("max", "min", "field_max", "field_min")
NONFINITE_VALUES: tuple[str, ...] = ("nan", "inf", "-inf")

MAX_TIME_S = 1.0e6
MAX_DELAY_S = 10.0
MAX_COPIES = 16
MAX_RATE_HZ = 100000.0
MAX_FAULTS = 256
MAX_SEED = 2**63 - 1
CLASSIC_DLC_MAX = 8


# ------------------------------------------------------------------------------------------------
# dataclasses
# ------------------------------------------------------------------------------------------------
def _plain(v: Any) -> Any:
    if isinstance(v, (bytes, bytearray)):
        return bytes(v).hex()
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    return v


@dataclass(frozen=True, slots=True, kw_only=True)
class _Windowed:
    t_start_s: float = 0.0
    t_end_s: Optional[float] = None  # null: to the end of the run

    def in_window(self, t_s: float) -> bool:
        return self.t_start_s <= t_s and (self.t_end_s is None or t_s < self.t_end_s)

    def as_mapping(self) -> dict[str, Any]:
        d: dict[str, Any] = {"type": self.type}  # type: ignore[attr-defined]
        for f in dataclasses.fields(self):
            d[f.name] = _plain(getattr(self, f.name))
        return d


@dataclass(frozen=True, slots=True, kw_only=True)
class FrameFault(_Windowed):
    """Base of the faults that act on the node's own outgoing frames (selector: every_n / probability)."""

    node: str
    message: str = "*"
    every_n: int = 1
    probability: Optional[float] = None
    seed: int = 0

    def as_mapping(self) -> dict[str, Any]:
        d = _Windowed.as_mapping(self)
        if self.probability is None:
            del d["probability"]
        else:
            del d["every_n"]
        return d


@dataclass(frozen=True, slots=True, kw_only=True)
class Drop(FrameFault):
    """The selected frames never reach the bus."""

    type: ClassVar[str] = "drop"


@dataclass(frozen=True, slots=True, kw_only=True)
class Delay(FrameFault):
    """The selected frames are held for ``delay_s`` and then sent (frames not selected overtake them)."""

    delay_s: float
    type: ClassVar[str] = "delay"


@dataclass(frozen=True, slots=True, kw_only=True)
class Duplicate(FrameFault):
    """Each selected frame is sent ``1 + copies`` times, back to back, byte-identical."""

    copies: int = 1
    type: ClassVar[str] = "duplicate"


@dataclass(frozen=True, slots=True, kw_only=True)
class Reorder(FrameFault):
    """A selected frame is held and sent right after the next frame with the same arbitration id
    (or after ``max_hold_s`` if none comes). The releasing frame is never itself selected."""

    max_hold_s: float = 1.0
    type: ClassVar[str] = "reorder"


@dataclass(frozen=True, slots=True, kw_only=True)
class Corrupt(FrameFault):
    """Corrupts the selected frames.

    ``how``: ``bit_flip`` (``bit`` 0..63, null: a seeded random bit; taken modulo the frame's bits),
    ``wrong_dlc`` (``dlc`` 0..7: truncated, the missing bytes are gone), ``stale_counter`` (the alive
    counter of the previous frame of the same id sent by this injector, CRC recomputed: only the
    counter is wrong), ``bad_crc`` (byte 0 = correct CRC xor 0xFF). ``stale_counter`` and ``bad_crc``
    only touch E2E protected messages.
    """

    how: str
    bit: Optional[int] = None
    dlc: Optional[int] = None
    type: ClassVar[str] = "corrupt"

    def as_mapping(self) -> dict[str, Any]:
        d = FrameFault.as_mapping(self)
        if self.how != "bit_flip":
            del d["bit"]
        if self.how != "wrong_dlc":
            del d["dlc"]
        return d


@dataclass(frozen=True, slots=True, kw_only=True)
class _ValueFault(FrameFault):
    """Shared by out_of_range / nonfinite.

    ``rate_hz`` null: replace mode, the selected outgoing frames of ``message`` get the bad values
    (their own alive counter kept, CRC recomputed). ``rate_hz`` set: insert mode, extra frames of
    ``message`` (a single message) at that rate, counter = the next one of the node's own stream of
    that id (its later genuine frames are renumbered so the stream stays in sequence), CRC valid;
    ``node_id`` sets their id's node id (default: the id this node last sent the message with, else the
    DBC's). Either way only a value check can catch them.
    """

    signals: Optional[tuple[str, ...]] = None  # null: all value signals (nonfinite: all float32 ones)
    rate_hz: Optional[float] = None
    node_id: Optional[int] = None

    def as_mapping(self) -> dict[str, Any]:
        d = FrameFault.as_mapping(self)
        if self.rate_hz is not None:
            for k in ("every_n", "probability", "seed"):
                d.pop(k, None)
        else:
            del d["rate_hz"]
            del d["node_id"]
        return d


@dataclass(frozen=True, slots=True, kw_only=True)
class OutOfRange(_ValueFault):
    """Signals at their extreme raw value (see :data:`EXTREMES`); e.g. TorqueSetpoint TauD = 32.767 N m."""

    extreme: str = "max"
    type: ClassVar[str] = "out_of_range"


@dataclass(frozen=True, slots=True, kw_only=True)
class NonFinite(_ValueFault):
    """Float32 signals set to NaN / inf / -inf (e.g. ParamSet Value = NaN)."""

    value: str = "nan"
    type: ClassVar[str] = "nonfinite"


@dataclass(frozen=True, slots=True, kw_only=True)
class Flood(_Windowed):
    """A babbling node: frame ``id`` with ``payload`` (0..8 bytes) at ``rate_hz`` from ``node``'s bus."""

    node: str
    rate_hz: float
    id: int = 0
    payload: bytes = bytes(8)
    type: ClassVar[str] = "flood"


@dataclass(frozen=True, slots=True, kw_only=True)
class Foreign(_Windowed):
    """Frames that are not ours, at ``rate_hz`` (round robin): valid frames (good CRC, counting alive
    counter) of the real message(s) ``message`` under other node ids (``node_ids``; null: every id
    that is not the driver's, the plant's or the bench's), interleaved with frames of unknown IDs
    (message classes absent from the DBC, seeded random payloads) when ``unknown_ids``."""

    node: str
    rate_hz: float
    message: str = "*"
    node_ids: Optional[tuple[int, ...]] = None
    unknown_ids: bool = True
    seed: int = 0
    type: ClassVar[str] = "foreign"


@dataclass(frozen=True, slots=True, kw_only=True)
class ProcessFault:
    """``stop_process`` (SIGSTOP, SIGCONT after ``duration_s``) or ``kill_process`` (SIGKILL) of
    ``target`` at ``t_start_s``. Executed by the orchestrator; :class:`FaultyBus` ignores them."""

    type: str
    target: str
    t_start_s: float = 0.0
    duration_s: Optional[float] = None  # stop_process only

    def as_mapping(self) -> dict[str, Any]:
        d: dict[str, Any] = {"type": self.type, "target": self.target, "t_start_s": self.t_start_s}
        if self.type == "stop_process":
            d["duration_s"] = self.duration_s
        return d


Fault = Union[Drop, Delay, Duplicate, Reorder, Corrupt, OutOfRange, NonFinite, Flood, Foreign, ProcessFault,
              "ControlInject", "Replay", "CrossNode", "SetSignals", "ClockStep", "ForeignUnicast"]


def fault_to_dict(f: Fault) -> dict[str, Any]:
    """Plain JSON/YAML-able mapping that parses back to an equal fault."""
    return f.as_mapping()


def faults_to_list(faults: Iterable[Fault]) -> list[dict[str, Any]]:
    return [fault_to_dict(f) for f in faults]


def process_faults(faults: Iterable[Fault]) -> tuple[ProcessFault, ...]:
    """The faults the orchestrator executes (SIGSTOP / SIGKILL), in start-time order."""
    return tuple(sorted((f for f in faults if isinstance(f, ProcessFault)), key=lambda f: f.t_start_s))


def faults_for_node(faults: Iterable[Fault], node: str) -> tuple[Fault, ...]:
    """The bus faults (frame, value and generator faults) whose injector sits on ``node``."""
    if node not in NODES:
        raise ConfigError(f"node must be one of {', '.join(NODES)}, got {node!r}", field="node")
    return tuple(f for f in faults if not isinstance(f, ProcessFault) and f.node == node)
