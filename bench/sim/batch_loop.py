"""The tick loop of one batch chunk: the driver's and the plant's own per-tick code on ``(n_runs,)`` arrays.

Per tick n (t_n = n * dt), as ``bench.sim.offline.run_sequence`` puts it on the bus:

1. the setpoint in effect: the one of period n // m (or the last one that reached the driver, for a
   transformed stream) and the ticks since it arrived;
2. the plant's encoder counts of the state at t_n (:class:`plant_emulator.encoders.EncoderBatch`: each
   run's seeded noise stream) and, every ``truth_decimation`` ticks, its truth
   (:func:`plant_emulator.core.truth_torques`);
3. the driver's tick, :meth:`bench.driver.law.TorqueLaw.step` (rate estimate, setpoint in effect,
   controller, clamp), built from the :class:`DriverConfig` each driver holds after the ParamSet
   frames; the command quantized as the MotorCommand frame carries it;
4. the plant integrates the tick with the command of tick n - d held
   (:func:`plant_emulator.core.integrate`, ``d = transport_delay_ticks``, 0 N m before the first).

Nothing here re-implements a node: the driver's and the plant's arithmetic is theirs, on arrays.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from bench.control import count_difference, deflection_of_difference
from bench.driver.core import DriverConfig
from bench.driver.law import TorqueLaw
from bench.driver.params import configure, delivered
from bench.errors import ConfigError
from bench.profiles import Profile
from bench.protocol import Codec
from plant_emulator.core import integrate, truth_torques
from plant_emulator.disturbances import DisturbanceSet
from plant_emulator.encoders import EncoderBatch
from plant_emulator.models import equilibrium_state, model_for, rig_params

ACTIVE, SATURATED = 1, 2


@dataclass
class Records:
    """Compact per-tick records of a set of runs (time-major: axis 0 is the tick)."""

    dcounts: np.ndarray    # int32 (n_ticks, n): motor - joint counts, wrapped to [-cpr/2, cpr/2)
    tau_m_raw: np.ndarray  # int16 (n_ticks, n): MotorCommand TauM raw
    flags: np.ndarray      # uint8 (n_ticks, n): bit 0 active, bit 1 saturated
    truth_tau_s_raw: np.ndarray    # int16 (n_truth, n)
    truth_tau_ext_raw: np.ndarray  # int16 (n_truth, n)
    tele_tau_s_raw: np.ndarray | None = None  # int16 (n_tele, n)
    tele_v: np.ndarray | None = None          # float32 (n_tele, n)


@dataclass(frozen=True)
class Stream:
    """One run's setpoint stream as the driver sees it (only for runs whose stream is transformed)."""

    sent: np.ndarray      # (n_sp, 3): what the bench sent for setpoint k (TauD, TauDDot, TauDDdot decoded)
    received: np.ndarray  # (n_sp,) bool: setpoint k reached the driver
    held: np.ndarray      # (n_sp, 3): the setpoint the driver holds during setpoint period k
    held_tick: np.ndarray  # (n_sp,) int64: the tick at which that held setpoint arrived


def driver_configs(profiles: list[Profile]) -> list[DriverConfig]:
    """What each run's driver holds after the bench's ParamSet frames (the offline run's DriverCore)."""
    return [configure(DriverConfig(control_rate_hz=p.controller.rate_hz), delivered(p)) for p in profiles]


class _GroupedDisturbance:
    """Disturbance torque for runs grouped by identical disturbance lists (vectorised per group)."""

    def __init__(self, groups: list[tuple[np.ndarray, DisturbanceSet]]) -> None:
        self.groups = groups

    def torque(self, t: float, q: Any, q_dot: Any) -> np.ndarray:
        out = np.zeros(np.shape(q))
        for idx, ds in self.groups:
            out[idx] = ds.torque(t, q[idx], q_dot[idx])
        return out

    __call__ = torque


def _disturbance(profiles: list[Profile]) -> Any:
    keys: dict[str, list[int]] = {}
    for i, p in enumerate(profiles):
        keys.setdefault(repr(tuple(d.as_mapping() for d in p.disturbances)), []).append(i)
    groups = []
    for idx in keys.values():
        p = profiles[idx[0]]
        ds = DisturbanceSet.from_specs(list(p.disturbances), p.duration_s)
        if not ds.is_empty:
            groups.append((np.asarray(idx), ds))
    if not groups:
        return None
    if len(groups) == 1 and groups[0][0].size == len(profiles):
        return groups[0][1]
    return _GroupedDisturbance(groups)


class _Rigs:
    """The plants of a chunk: one state column per run, the plant's own model, encoders and step."""

    def __init__(self, codec: Codec, profiles: list[Profile]) -> None:
        p0 = profiles[0]
        self.n = n = len(profiles)
        self.params = rig_params([p.rig for p in profiles])
        self.f = model_for(self.params)
        self.weighted = p0.rig.kind == "weighted_link"
        self.x = np.stack([np.asarray(equilibrium_state(rig_params(p.rig), p.rig.initial_spring_torque_nm),
                                      dtype=float) for p in profiles], axis=1)  # each as its PlantCore
        self.dist = _disturbance(profiles)
        self.dt_s, self.substeps = p0.controller.dt_s, p0.rig.substeps
        self.delays = np.array([p.controller.transport_delay_ticks for p in profiles], dtype=np.int64)
        self.max_d = int(self.delays.max())
        self._hist = np.zeros((self.max_d + 1, n)) if self.max_d else None
        self._cols = np.arange(n)
        enc = [p.rig.encoders for p in profiles]
        cpr, ticks = enc[0].counts_per_rev, p0.n_ticks
        self.motor = EncoderBatch(cpr, [e.motor_noise_counts for e in enc], [2 * e.seed for e in enc], ticks)
        self.joint = EncoderBatch(cpr, [e.joint_noise_counts for e in enc], [2 * e.seed + 1 for e in enc], ticks)
        self.zeros = np.zeros(n)
        fixed = not self.weighted and not self.joint.sigma.any()
        self._joint_fixed = self.joint.counts(self.zeros, 0) if fixed else None  # a locked joint, no noise
        self.truth_limit = codec.symmetric_limit("PlantTruth", "TauSTrue")
        self.diverged = np.zeros(n, bool)

    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        return (self.x[0], self.x[1]) if self.weighted else (self.zeros, self.zeros)

    def counts(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Motor and joint encoder counts of tick ``n``."""
        mc = self.motor.counts(self.x[2 if self.weighted else 0], n)
        jc = self._joint_fixed if self._joint_fixed is not None else self.joint.counts(self.joint_state()[0], n)
        return mc, jc

    def truth(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        q, q_dot = self.joint_state()
        ext = self.dist.torque(t, q, q_dot) if self.dist is not None else self.zeros
        return truth_torques(self.x, self.params, ext, self.truth_limit)

    def advance(self, n: int, tau_cmd: np.ndarray) -> None:
        """Integrate tick ``n`` with the command of tick ``n - d`` held (0 N m before the first)."""
        h = self._hist
        if h is not None:
            h[n % (self.max_d + 1)] = tau_cmd
            d = self.delays
            tau_cmd = np.where(d <= n, h[(n - d) % (self.max_d + 1), self._cols], 0.0)
        t = n * self.dt_s
        self.x = integrate(self.f, t, self.x, tau_cmd, self.params, (n + 1) * self.dt_s - t, self.dt_s,
                           self.substeps, self.dist)
        bad = ~np.all(np.isfinite(self.x), axis=0)
        if bad.any():  # an unstable parameter set: marked, carried on with a zero state
            self.diverged |= bad
            self.x[:, bad] = 0.0


class _Setpoints:
    """The setpoint each run's driver holds at a tick, and the ticks since it arrived."""

    def __init__(self, sp: np.ndarray, m: int, streams: list[Stream | None]) -> None:
        self.m = m
        self.sp = sp
        self.per_run = any(st is not None for st in streams)
        if self.per_run:  # runs with a transformed stream: per-run tables (the others hold the bench's own)
            own_tick = np.arange(sp.shape[0], dtype=np.int64) * m
            self.held = np.stack([st.held if st is not None else sp for st in streams], axis=0)
            self.held_tick = np.stack([st.held_tick if st is not None else own_tick for st in streams], axis=0)
        self.cur: tuple[Any, Any, Any] = (0.0, 0.0, 0.0)
        self.tick: Any = 0

    def at(self, n: int) -> tuple[Any, Any, Any, Any]:
        """(tau_d, tau_d_dot, tau_d_ddot, age_ticks) in effect at tick ``n`` (ticks in order)."""
        m = self.m
        if n % m == 0:  # the setpoint of this tick (read by the driver before encoder n)
            k = n // m
            if self.per_run:
                h = self.held[:, k]
                self.cur, self.tick = (h[:, 0], h[:, 1], h[:, 2]), self.held_tick[:, k]
            else:
                self.cur, self.tick = tuple(float(v) for v in self.sp[k]), k * m
        age = np.minimum(n - self.tick, m) if self.per_run else min(n - self.tick, m)
        return (*self.cur, age)


def _quantize(codec: Codec, msg: str, sig: str, v: np.ndarray) -> np.ndarray:
    """Raw integer of a scaled signal exactly as the codec encodes it (round half to even), checked."""
    sg = codec.spec(msg).by_name[sig]
    raw = np.rint(v / sg.scale) if sg.offset == 0 else np.rint((v - sg.offset) / sg.scale)
    if not np.all((raw >= sg.raw_min) & (raw <= sg.raw_max)):
        raise ConfigError(f"{msg}.{sig} out of its frame range")  # pragma: no cover - clipped before
    return raw


def _records(n_ticks: int, n: int, n_truth: int, n_tele: int | None) -> Records:
    rec = Records(dcounts=np.empty((n_ticks, n), np.int32), tau_m_raw=np.empty((n_ticks, n), np.int16),
                  flags=np.empty((n_ticks, n), np.uint8), truth_tau_s_raw=np.empty((n_truth, n), np.int16),
                  truth_tau_ext_raw=np.empty((n_truth, n), np.int16))
    if n_tele is not None:
        rec.tele_tau_s_raw = np.empty((n_tele, n), np.int16)
        rec.tele_v = np.empty((n_tele, n), np.float32)
    return rec


def simulate_chunk(codec: Codec, profiles: list[Profile], sp: np.ndarray, telemetry: bool,
                   streams: list[Stream | None]) -> tuple[Records, np.ndarray]:
    """Run the ticks of ``profiles`` (one batch chunk) together; returns their records and which diverged."""
    p0 = profiles[0]
    n_ticks, td, m = p0.n_ticks, p0.truth_decimation, p0.setpoint_decimation
    cpr = p0.rig.encoders.counts_per_rev
    law = TorqueLaw(driver_configs(profiles), codec.spec("MotorCommand").by_name["TauM"].resolution,
                    codec.signal_range("DriverTelemetry", "TauS"))
    tele_dec = p0.telemetry_decimation
    rigs = _Rigs(codec, profiles)
    setpoints = _Setpoints(sp, m, streams)
    rec = _records(n_ticks, len(profiles), (n_ticks + td - 1) // td, n_ticks // tele_dec if telemetry else None)
    sc_m = codec.spec("MotorCommand").by_name["TauM"].scale
    sc_s = codec.spec("DriverTelemetry").by_name["TauS"].scale
    dt = p0.controller.dt_s
    for n in range(n_ticks):
        tau_d, tdd, tddd, age = setpoints.at(n)
        mc, jc = rigs.counts(n)
        if n % td == 0:
            ts_true, ext = rigs.truth(n * dt)
            rec.truth_tau_s_raw[n // td] = _quantize(codec, "PlantTruth", "TauSTrue", ts_true)
            rec.truth_tau_ext_raw[n // td] = _quantize(codec, "PlantTruth", "TauExt", ext)
        dc = count_difference(mc, jc, cpr)
        rec.dcounts[n] = dc
        theta = deflection_of_difference(dc, cpr)
        res, tau_m = law.step(theta, 1, tau_d, tdd, tddd, age)
        law.applied(tau_m)  # an enabled driver with a setpoint sends what it computed
        raw = np.rint(tau_m / sc_m)
        rec.tau_m_raw[n] = raw
        rec.flags[n] = res.active.astype(np.uint8) | (res.saturated.astype(np.uint8) << 1)
        if telemetry and (n + 1) % tele_dec == 0:
            tau_s, v = law.telemetry(theta, res.V)
            rec.tele_tau_s_raw[(n + 1) // tele_dec - 1] = np.rint(tau_s / sc_s)
            rec.tele_v[(n + 1) // tele_dec - 1] = v
        rigs.advance(n, raw * sc_m)
    return rec, rigs.diverged
