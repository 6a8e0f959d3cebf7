"""``/loop/tick``: the judged per-tick series of a run as a JSON topic Foxglove plots.

Bus runs (realtime and lockstep) record the 5 kHz loop frames only in the binary ``/can/capture``
blocks (Foxglove lists that topic but cannot decode it), so their recordings showed the control plane
only. The judge already turns those frames into per-tick series (:class:`bench.report.series.RunSeries`);
this writes them back into the recording, decimated to a rate Foxglove plots:

- the ticks are cut into buckets of ``bucket_ticks`` consecutive samples; of each bucket the samples
  where the error ``tau_d - tau_s`` is lowest and highest are written (one message when they are the
  same sample), in tick order. So a spike of the error of a single tick is in the topic whatever the
  decimation, and every message is one real tick (all its fields from the same tick), not an average;
- at most ``max_rate_hz`` messages per second of run (two per bucket), and at most ``max_messages``
  per recording whatever the run's length (longer runs get longer buckets), so the write cost of a run
  of any length is bounded (8-15 us a message on a loaded 2-vCPU host; see the README).

The writer takes the series chunk by chunk (:meth:`LoopTopicWriter.write`, the bucket that straddles a
chunk boundary carried over) and :meth:`LoopTopicWriter.finish` writes the last, partial bucket;
:func:`write_loop_topics` does both for a whole series. Log times: ``t0_ns`` (the log time of the
first judged tick) plus the tick's time from the profile's start, times ``time_scale``, unless the
series carries each sample's log time (``RunSeries.log_ns``: the log time of its encoder frame, so a
lockstep run, which ticks at its own pace, or a realtime run whose plant slipped, lines up with the
recording's frames exactly).
"""

from __future__ import annotations

import json
import math
from typing import Any, Protocol

import numpy as np

LOOP_TOPIC = "/loop/tick"
#: at most this many messages per second of run (min and max of each bucket: two per bucket)
DEFAULT_MAX_RATE_HZ = 1000.0
#: at most this many messages per recording: runs up to 150 s get 1 kHz, a 10-minute run 250 Hz
#: (600,000 messages at 1 kHz would take ~5-9 s to write at the end of the run, see the README)
DEFAULT_MAX_MESSAGES = 150_000

LOOP_SCHEMA = {
    "title": "sea_bench.LoopTick",
    "description": "One judged control tick (the extremes of the error per bucket of ticks, see "
                   "bench/recording/loop_topics.py)",
    "type": "object",
    "properties": {
        "t_s": {"type": "number", "description": "tick time from the profile's start [s]"},
        "tau_d_nm": {"type": "number", "description": "desired spring torque in effect [N m]"},
        "tau_s_nm": {"type": "number", "description": "measured spring torque [N m]"},
        "error_nm": {"type": "number", "description": "tau_d - tau_s [N m]"},
        "tau_m_nm": {"type": "number", "description": "motor torque commanded for the tick [N m] (absent: "
                                                      "no command recorded; any value absent: not finite)"},
        "active": {"type": "boolean", "description": "CLF constraint binding (QP active)"},
        "saturated": {"type": "boolean", "description": "command saturated at tau_max"},
    },
    "required": ["t_s", "active", "saturated"],
}

_COLUMNS = ("t_s", "tau_d_nm", "tau_s_nm", "tau_m_nm", "active", "saturated")


class McapLike(Protocol):
    """What this needs of an :class:`mcap.writer.Writer`."""

    def register_schema(self, name: str, encoding: str, data: bytes) -> int: ...

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: Any = ...) -> int: ...

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int = 0) -> None: ...


def bucket_ticks(rate_hz: float, *, n_ticks: int | None = None, max_rate_hz: float = DEFAULT_MAX_RATE_HZ,
                 max_messages: int = DEFAULT_MAX_MESSAGES) -> int:
    """Ticks per bucket for a loop at ``rate_hz`` over ``n_ticks`` (None: unbounded run)."""
    m = max(1, math.ceil(2.0 * rate_hz / max_rate_hz))
    if n_ticks:
        m = max(m, math.ceil(2.0 * n_ticks / max_messages))
    return m


def extremes(error: np.ndarray, m: int) -> np.ndarray:
    """Indices (in tick order) of the lowest and highest ``error`` of each bucket of ``m`` samples
    (one index when they coincide; NaN never wins; a last, shorter bucket counts as a bucket)."""
    n = error.size
    if n == 0:
        return np.zeros(0, np.int64)
    k, rest = divmod(n, m)
    parts = []
    if k:
        parts.append(_bucket_extremes(error[:k * m].reshape(k, m), 0))
    if rest:
        parts.append(_bucket_extremes(error[k * m:].reshape(1, rest), k * m))
    return np.concatenate(parts)


def _bucket_extremes(e: np.ndarray, offset: int) -> np.ndarray:
    nan = np.isnan(e)
    lo = np.where(nan, np.inf, e).argmin(axis=1)
    hi = np.where(nan, -np.inf, e).argmax(axis=1)
    base = offset + np.arange(e.shape[0], dtype=np.int64) * e.shape[1]
    pair = np.stack([base + np.minimum(lo, hi), base + np.maximum(lo, hi)], axis=1).ravel()
    keep = np.ones(pair.size, bool)
    keep[1::2] = lo != hi
    return pair[keep]


class LoopTopicWriter:
    """Writes ``/loop/tick`` from series chunks; see the module doc. With ``writer`` None the decimated
    rows are kept (compact columns, at most ``max_messages`` of them) until :meth:`drain_into` writes
    them: for a judge that reads the recording while it would write it."""

    def __init__(self, writer: McapLike | None, *, t0_ns: int = 0, bucket: int, time_scale: float = 1.0) -> None:
        self._w, self._ch = None, 0
        if writer is not None:
            self._open(writer)
        self.t0_ns, self.bucket, self.ns_per_s = int(t0_ns), int(bucket), 1e9 * time_scale
        self._carry: dict[str, np.ndarray] | None = None
        self._kept: list[tuple[np.ndarray, ...]] = []
        self.messages = 0

    def _open(self, writer: McapLike) -> None:
        sid = writer.register_schema(LOOP_SCHEMA["title"], "jsonschema", json.dumps(LOOP_SCHEMA).encode())
        self._w, self._ch = writer, writer.register_channel(LOOP_TOPIC, "json", sid)

    def write(self, series: Any) -> int:
        """Take the next chunk of samples (any object with the :class:`RunSeries` arrays ``t_s``,
        ``tau_d_nm``, ``tau_s_nm``, ``tau_m_nm``, ``active``, ``saturated``, and ``log_ns``, the samples'
        log times, or None: then ``t0_ns`` + tick time x ``time_scale``); write its complete buckets.
        Returns the messages written (or kept)."""
        cols = {c: np.asarray(getattr(series, c)) for c in _COLUMNS}
        log_ns = getattr(series, "log_ns", None)
        cols["log_ns"] = (np.asarray(log_ns, dtype=np.int64) if log_ns is not None and len(log_ns) == len(cols["t_s"])
                          else np.round(cols["t_s"].astype(float) * self.ns_per_s).astype(np.int64) + self.t0_ns)
        if self._carry is not None:
            cols = {c: np.concatenate([self._carry[c], v]) for c, v in cols.items()}
        n = cols["t_s"].size
        full = n - n % self.bucket
        self._carry = {c: v[full:] for c, v in cols.items()} if full < n else None
        return self._emit({c: v[:full] for c, v in cols.items()})

    def finish(self) -> int:
        """Write the last, partial bucket. Returns the messages written (or kept)."""
        carry, self._carry = self._carry, None
        return self._emit(carry) if carry is not None else 0

    def drain_into(self, writer: McapLike) -> int:
        """Write the kept rows into ``writer`` (see the class doc). Returns the messages written."""
        self._open(writer)
        kept, self._kept = self._kept, []
        return sum(self._add(*cols) for cols in kept)

    def _emit(self, cols: dict[str, np.ndarray]) -> int:
        t_s = cols["t_s"]
        if not t_s.size:
            return 0
        tau_d, tau_s = cols["tau_d_nm"].astype(float), cols["tau_s_nm"].astype(float)
        idx = extremes(tau_d - tau_s, self.bucket)
        rows = (cols["log_ns"][idx], t_s[idx].astype(float), tau_d[idx], tau_s[idx], cols["tau_m_nm"][idx].astype(float),
                cols["active"][idx].astype(bool), cols["saturated"][idx].astype(bool))
        self.messages += idx.size
        if self._w is None:
            self._kept.append(rows)
            return idx.size
        return self._add(*rows)

    def _add(self, log_ns: np.ndarray, t: np.ndarray, d: np.ndarray, s: np.ndarray, m: np.ndarray,
             active: np.ndarray, sat: np.ndarray) -> int:
        add, ch = self._w.add_message, self._ch
        for ns, ts, dv, sv, ev, mv, act, st in zip(log_ns.tolist(), t.tolist(), d.tolist(), s.tolist(),
                                                   (d - s).tolist(), m.tolist(), active.tolist(), sat.tolist()):
            add(ch, ns, _message(ts, dv, sv, ev, mv, act, st), ns, 0)
        return len(log_ns)


def _message(t_s: float, tau_d: float, tau_s: float, err: float, tau_m: float, active: Any, sat: Any) -> bytes:
    out = b'{"t_s":%.6f' % t_s
    if math.isfinite(err):  # the usual tick: both torques and the error
        out += b',"tau_d_nm":%.9g,"tau_s_nm":%.9g,"error_nm":%.9g' % (tau_d, tau_s, err)
    else:  # JSON has no NaN: a value that is not finite is left out (the schema does not require it)
        out += b"".join(b',"%s":%.9g' % (k, v) for k, v in ((b"tau_d_nm", tau_d), (b"tau_s_nm", tau_s))
                        if math.isfinite(v))
    if math.isfinite(tau_m):
        out += b',"tau_m_nm":%.9g' % tau_m
    return out + (b',"active":true' if active else b',"active":false') + (
        b',"saturated":true}' if sat else b',"saturated":false}')


def write_loop_topics(writer: McapLike, series: Any, *, rate_hz: float, t0_ns: int, time_scale: float = 1.0,
                      n_ticks: int | None = None, max_rate_hz: float = DEFAULT_MAX_RATE_HZ,
                      max_messages: int = DEFAULT_MAX_MESSAGES) -> int:
    """Write a whole series as ``/loop/tick`` (see the module doc). Returns the messages written.

    ``n_ticks``: the run's planned length in ticks (for the bucket length; default: the series')."""
    m = bucket_ticks(rate_hz, n_ticks=n_ticks if n_ticks is not None else len(series.t_s),
                     max_rate_hz=max_rate_hz, max_messages=max_messages)
    lw = LoopTopicWriter(writer, t0_ns=t0_ns, bucket=m, time_scale=time_scale)
    return lw.write(series) + lw.finish()
