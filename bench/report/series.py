"""Turn a recording's raw frames into per-tick signal series for judging and plotting.

The frames are walked in arrival order, so "the setpoint in effect at tick n" is the last valid
TorqueSetpoint recorded before EncoderFeedback n: exactly what the driver saw in lockstep and offline
runs. Measured spring torque is computed from the encoder counts with the controller's model stiffness,
as on the rig; attached runs (no encoder frames from an emulator) use the driver's telemetry instead.
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass
from collections.abc import Iterable, Iterator
from typing import Any

import numpy as np

from bench.control.estimator import theta_delta_from_counts
from bench.control.setpoint import tau_d_in_effect
from bench.errors import ProtocolError
from bench.protocol.observer import SessionObserver
from bench.recording.reader import Recording


@dataclass(frozen=True)
class RunSeries:
    """Signals of one run, all in SI units; ``t_s`` is tick time (tick index / control rate)."""

    t_s: np.ndarray
    tau_d_nm: np.ndarray
    tau_s_nm: np.ndarray
    tau_m_nm: np.ndarray  # command answering each tick (NaN where none was recorded)
    active: np.ndarray
    saturated: np.ndarray
    truth_t_s: np.ndarray
    truth_tau_s_nm: np.ndarray
    truth_tau_d_nm: np.ndarray
    truth_tau_ext_nm: np.ndarray
    telemetry_t_s: np.ndarray
    telemetry_tau_s_nm: np.ndarray
    telemetry_v: np.ndarray
    commands_without_encoder: int
    source: str  # "encoders" or "telemetry"
    bad_frames: int = 0  # protected frames on the bus that failed their E2E check
    rejected_by_node: dict[int, int] | None = None  # last heartbeat RejectedFrames of each node
    #: the valid setpoints received during the run, in arrival order: index k of each in the bench's
    #: stream (counted from the first one, k = 0, with the gaps the E2E alive counter shows) and TauD
    setpoint_index: np.ndarray | None = None
    setpoint_tau_d_nm: np.ndarray | None = None
    tick0: int = 0  # the plant's tick number of the first sample (t = 0)
    #: samples whose previous tick's command the recorder had not heard before this tick's encoder
    #: frame (the deadline as seen from the bus; used when the plant's own accounting is missing)
    order_misses: int = 0
    #: the log time (recording clock, ns) of each sample's encoder frame: where the sample is in the
    #: recording, whatever pace the run kept (None for a series built from the driver's telemetry)
    log_ns: np.ndarray | None = None


def _unwrap16(prev: int | None, seq: int) -> int:
    if prev is None:
        return seq
    delta = (seq - prev) & 0xFFFF
    if delta >= 0x8000:
        delta -= 0x10000
    return prev + delta


#: ticks a chunk holds (the judge's working set is a few of them, whatever the run's length)
CHUNK_TICKS = 8192
#: ticks an encoder tick is held back before its chunk is emitted: a motor command recorded up to this
#: many ticks after the encoder frame it answers (6.5 s at 5 kHz) still counts. The frame's 16-bit
#: sequence number names a tick unambiguously for 65536 ticks only, so nothing later could count anyway.
LAG_TICKS = 32768


def extract_series(rec: Recording, codec, *, rate_hz: float, k_nm_per_rad: float, counts_per_rev: int,
                   duration_s: float = math.inf, setpoint_period_ticks: int | None = None,
                   feedforward_period_ticks: int | None = None) -> RunSeries:
    """Walk the recorded frames and build the run's per-tick series (the whole run in memory: the
    chunks of :func:`iter_series` joined; a judge of any length iterates those instead).

    Time zero is the first encoder tick after the first valid setpoint (the profile's t = 0); samples
    from before it (setup) and from ``duration_s`` on (shutdown) are left out.

    ``setpoint_period_ticks`` (offline and lockstep runs): setpoint k is in effect for ticks
    [k*m, (k+1)*m), as the lockstep gate guarantees the driver saw it, whatever order two senders'
    frames reached the recorder in. Without it (realtime) the recording's order decides.

    ``feedforward_period_ticks`` (the setpoint period, when the driver runs with feedforward): tau_d
    in effect is the setpoint extrapolated over the ticks since it arrived (at most this many), as the
    driver tracks it (:func:`tau_d_in_effect`); without it, the setpoint's value held.
    """
    return join_series(list(iter_series(
        rec.frames, codec, rate_hz=rate_hz, k_nm_per_rad=k_nm_per_rad, counts_per_rev=counts_per_rev,
        duration_s=duration_s, setpoint_period_ticks=setpoint_period_ticks,
        feedforward_period_ticks=feedforward_period_ticks)))


def iter_series(frames: Iterable[Any], codec, *, rate_hz: float, k_nm_per_rad: float, counts_per_rev: int,
                duration_s: float = math.inf, setpoint_period_ticks: int | None = None,
                feedforward_period_ticks: int | None = None, chunk_ticks: int = CHUNK_TICKS,
                lag_ticks: int = LAG_TICKS) -> Iterator[RunSeries]:
    """The run's series (as :func:`extract_series` defines it) in chunks of at most ``chunk_ticks``
    consecutive samples, in order, read as ``frames`` are walked: memory is O(chunk + lag), not O(run).

    Each chunk is a :class:`RunSeries` of its samples with the PlantTruth / DriverTelemetry rows up to
    its last tick and the setpoints known to be within the profile since the previous chunk;
    ``order_misses`` counts its own samples. The counters (``bad_frames``, ``rejected_by_node``,
    ``commands_without_encoder``) are running values: the last chunk (always one, maybe empty) has the
    run's. :func:`join_series` of all chunks is the whole series.
    """
    walk = _FrameWalk(codec, rate_hz=rate_hz, k_nm_per_rad=k_nm_per_rad, counts_per_rev=counts_per_rev,
                      ffm=feedforward_period_ticks, duration_s=duration_s, period=setpoint_period_ticks,
                      chunk_ticks=max(1, int(chunk_ticks)), lag_ticks=max(0, int(lag_ticks)))
    for fr in frames:
        walk.frame(fr)
        if walk.ready():
            yield walk.emit(final=False)
    while walk.pending:
        yield walk.emit(final=False)
    yield walk.emit(final=True)


def join_series(chunks: list[RunSeries]) -> RunSeries:
    """One series of consecutive chunks of :func:`iter_series` (arrays joined, ``order_misses`` summed,
    the counters of the last chunk)."""
    last = chunks[-1]
    arrays = {name: None if getattr(last, name) is None else np.concatenate([getattr(c, name) for c in chunks])
              for name in _ARRAY_FIELDS}  # (a series built elsewhere may have no setpoint arrays)
    return RunSeries(**arrays, commands_without_encoder=last.commands_without_encoder, source=last.source,
                     bad_frames=last.bad_frames, rejected_by_node=last.rejected_by_node, tick0=last.tick0,
                     order_misses=sum(c.order_misses for c in chunks))


_ARRAY_FIELDS = ("t_s", "tau_d_nm", "tau_s_nm", "tau_m_nm", "active", "saturated", "truth_t_s", "truth_tau_s_nm",
                 "truth_tau_d_nm", "truth_tau_ext_nm", "telemetry_t_s", "telemetry_tau_s_nm", "telemetry_v",
                 "setpoint_index", "setpoint_tau_d_nm", "log_ns")


class _Pending:
    """Samples walked but not emitted yet (their commands may still come), in compact columns."""

    def __init__(self) -> None:
        self.ticks = array("q")
        self.log_ns = array("q")
        self.tau_d = array("d")
        self.tau_s = array("d")
        self.tau_m = array("d")
        self.flags = bytearray()  # bit 0 active, bit 1 saturated, bit 2 previous tick's command heard
        self.slot: dict[int, int] = {}  # tick -> index (from the first sample ever, ``base`` subtracted)
        self.base = 0

    def __len__(self) -> int:
        return len(self.ticks)

    def add(self, tick: int, tau_d: float, tau_s: float, prev_seen: bool, command: tuple | None,
            log_ns: int = 0) -> None:
        self.slot.setdefault(tick, self.base + len(self.ticks))
        self.ticks.append(tick)
        self.log_ns.append(log_ns)
        self.tau_d.append(tau_d)
        self.tau_s.append(tau_s)
        self.tau_m.append(math.nan)
        self.flags.append(4 if prev_seen else 0)
        if command is not None:
            self.command(tick, command)

    def command(self, tick: int, value: tuple[float, bool, bool]) -> bool:
        """Set the command answering ``tick`` (a later one replaces an earlier one); False when no
        pending sample has that tick."""
        i = self.slot.get(tick)
        if i is None:
            return False
        i -= self.base
        self.tau_m[i] = value[0]
        self.flags[i] = (self.flags[i] & 4) | int(value[1]) | int(value[2]) << 1
        return True

    def pop(self, n: int) -> tuple[np.ndarray, ...]:
        """The first ``n`` samples: ticks, tau_d, tau_s, tau_m, flags, log times (copies), removed."""
        out = (np.array(self.ticks[:n], dtype=np.int64), np.array(self.tau_d[:n], dtype=np.float64),
               np.array(self.tau_s[:n], dtype=np.float64), np.array(self.tau_m[:n], dtype=np.float64),
               np.frombuffer(bytes(self.flags[:n]), dtype=np.uint8), np.array(self.log_ns[:n], dtype=np.int64))
        for t in self.ticks[:n]:
            if self.slot.get(t, -1) < self.base + n:
                self.slot.pop(t, None)
        for col in (self.ticks, self.tau_d, self.tau_s, self.tau_m, self.flags, self.log_ns):
            del col[:n]
        self.base += n
        return out


class _Rows:
    """PlantTruth / DriverTelemetry rows (t, a, b, c) with the tick each was recorded at."""

    def __init__(self) -> None:
        self.data = array("d")
        self.tick = array("q")

    def add(self, tick: int, row: tuple[float, float, float, float]) -> None:
        self.tick.append(tick)
        self.data.extend(row)

    def pop_upto(self, last_tick: int | None) -> np.ndarray:
        """The rows recorded at ticks <= ``last_tick`` (all of them with None), removed, as (n, 4)."""
        ticks = np.frombuffer(self.tick, dtype=np.int64) if len(self.tick) else np.zeros(0, np.int64)
        rows = np.frombuffer(self.data, dtype=np.float64).reshape(-1, 4) if len(self.data) else np.zeros((0, 4))
        take = np.ones(ticks.shape, bool) if last_tick is None else ticks <= last_tick
        out, keep_t, keep_r = rows[take].copy(), ticks[~take].copy(), rows[~take].copy()
        del rows, ticks
        self.tick, self.data = array("q", keep_t.tobytes()), array("d", keep_r.tobytes())
        return out


class _FrameWalk:
    """One pass over a recording's frames in arrival order; samples wait in :class:`_Pending` until
    their commands can no longer come (``lag`` ticks), then leave as chunks (:meth:`emit`)."""

    def __init__(self, codec: Any, *, rate_hz: float, k_nm_per_rad: float, counts_per_rev: int,
                 ffm: int | None, duration_s: float, period: int | None, chunk_ticks: int, lag_ticks: int) -> None:
        self.codec, self.rate_hz, self.dt = codec, rate_hz, 1.0 / rate_hz
        self.k_nm_per_rad, self.counts_per_rev, self.ffm = k_nm_per_rad, counts_per_rev, ffm
        self.end_s, self.period, self.chunk, self.lag = duration_s - 0.5 * self.dt, period, chunk_ticks, lag_ticks
        self.observer = SessionObserver(codec)
        self.tau_d = 0.0
        self.have_setpoint = False
        self.tick_of_seq: dict[int, int] = {}
        self.cmd_ticks: set[int] = set()  # recent ticks that have a command (for the previous-tick check)
        self.pending = _Pending()
        self.truth, self.tele = _Rows(), _Rows()
        self.last_tick: int | None = None
        self.tick0: int | None = None  # the first sample's tick
        self.n_enc = 0  # encoder ticks walked since the first setpoint
        self.n_kept = 0  # of them, within the profile's duration
        self.first_kept = True
        self.early: dict[int, tuple[float, bool, bool]] = {}
        self.sp = _Setpoints()
        self.sp3 = (0.0, 0.0, 0.0)
        self.sp_at: int | None = None  # the tick at which the setpoint in effect arrived
        self.bad_frames = 0
        self.rejected_by_node: dict[int, int] = {}
        self.t0_ns = 0

    def frame(self, fr: Any) -> None:
        """Take one frame if it decodes and passes its receiver's checks (the others count as bad)."""
        try:
            d = self.codec.decode(fr.arbitration_id, fr.data)
        except ProtocolError:
            return
        name, s = d.name, d.signals
        if not self.observer.valid(name, d.node_id, fr.data):
            # a corrupt, repeated, replayed or other-session frame: recorded, never used
            self.bad_frames += 1
            return
        if name == "Heartbeat":
            self.rejected_by_node[d.node_id] = int(s["RejectedFrames"])
        elif name == "TorqueSetpoint":
            self._setpoint(d.node_id, s, fr.log_time_ns)
        elif name == "EncoderFeedback":
            self._encoder(s, fr.log_time_ns)
        elif name == "MotorCommand":
            self._command(s)
        elif name == "PlantTruth":
            if self.have_setpoint and self.last_tick is not None and not self._after_end(self.last_tick * self.dt):
                self.truth.add(self.last_tick, (self.last_tick * self.dt, float(s["TauSTrue"]), self.tau_d,
                                                float(s["TauExt"])))
        elif name == "DriverTelemetry" and self.have_setpoint:
            t = self.last_tick * self.dt if self.last_tick is not None else (fr.log_time_ns - self.t0_ns) * 1e-9
            if not self._after_end(t):
                self.tele.add(-1 if self.last_tick is None else self.last_tick,
                              (t, float(s["TauS"]), float(s["V"]), self.tau_d))

    def _after_end(self, t_s: float) -> bool:
        # a row from the profile's duration on (dropped now: the chunks would drop it anyway)
        return self.tick0 is not None and t_s - self.tick0 * self.dt >= self.end_s

    def _setpoint(self, node_id: int, s: dict[str, Any], log_time_ns: int) -> None:
        # the stream index: the setpoint's frame count in its session (the bench sends setpoint k
        # as frame k), which its 12-bit freshness binds into the CRC the observer checked
        self.tau_d = tau_d = float(s["TauD"])
        self.sp3 = (tau_d, float(s["TauDDot"]), float(s["TauDDdot"]))
        self.sp.add(self.observer.freshness_of("TorqueSetpoint", node_id) or 0, self.sp3, self.n_enc,
                    self.n_kept)
        self.sp_at = None if self.last_tick is None else self.last_tick + 1
        if not self.have_setpoint:
            self.t0_ns = log_time_ns
        self.have_setpoint = True

    def _encoder(self, s: dict[str, Any], log_ns: int) -> None:
        seq = int(s["Seq"])
        tick = _unwrap16(self.last_tick, seq)
        self.last_tick = tick
        self.tick_of_seq[seq] = tick
        command = self.early.pop(seq, None) if self.early else None
        if command is not None:
            self.cmd_ticks.add(tick)
        if not self.have_setpoint:
            return
        if self.tick0 is None:
            self.tick0 = tick
        self.n_enc += 1
        if (tick - self.tick0) * self.dt >= self.end_s:
            return  # after the profile's duration (shutdown): not a sample
        self.n_kept += 1
        self.sp.kept(self.n_kept)
        if self.ffm:
            if self.sp_at is None:
                self.sp_at = tick
            tau_d = tau_d_in_effect(*self.sp3, min(max(tick - self.sp_at, 0), self.ffm), self.rate_hz)
        else:
            tau_d = self.tau_d
        th = theta_delta_from_counts(int(s["MotorCounts"]), int(s["JointCounts"]), self.counts_per_rev)
        self.pending.add(tick, tau_d, self.k_nm_per_rad * th, (tick - 1) in self.cmd_ticks, command, log_ns)

    def _command(self, s: dict[str, Any]) -> None:
        seq = int(s["EchoSeq"])
        value = (float(s["TauM"]), bool(s["Active"]), bool(s["Saturated"]))
        tick = self.tick_of_seq.get(seq)
        if tick is None:
            # The host-local bus may hand the recorder a command before the encoder frame it
            # answers (two senders, two CPUs): keep it until that frame shows up.
            self.early[seq] = value
            return
        self.cmd_ticks.add(tick)
        if len(self.cmd_ticks) > 8192:  # only the previous tick is ever asked for, when the next one comes
            self.cmd_ticks = {t for t in self.cmd_ticks if t > tick - 4096}
        self.pending.command(tick, value)

    def ready(self) -> bool:
        """A chunk's samples can no longer get a command, nor (lockstep) a setpoint they need."""
        if len(self.pending) < self.chunk + self.lag:
            return False
        if self.period is None:
            return True
        last = self.pending.ticks[self.chunk - 1] - self.tick0
        return self.sp.count > last // self.period

    def emit(self, final: bool) -> RunSeries:
        """The next chunk (see :func:`iter_series`); ``final``: the run's last, after every sample."""
        n = 0 if final else min(self.chunk, len(self.pending))
        ticks, tau_d, tau_s, tau_m, flags, log_ns = self.pending.pop(n) if n else (np.zeros(0, np.int64), *(
            np.zeros(0) for _ in range(3)), np.zeros(0, np.uint8), np.zeros(0, np.int64))
        tick0 = self.tick0 if self.tick0 is not None else 0
        dt = self.dt
        if self.tick0 is None and final:  # no encoder frame: the driver's telemetry is the series
            return self._telemetry_chunk(self.truth.pop_upto(None), self.tele.pop_upto(None))
        last = int(ticks[-1]) if ticks.size else (None if final else tick0 - 1)
        tr, te = self.truth.pop_upto(last), self.tele.pop_upto(last)
        t_first = tick0 * dt
        tr = tr[tr[:, 0] - t_first < self.end_s]
        te = te[te[:, 0] - t_first < self.end_s]
        if self.period and ticks.size:
            tau_d = self.sp.in_effect(ticks - tick0, self.period, self.ffm, self.rate_hz)
        if self.period and tr.size:
            tr[:, 2] = self.sp.in_effect(np.round(tr[:, 0] / dt - tick0).astype(np.int64), self.period,
                                         self.ffm, self.rate_hz)
        if self.period:
            self.sp.forget_before(int(min(ticks[-1] if ticks.size else tick0, self.last_tick or 0) - tick0)
                                  // self.period - 1)
        prev = (flags & 4) != 0
        misses = int(np.sum(~prev)) - (1 if self.first_kept and prev.size and not prev[0] else 0)
        if prev.size:
            self.first_kept = False
        sp_k, sp_v = self.sp.take_in()
        return RunSeries(
            t_s=(ticks - tick0) * dt, tau_d_nm=tau_d, tau_s_nm=tau_s, tau_m_nm=tau_m, active=(flags & 1) != 0,
            saturated=(flags & 2) != 0, truth_t_s=tr[:, 0] - t_first, truth_tau_s_nm=tr[:, 1],
            truth_tau_d_nm=tr[:, 2], truth_tau_ext_nm=tr[:, 3], telemetry_t_s=te[:, 0] - t_first,
            telemetry_tau_s_nm=te[:, 1], telemetry_v=te[:, 2], commands_without_encoder=len(self.early),
            bad_frames=self.bad_frames, rejected_by_node=dict(self.rejected_by_node), source="encoders",
            setpoint_index=sp_k, setpoint_tau_d_nm=sp_v, tick0=tick0, order_misses=misses, log_ns=log_ns)

    def _telemetry_chunk(self, tr: np.ndarray, te: np.ndarray) -> RunSeries:
        te, tr = te[te[:, 0] < self.end_s], tr[tr[:, 0] < self.end_s]
        t_s = te[:, 0]
        sp_k, sp_v = self.sp.take_in()
        return RunSeries(
            t_s=t_s, tau_d_nm=te[:, 3], tau_s_nm=te[:, 1], tau_m_nm=np.full(t_s.shape, math.nan),
            active=np.zeros(t_s.shape, bool), saturated=np.zeros(t_s.shape, bool), truth_t_s=tr[:, 0],
            truth_tau_s_nm=tr[:, 1], truth_tau_d_nm=tr[:, 2], truth_tau_ext_nm=tr[:, 3], telemetry_t_s=t_s,
            telemetry_tau_s_nm=te[:, 1], telemetry_v=te[:, 2], commands_without_encoder=len(self.early),
            bad_frames=self.bad_frames, rejected_by_node=dict(self.rejected_by_node), source="telemetry",
            setpoint_index=sp_k, setpoint_tau_d_nm=sp_v, tick0=0, order_misses=0)


class _Setpoints:
    """The valid setpoints by arrival: those a lockstep run's ticks still need (value and derivatives),
    and the (stream index, TauD) of each once it is known to have arrived within the profile."""

    def __init__(self) -> None:
        self.count = 0  # setpoints received
        self.base = 0  # arrival index of values[0]
        self.values: list[tuple[float, float, float]] = []
        self.waiting: list[tuple[int, int, float]] = []  # (encoder ticks before it, index, TauD)
        self.inside_k = array("q")
        self.inside_v = array("d")
        self.n_kept = 0

    def add(self, index: int, sp3: tuple[float, float, float], n_enc: int, n_kept: int) -> None:
        self.count += 1
        self.values.append(sp3)
        # within the profile when it came before the last sample's encoder frame (or before any)
        if n_enc == 0 or n_enc < n_kept:
            self.inside_k.append(index)
            self.inside_v.append(sp3[0])
        else:
            self.waiting.append((n_enc, index, sp3[0]))

    def kept(self, n_kept: int) -> None:
        """One more sample: the setpoints that came before it are within the profile."""
        while self.waiting and self.waiting[0][0] < n_kept:
            _, k, v = self.waiting.pop(0)
            self.inside_k.append(k)
            self.inside_v.append(v)

    def take_in(self) -> tuple[np.ndarray, np.ndarray]:
        """The setpoints known to be within the profile since the last call."""
        k, v = np.array(self.inside_k, dtype=np.int64), np.array(self.inside_v, dtype=np.float64)
        self.inside_k, self.inside_v = array("q"), array("d")
        return k, v

    def in_effect(self, tk: np.ndarray, m: int, ffm: int | None, rate_hz: float) -> np.ndarray:
        """tau_d in effect at ticks ``tk`` (from the first sample) when setpoint k holds for ticks
        [k*m, (k+1)*m)."""
        k = np.maximum(np.minimum(tk // m, self.count - 1), 0) - self.base
        vals = np.asarray(self.values, dtype=float).reshape(-1, 3)
        if np.any(k < 0):
            raise ProtocolError(f"series: setpoint {int(np.min(k)) + self.base} needed after it was dropped")
        if not ffm:
            return vals[k, 0]
        age = np.minimum(np.maximum(tk - (k + self.base) * m, 0), ffm)
        return tau_d_in_effect(vals[k, 0], vals[k, 1], vals[k, 2], age, rate_hz)

    def forget_before(self, k: int) -> None:
        """Drop the values of setpoints before arrival index ``k`` (no sample needs them any more),
        keeping the last one (it holds to the end)."""
        drop = min(k - self.base, len(self.values) - 1)
        if drop > 0:
            del self.values[:drop]
            self.base += drop
