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
    ffm = feedforward_period_ticks
    dt = 1.0 / rate_hz
    tau_d = 0.0
    have_setpoint = False
    tick_of_seq: dict[int, int] = {}
    # per-tick values in compact arrays: a long run's series must not cost hundreds of bytes a tick
    enc_ticks = array("q")
    enc_tau_d = array("d")
    enc_tau_s = array("d")
    enc_prev_seen = bytearray()
    cmd = _Commands()
    truth = array("d")  # (t, tau_s true, tau_d, tau_ext) per PlantTruth frame
    tele = array("d")  # (t, tau_s, V, tau_d) per DriverTelemetry frame
    last_tick: int | None = None
    early: dict[int, tuple[float, bool, bool]] = {}
    sp_values: list[float] = []
    sp_dots: list[tuple[float, float]] = []
    sp3 = (0.0, 0.0, 0.0)
    sp_at: int | None = None  # the tick at which the setpoint in effect arrived
    sp_index: list[int] = []
    sp_k = 0
    sp_tick: list[int] = []  # encoder ticks seen before each setpoint (its tick is the next one)
    bad_frames = 0
    rejected_by_node: dict[int, int] = {}
    observer = SessionObserver(codec)
    t0_ns = 0
    for fr in rec.frames:
        try:
            d = codec.decode(fr.arbitration_id, fr.data)
        except ProtocolError:
            continue
        name, s = d.name, d.signals
        if not observer.valid(name, d.node_id, fr.data):
            # a corrupt, repeated, replayed or other-session frame: recorded, never used
            bad_frames += 1
            continue
        if name == "Heartbeat":
            rejected_by_node[d.node_id] = int(s["RejectedFrames"])
            continue
        if name == "TorqueSetpoint":
            # the stream index: the setpoint's frame count in its session (the bench sends setpoint k
            # as frame k), which its 12-bit freshness binds into the CRC the observer checked
            sp_k = observer.freshness_of(name, d.node_id) or 0
            tau_d = float(s["TauD"])
            sp_index.append(sp_k)
            sp_values.append(tau_d)
            sp_tick.append(len(enc_ticks))
            sp3 = (tau_d, float(s["TauDDot"]), float(s["TauDDdot"]))
            sp_dots.append(sp3[1:])
            sp_at = None if last_tick is None else last_tick + 1
            if not have_setpoint:
                t0_ns = fr.log_time_ns
            have_setpoint = True
        elif name == "EncoderFeedback":
            tick = _unwrap16(last_tick, int(s["Seq"]))
            last_tick = tick
            tick_of_seq[int(s["Seq"])] = tick
            if early:
                value = early.pop(int(s["Seq"]), None)
                if value is not None:
                    cmd.put(tick, value)
            if not have_setpoint:
                continue
            enc_prev_seen.append((tick - 1) in cmd)  # bool -> 0/1
            enc_ticks.append(tick)
            if ffm:
                if sp_at is None:
                    sp_at = tick
                enc_tau_d.append(tau_d_in_effect(*sp3, min(max(tick - sp_at, 0), ffm), rate_hz))
            else:
                enc_tau_d.append(tau_d)
            th = theta_delta_from_counts(int(s["MotorCounts"]), int(s["JointCounts"]), counts_per_rev)
            enc_tau_s.append(k_nm_per_rad * th)
        elif name == "MotorCommand":
            seq = int(s["EchoSeq"])
            value = (float(s["TauM"]), bool(s["Active"]), bool(s["Saturated"]))
            tick = tick_of_seq.get(seq)
            if tick is None:
                # The host-local bus may hand the recorder a command before the encoder frame it
                # answers (two senders, two CPUs): keep it until that frame shows up.
                early[seq] = value
                continue
            cmd.put(tick, value)
        elif name == "PlantTruth":
            if not have_setpoint or last_tick is None:
                continue
            t = last_tick * dt
            truth.extend((t, float(s["TauSTrue"]), tau_d if have_setpoint else math.nan, float(s["TauExt"])))
        elif name == "DriverTelemetry":
            if not have_setpoint:
                continue
            if last_tick is not None:
                t = last_tick * dt
            else:
                t = (fr.log_time_ns - t0_ns) * 1e-9
            tele.extend((t, float(s["TauS"]), float(s["V"]), tau_d if have_setpoint else math.nan))
    abs_ticks = np.frombuffer(enc_ticks, dtype=np.int64) if len(enc_ticks) else np.zeros(0, np.int64)
    ticks = abs_ticks
    if ticks.size:
        ticks = ticks - ticks[0]
        tau_m, active, sat = cmd.lookup(abs_ticks)
        source = "encoders"
        t_s = ticks * dt
        tau_s = np.frombuffer(enc_tau_s, dtype=np.float64)
        tau_d_arr = np.frombuffer(enc_tau_d, dtype=np.float64)
    else:
        source = "telemetry"
        te0 = np.asarray(tele, dtype=float).reshape(-1, 4)
        t_s, tau_s, tau_d_arr = te0[:, 0].copy(), te0[:, 1].copy(), te0[:, 3].copy()
        tau_m = np.full(t_s.shape, math.nan)
        active = np.zeros(t_s.shape, bool)
        sat = np.zeros(t_s.shape, bool)
    tr = np.asarray(truth, dtype=float).reshape(-1, 4)
    if setpoint_period_ticks and ticks.size and sp_values:
        sp = np.asarray(sp_values)
        spd = np.asarray(sp_dots, dtype=float).reshape(-1, 2)
        m = setpoint_period_ticks

        def in_effect(tk: np.ndarray) -> np.ndarray:
            k = np.maximum(np.minimum(tk // m, sp.size - 1), 0)
            if not ffm:
                return sp[k]
            return tau_d_in_effect(sp[k], spd[k, 0], spd[k, 1], np.minimum(np.maximum(tk - k * m, 0), ffm), rate_hz)

        tau_d_arr = in_effect(ticks)
        if tr.size:
            tr[:, 2] = in_effect(np.round(tr[:, 0] / dt - enc_ticks[0]).astype(np.int64))
    te = np.asarray(tele, dtype=float).reshape(-1, 4)
    # setpoints that arrived within the profile's duration (before tick index n_keep of the kept ticks)
    n_keep = int(np.sum(t_s < duration_s - 0.5 * dt))
    sp_in = np.asarray(sp_tick, dtype=np.int64) < max(n_keep, 1)
    t_first = enc_ticks[0] * dt if enc_ticks else 0.0
    keep = t_s < duration_s - 0.5 * dt
    prev_seen = (np.frombuffer(enc_prev_seen, dtype=np.uint8)[keep] != 0) if ticks.size else np.zeros(0, bool)
    t_s, tau_s, tau_d_arr, tau_m, active, sat = (a[keep] for a in (t_s, tau_s, tau_d_arr, tau_m, active, sat))
    tr = tr[tr[:, 0] - t_first < duration_s - 0.5 * dt]
    te = te[te[:, 0] - t_first < duration_s - 0.5 * dt]
    return RunSeries(
        t_s=t_s,
        tau_d_nm=tau_d_arr,
        tau_s_nm=tau_s,
        tau_m_nm=tau_m,
        active=active,
        saturated=sat,
        truth_t_s=tr[:, 0] - t_first,
        truth_tau_s_nm=tr[:, 1],
        truth_tau_d_nm=tr[:, 2],
        truth_tau_ext_nm=tr[:, 3],
        telemetry_t_s=te[:, 0] - t_first,
        telemetry_tau_s_nm=te[:, 1],
        telemetry_v=te[:, 2],
        commands_without_encoder=len(early),
        bad_frames=bad_frames,
        rejected_by_node=rejected_by_node,
        source=source,
        setpoint_index=np.asarray(sp_index, dtype=np.int64)[sp_in],
        setpoint_tau_d_nm=np.asarray(sp_values, dtype=float)[sp_in],
        tick0=int(enc_ticks[0]) if enc_ticks else 0,
        order_misses=int(np.sum(~prev_seen[1:])) if prev_seen.size > 1 else 0,
    )
