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


class _Commands:
    """The recorded motor commands by tick, in compact arrays (a run of any length fits), and a bitmap
    of the ticks that have one. A later command for a tick replaces an earlier one."""

    def __init__(self) -> None:
        self.ticks = array("q")
        self.tau = array("d")
        self.flags = bytearray()  # bit 0 active, bit 1 saturated
        self.seen = bytearray()

    def put(self, tick: int, value: tuple[float, bool, bool]) -> None:
        self.ticks.append(tick)
        self.tau.append(value[0])
        self.flags.append(int(value[1]) | int(value[2]) << 1)
        if tick >= 0:
            if tick >= len(self.seen):
                self.seen.extend(bytes(tick - len(self.seen) + 65536))
            self.seen[tick] = 1

    def __contains__(self, tick: int) -> bool:
        return 0 <= tick < len(self.seen) and self.seen[tick] == 1

    def lookup(self, ticks: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """tau_m (NaN where none), active, saturated of the command answering each of ``ticks``."""
        tau_m = np.full(ticks.shape, math.nan)
        active = np.zeros(ticks.shape, bool)
        sat = np.zeros(ticks.shape, bool)
        if not len(self.ticks) or not ticks.size:
            return tau_m, active, sat
        ct = np.frombuffer(self.ticks, dtype=np.int64)
        order = np.argsort(ticks, kind="stable")
        st = ticks[order]
        pos = np.searchsorted(st, ct)
        ok = pos < st.size
        ok[ok] = st[pos[ok]] == ct[ok]
        idx = order[pos[ok]]
        flags = np.frombuffer(self.flags, dtype=np.uint8)[ok]
        tau_m[idx] = np.frombuffer(self.tau, dtype=np.float64)[ok]
        active[idx] = (flags & 1) != 0
        sat[idx] = (flags & 2) != 0
        return tau_m, active, sat


def _unwrap16(prev: int | None, seq: int) -> int:
    if prev is None:
        return seq
    delta = (seq - prev) & 0xFFFF
    if delta >= 0x8000:
        delta -= 0x10000
    return prev + delta


def extract_series(rec: Recording, codec, *, rate_hz: float, k_nm_per_rad: float, counts_per_rev: int,
                   duration_s: float = math.inf, setpoint_period_ticks: int | None = None,
                   feedforward_period_ticks: int | None = None) -> RunSeries:
    """Walk the recorded frames and build the run's per-tick series.

    Time zero is the first encoder tick after the first valid setpoint (the profile's t = 0); samples
    from before it (setup) and from ``duration_s`` on (shutdown) are left out.

    ``setpoint_period_ticks`` (offline and lockstep runs): setpoint k is in effect for ticks
    [k*m, (k+1)*m), as the lockstep gate guarantees the driver saw it, whatever order two senders'
    frames reached the recorder in. Without it (realtime) the recording's order decides.

    ``feedforward_period_ticks`` (the setpoint period, when the driver runs with feedforward): tau_d
    in effect is the setpoint extrapolated over the ticks since it arrived (at most this many), as the
    driver tracks it (:func:`tau_d_in_effect`); without it, the setpoint's value held.
    """
    walk = _FrameWalk(codec, rate_hz=rate_hz, k_nm_per_rad=k_nm_per_rad, counts_per_rev=counts_per_rev,
                      ffm=feedforward_period_ticks)
    walk.run(rec.frames)
    return walk.series(duration_s, setpoint_period_ticks)


class _FrameWalk:
    """One pass over a recording's frames in arrival order, kept in compact arrays (a long run's series
    must not cost hundreds of bytes a tick); :meth:`series` turns them into a :class:`RunSeries`."""

    def __init__(self, codec: Any, *, rate_hz: float, k_nm_per_rad: float, counts_per_rev: int,
                 ffm: int | None) -> None:
        self.codec, self.rate_hz, self.dt = codec, rate_hz, 1.0 / rate_hz
        self.k_nm_per_rad, self.counts_per_rev, self.ffm = k_nm_per_rad, counts_per_rev, ffm
        self.observer = SessionObserver(codec)
        self.tau_d = 0.0
        self.have_setpoint = False
        self.tick_of_seq: dict[int, int] = {}
        self.enc_ticks = array("q")
        self.enc_tau_d = array("d")
        self.enc_tau_s = array("d")
        self.enc_prev_seen = bytearray()
        self.cmd = _Commands()
        self.truth = array("d")  # (t, tau_s true, tau_d, tau_ext) per PlantTruth frame
        self.tele = array("d")  # (t, tau_s, V, tau_d) per DriverTelemetry frame
        self.last_tick: int | None = None
        self.early: dict[int, tuple[float, bool, bool]] = {}
        self.sp_values: list[float] = []
        self.sp_dots: list[tuple[float, float]] = []
        self.sp3 = (0.0, 0.0, 0.0)
        self.sp_at: int | None = None  # the tick at which the setpoint in effect arrived
        self.sp_index: list[int] = []
        self.sp_tick: list[int] = []  # encoder ticks seen before each setpoint (its tick is the next one)
        self.bad_frames = 0
        self.rejected_by_node: dict[int, int] = {}
        self.t0_ns = 0

    def run(self, frames: Any) -> None:
        """Take every frame that decodes and passes its receiver's checks (the others count as bad)."""
        for fr in frames:
            try:
                d = self.codec.decode(fr.arbitration_id, fr.data)
            except ProtocolError:
                continue
            name, s = d.name, d.signals
            if not self.observer.valid(name, d.node_id, fr.data):
                # a corrupt, repeated, replayed or other-session frame: recorded, never used
                self.bad_frames += 1
                continue
            if name == "Heartbeat":
                self.rejected_by_node[d.node_id] = int(s["RejectedFrames"])
            elif name == "TorqueSetpoint":
                self._setpoint(d.node_id, s, fr.log_time_ns)
            elif name == "EncoderFeedback":
                self._encoder(s)
            elif name == "MotorCommand":
                self._command(s)
            elif name == "PlantTruth":
                if self.have_setpoint and self.last_tick is not None:
                    self.truth.extend((self.last_tick * self.dt, float(s["TauSTrue"]), self.tau_d,
                                       float(s["TauExt"])))
            elif name == "DriverTelemetry" and self.have_setpoint:
                t = self.last_tick * self.dt if self.last_tick is not None else (fr.log_time_ns - self.t0_ns) * 1e-9
                self.tele.extend((t, float(s["TauS"]), float(s["V"]), self.tau_d))

    def _setpoint(self, node_id: int, s: dict[str, Any], log_time_ns: int) -> None:
        # the stream index: the setpoint's frame count in its session (the bench sends setpoint k
        # as frame k), which its 12-bit freshness binds into the CRC the observer checked
        self.tau_d = tau_d = float(s["TauD"])
        self.sp_index.append(self.observer.freshness_of("TorqueSetpoint", node_id) or 0)
        self.sp_values.append(tau_d)
        self.sp_tick.append(len(self.enc_ticks))
        self.sp3 = (tau_d, float(s["TauDDot"]), float(s["TauDDdot"]))
        self.sp_dots.append(self.sp3[1:])
        self.sp_at = None if self.last_tick is None else self.last_tick + 1
        if not self.have_setpoint:
            self.t0_ns = log_time_ns
        self.have_setpoint = True

    def _encoder(self, s: dict[str, Any]) -> None:
        seq = int(s["Seq"])
        tick = _unwrap16(self.last_tick, seq)
        self.last_tick = tick
        self.tick_of_seq[seq] = tick
        if self.early:
            value = self.early.pop(seq, None)
            if value is not None:
                self.cmd.put(tick, value)
        if not self.have_setpoint:
            return
        self.enc_prev_seen.append((tick - 1) in self.cmd)  # bool -> 0/1
        self.enc_ticks.append(tick)
        if self.ffm:
            if self.sp_at is None:
                self.sp_at = tick
            self.enc_tau_d.append(tau_d_in_effect(*self.sp3, min(max(tick - self.sp_at, 0), self.ffm), self.rate_hz))
        else:
            self.enc_tau_d.append(self.tau_d)
        th = theta_delta_from_counts(int(s["MotorCounts"]), int(s["JointCounts"]), self.counts_per_rev)
        self.enc_tau_s.append(self.k_nm_per_rad * th)

    def _command(self, s: dict[str, Any]) -> None:
        seq = int(s["EchoSeq"])
        value = (float(s["TauM"]), bool(s["Active"]), bool(s["Saturated"]))
        tick = self.tick_of_seq.get(seq)
        if tick is None:
            # The host-local bus may hand the recorder a command before the encoder frame it
            # answers (two senders, two CPUs): keep it until that frame shows up.
            self.early[seq] = value
            return
        self.cmd.put(tick, value)

    def _per_tick(self) -> tuple[np.ndarray, str, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                 np.ndarray]:
        """ticks (from 0), source, t_s, tau_s, tau_d, tau_m, active, saturated."""
        abs_ticks = np.frombuffer(self.enc_ticks, dtype=np.int64) if len(self.enc_ticks) else np.zeros(0, np.int64)
        if abs_ticks.size:
            ticks = abs_ticks - abs_ticks[0]
            tau_m, active, sat = self.cmd.lookup(abs_ticks)
            return (ticks, "encoders", ticks * self.dt, np.frombuffer(self.enc_tau_s, dtype=np.float64),
                    np.frombuffer(self.enc_tau_d, dtype=np.float64), tau_m, active, sat)
        te0 = np.asarray(self.tele, dtype=float).reshape(-1, 4)
        t_s = te0[:, 0].copy()
        return (abs_ticks, "telemetry", t_s, te0[:, 1].copy(), te0[:, 3].copy(), np.full(t_s.shape, math.nan),
                np.zeros(t_s.shape, bool), np.zeros(t_s.shape, bool))

    def _in_effect(self, tk: np.ndarray, m: int) -> np.ndarray:
        """tau_d in effect at ticks ``tk`` when setpoint k holds for ticks [k*m, (k+1)*m)."""
        sp = np.asarray(self.sp_values)
        spd = np.asarray(self.sp_dots, dtype=float).reshape(-1, 2)
        k = np.maximum(np.minimum(tk // m, sp.size - 1), 0)
        if not self.ffm:
            return sp[k]
        return tau_d_in_effect(sp[k], spd[k, 0], spd[k, 1], np.minimum(np.maximum(tk - k * m, 0), self.ffm),
                               self.rate_hz)

    def series(self, duration_s: float, setpoint_period_ticks: int | None) -> RunSeries:
        """The walked frames as a :class:`RunSeries` trimmed to ``duration_s`` (see :func:`extract_series`)."""
        dt, enc_ticks = self.dt, self.enc_ticks
        ticks, source, t_s, tau_s, tau_d_arr, tau_m, active, sat = self._per_tick()
        tr = np.asarray(self.truth, dtype=float).reshape(-1, 4)
        if setpoint_period_ticks and ticks.size and self.sp_values:
            tau_d_arr = self._in_effect(ticks, setpoint_period_ticks)
            if tr.size:
                tr[:, 2] = self._in_effect(np.round(tr[:, 0] / dt - enc_ticks[0]).astype(np.int64),
                                           setpoint_period_ticks)
        te = np.asarray(self.tele, dtype=float).reshape(-1, 4)
        # setpoints that arrived within the profile's duration (before tick index n_keep of the kept ticks)
        n_keep = int(np.sum(t_s < duration_s - 0.5 * dt))
        sp_in = np.asarray(self.sp_tick, dtype=np.int64) < max(n_keep, 1)
        t_first = enc_ticks[0] * dt if enc_ticks else 0.0
        keep = t_s < duration_s - 0.5 * dt
        prev_seen = (np.frombuffer(self.enc_prev_seen, dtype=np.uint8)[keep] != 0) if ticks.size else np.zeros(0, bool)
        t_s, tau_s, tau_d_arr, tau_m, active, sat = (a[keep] for a in (t_s, tau_s, tau_d_arr, tau_m, active, sat))
        tr = tr[tr[:, 0] - t_first < duration_s - 0.5 * dt]
        te = te[te[:, 0] - t_first < duration_s - 0.5 * dt]
        return RunSeries(
            t_s=t_s, tau_d_nm=tau_d_arr, tau_s_nm=tau_s, tau_m_nm=tau_m, active=active, saturated=sat,
            truth_t_s=tr[:, 0] - t_first, truth_tau_s_nm=tr[:, 1], truth_tau_d_nm=tr[:, 2],
            truth_tau_ext_nm=tr[:, 3], telemetry_t_s=te[:, 0] - t_first, telemetry_tau_s_nm=te[:, 1],
            telemetry_v=te[:, 2], commands_without_encoder=len(self.early), bad_frames=self.bad_frames,
            rejected_by_node=self.rejected_by_node, source=source,
            setpoint_index=np.asarray(self.sp_index, dtype=np.int64)[sp_in],
            setpoint_tau_d_nm=np.asarray(self.sp_values, dtype=float)[sp_in],
            tick0=int(enc_ticks[0]) if enc_ticks else 0,
            order_misses=int(np.sum(~prev_seen[1:])) if prev_seen.size > 1 else 0,
        )
