"""Vectorised offline batches: N closed-loop runs of one profile with per-run overrides, at once.

:func:`run_batch` is the offline simulator (:mod:`bench.sim.offline`) vectorised over runs: the
same computation, done on numpy arrays of shape ``(n_runs,)`` instead of frames on an in-process
bus. Every quantity that crosses the bus in a single run is quantized here exactly as the DBC codec
would quantize it, and every arithmetic step is the one the single run does, in the same order, so
a batch run reproduces the recorded single run (in the tests: bit for bit, see
``tests/test_batch.py``).

Per tick n (t_n = n * dt), mirroring ``run_sequence`` / ``DriverCore._on_encoder`` / ``PlantCore``:

1. if ``n % m == 0`` the setpoint k = n/m: ``BenchFrames.setpoint_value(k)`` (t = k*m*dt, clipped to the
   frame range), encoded and decoded by the codec (TauD 0.001, TauDDot 0.01, TauDDdot 1, half to even);
2. encoder counts of the state at t_n (``Encoder.counts_batch``; noise drawn from
   ``default_rng(2*seed)`` / ``default_rng(2*seed+1)`` as per-run streams, in time blocks, which
   equals the plant's one-block draw), truth every ``truth_decimation`` ticks (quantized as PlantTruth);
3. driver: ``theta_delta`` from the counts, the rate estimator (backward difference + low-pass; the
   cutoff is whatever the RATE_CUTOFF ParamSet delivered: ``inf`` travels as float32(3e38), so the
   low-pass path with ``alpha = 1`` is used, as in the driver), ``ResClfQpBatch`` with the parameters the
   driver holds after the ParamSet frames (IEEE float32 round trip), feedforward per run, tau_m
   quantized to the MotorCommand's 0.001 N m (half to even); the driver is ENABLED from tick 0;
4. plant: the command of tick ``n - d`` (``d = transport_delay_ticks``, 0 N m before the first) held
   over the tick, RK4 (``plant_emulator.integrator.rk4_step``, batch path) with the plant's own step
   ``h_n = (n+1)*dt - n*dt`` and substeps, the disturbance set evaluated in its vectorised path.

What the batch checks instead of simulating: the driver's watchdogs and the plant's command timeout
never fire in a healthy lockstep sequence; :func:`run_batch` verifies that for each run's timeouts
(ConfigError otherwise) rather than simulating a fault. Parameters the driver would refuse
(out of range after the float32 round trip) raise ConfigError, where ``simulate`` raises RunError.
A run whose state turns non-finite (an unstable parameter set) is marked ``diverged`` (metrics NaN,
failed) and carried on with a zero state; the single run would stop with an encoding error.

Per run may differ: controller eps_inv, tau_max, model J/b/k, feedforward, rate_cutoff_hz,
transport_delay_ticks, timeouts; rig J/b/k, link parameters, initial_spring_torque_nm; encoder
seeds and noise; disturbances (runs are grouped by identical disturbance lists; each group costs
one vectorised evaluation per RK stage, so many distinct lists are slow); limits, name; and the
setpoint stream (``setpoint_streams``: a transform of what the bench sends and which setpoints reach
the driver, the hook of :mod:`bench.mutants`; the driver holds the last one it got).
With feedforward the driver's tau_d is extrapolated over the setpoint period exactly as
``DriverCore._control`` does it (s = ticks since the setpoint arrived, at most one period).
Must be equal (ConfigError naming the field): see :data:`SHARED_FIELDS`.

Memory: the loop keeps compact per-tick records for the runs of one chunk, time-major:
int32 count difference (4 B), int16 raw TauM (2 B), uint8 flags (1 B) per run and tick, plus
2 x int16 per run per truth tick, i.e. about ``7 + 4/truth_decimation`` bytes per run-tick
(8 B at the default decimation 5): 1000 runs x 5 s x 5 kHz = 200 MB if held at once, so runs are
processed in chunks of ``chunk_size`` (default 500: ~100 MB at 5 s x 5 kHz), plus noise blocks of
``2 x chunk x 2048 x 8 B`` (16 MB) and a few (n_states, chunk) float arrays per tick. Metrics are then computed per run with the very
:func:`bench.report.metrics.compute_metrics` the recording judge uses, from a :class:`RunSeries`
decoded from those records (values identical to what ``extract_series`` decodes from the frames).
With ``keep_series=True`` the compact records of all runs are kept (the 8 B/run-tick above) and
decoded on demand (:meth:`BatchResult.series`, :meth:`BatchResult.array`).
"""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bench.control import RateEstimator, ResClfQpBatch
from bench.driver.core import FRESH_SLACK_S, DriverConfig, check_param
from bench.errors import ConfigError
from bench.profiles import Profile, profile_to_dict
from bench.profiles.loader import _build as _build_profile
from bench.protocol import Codec, frames
from bench.report import judge as _judge
from bench.report.judge import Report, judge_metrics
from bench.report.metrics import compute_metrics
from bench.report.series import RunSeries, tau_d_in_effect
from bench.session import BenchFrames, driver_params, setpoint_limits
from plant_emulator.disturbances import DisturbanceSet
from plant_emulator.encoders import Encoder
from plant_emulator.integrator import rk4_step
from plant_emulator.models import LockedParams, WeightedLinkParams, equilibrium_state, model_for

__all__ = ["SHARED_FIELDS", "BatchResult", "SetpointTransform", "build_run_profiles", "run_batch"]

#: A transform of one run's setpoint stream (the mutant hook, :mod:`bench.mutants`): it gets the
#: bench's table of setpoints (n_sp, 3: tau_d, tau_d_dot, tau_d_ddot for k = 0 .. n_sp-1, a copy) and
#: the run's profile, and returns the table the bench sends instead and a (n_sp,) bool mask of the
#: setpoints that reach the driver (the driver holds the last one it got; setpoint 0 must arrive).
SetpointTransform = Callable[[np.ndarray, Profile], tuple[np.ndarray, np.ndarray]]

#: Fields every run of a batch must share (dotted profile paths).
SHARED_FIELDS: tuple[str, ...] = (
    "rig.kind", "duration_s", "controller.rate_hz", "setpoint.rate_hz", "setpoint.signal",
    "rig.substeps", "rig.encoders.counts_per_rev", "truth_decimation", "telemetry_decimation",
    "controller.Q",
)

#: ParamSet name -> the profile field it comes from (for error messages).
_PARAM_FIELD = {
    "EPS_INV": "controller.eps_inv", "TAU_MAX": "controller.tau_max", "MODEL_J": "controller.model.J_kgm2",
    "MODEL_B": "controller.model.b_nms", "MODEL_K": "controller.model.k_nm_per_rad",
    "FEEDFORWARD": "controller.feedforward", "RATE_CUTOFF": "controller.rate_cutoff_hz",
    "COUNTS_PER_REV": "rig.encoders.counts_per_rev", "SETPOINT_TIMEOUT": "timeouts.setpoint_s",
    "ENCODER_TIMEOUT": "timeouts.encoder_s", "TELEMETRY_DECIMATION": "telemetry_decimation",
    "Q11": "controller.Q", "Q12": "controller.Q", "Q22": "controller.Q", "LOCKSTEP_PERIOD": "setpoint.rate_hz",
}
_LINK_FIELDS = ("link_mass_kg", "link_length_m", "link_inertia_kgm2", "joint_damping_nms",
                "joint_coulomb_nm", "gravity_mps2")
_NOISE_BLOCK = 2048
_FLOAT32_MAX = float(np.finfo(np.float32).max)
_ACTIVE, _SATURATED = 1, 2


# ---------------------------------------------------------------------------------------------
# profiles
# ---------------------------------------------------------------------------------------------
def _yaml_value(v: Any) -> str:
    """A Python value as YAML text for an override (JSON is YAML; infinities in YAML spelling)."""
    if isinstance(v, (float, np.floating)) and not math.isfinite(float(v)):
        return ".nan" if math.isnan(float(v)) else (".inf" if v > 0 else "-.inf")
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_yaml_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{json.dumps(str(k))}: {_yaml_value(x)}" for k, x in v.items()) + "}"
    return json.dumps(v)


def _override_strings(ps: Mapping[str, Any] | Sequence[str] | str) -> tuple[str, ...]:
    if isinstance(ps, str):
        return (ps,)
    if isinstance(ps, Mapping):
        return tuple(f"{k}={_yaml_value(v)}" for k, v in ps.items())
    if isinstance(ps, Sequence) and all(isinstance(s, str) for s in ps):
        return tuple(ps)
    raise ConfigError(f"a parameter set must be a mapping of field -> value or a list of 'path=value' "
                      f"strings, got {ps!r}", field="param_sets")


def _get(p: Any, path: str) -> Any:
    for part in path.split("."):
        p = getattr(p, part)
    return p


def build_run_profiles(base: Profile, param_sets: Sequence[Any]) -> tuple[list[Profile], list[tuple[str, ...]]]:
    """Each run's Profile: ``base`` re-validated with the run's overrides (``--set`` semantics).

    Raises:
        ConfigError: an invalid override (as ``load_profile`` would raise it), no runs, or a run that
            differs from run 0 in one of :data:`SHARED_FIELDS` (``field`` names it).
    """
    if isinstance(param_sets, (str, bytes, Mapping)) or not isinstance(param_sets, Sequence):
        raise ConfigError("param_sets must be a sequence of parameter sets", field="param_sets")
    if not param_sets:
        raise ConfigError("param_sets is empty: a batch needs at least one run", field="param_sets")
    data = profile_to_dict(base)
    profiles, overrides = [], []
    for ps in param_sets:
        ov = _override_strings(ps)
        # the loader's own build: parse, override and validate exactly like load_profile(--set ...)
        profiles.append(_build_profile(data if ov else copy.deepcopy(data), base.source, ov))  # _build copies
        overrides.append(ov)
    ref = profiles[0]
    for i, p in enumerate(profiles[1:], 1):
        for f in SHARED_FIELDS:
            a, b = _get(ref, f), _get(p, f)
            if a != b:
                raise ConfigError(f"run {i} ({', '.join(overrides[i]) or 'no overrides'}): {f} is {b!r} but run 0 "
                                  f"has {a!r}; every run of a batch must share {f}", field=f)
    return profiles, overrides


def _driver_values(p: Profile) -> dict[str, Any]:
    """The driver's parameters after the ParamSet frames: IEEE float32 round trip, range check."""
    out = {}
    for name, v in driver_params(p).items():
        v32 = float(np.float32(v))
        typed = check_param(name, v32)
        if typed is None:
            raise ConfigError(f"the driver refuses {name} = {v32!r} (out of range after the float32 ParamSet "
                              f"round trip); simulate() would fail with RunError", field=_PARAM_FIELD[name])
        out[name] = typed
    return out


def _check_watchdogs(p: Profile, drv: dict[str, Any]) -> None:
    """Raise if a driver watchdog or the plant's command timeout would fire in the lockstep sequence."""
    dt = p.controller.dt_s
    m = p.setpoint_decimation
    n = np.arange(p.n_ticks, dtype=np.int64)
    t = n * dt
    gap_sp = t - (n - n % m) * dt
    slack = FRESH_SLACK_S  # the driver's own tolerance for float32 timeouts
    if np.any(gap_sp > drv["SETPOINT_TIMEOUT"] + slack):
        raise ConfigError(f"the driver's setpoint watchdog ({drv['SETPOINT_TIMEOUT']:g} s) would fire between "
                          f"setpoints ({m} ticks apart); a batch only simulates healthy runs",
                          field="timeouts.setpoint_s")
    if n.size > 1 and np.any(t[1:] - t[:-1] > drv["ENCODER_TIMEOUT"] + slack):
        raise ConfigError(f"the driver's encoder watchdog ({drv['ENCODER_TIMEOUT']:g} s) would fire between "
                          "ticks; a batch only simulates healthy runs", field="timeouts.encoder_s")
    # PlantCore: a command received at t_n is checked at t_n (difference 0): never fires for command_s > 0


def _plant_params(profiles: list[Profile]) -> LockedParams | WeightedLinkParams:
    def col(getter) -> Any:
        v = np.array([float(getter(p.rig)) for p in profiles])
        return float(v[0]) if np.all(v == v[0]) else v   # scalars when equal: the scalar fast paths

    kw = {"J_kgm2": col(lambda r: r.J_kgm2), "b_nms": col(lambda r: r.b_nms),
          "k_nm_per_rad": col(lambda r: r.k_nm_per_rad)}
    if profiles[0].rig.kind == "locked":
        return LockedParams(**kw)
    for f in _LINK_FIELDS:
        kw[f] = col(lambda r, f=f: getattr(r, f))
    return WeightedLinkParams(**kw)


def _scalar_plant_params(p: Profile) -> LockedParams | WeightedLinkParams:
    r = p.rig
    if r.kind == "locked":
        return LockedParams(r.J_kgm2, r.b_nms, r.k_nm_per_rad)
    return WeightedLinkParams(J_kgm2=r.J_kgm2, b_nms=r.b_nms, k_nm_per_rad=r.k_nm_per_rad,
                              **{f: getattr(r, f) for f in _LINK_FIELDS})


class _GroupedDisturbance:
    """Disturbance torque for runs grouped by identical disturbance lists (vectorised per group)."""

    def __init__(self, groups: list[tuple[np.ndarray, DisturbanceSet]], n_runs: int) -> None:
        self.groups = groups
        self.n_runs = n_runs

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
    return _GroupedDisturbance(groups, len(profiles))


# ---------------------------------------------------------------------------------------------
# result
# ---------------------------------------------------------------------------------------------
@dataclass
class _Records:
    """Compact per-tick records of a set of runs (time-major: axis 0 is the tick)."""

    dcounts: np.ndarray    # int32 (n_ticks, n): motor - joint counts, wrapped to [-cpr/2, cpr/2)
    tau_m_raw: np.ndarray  # int16 (n_ticks, n): MotorCommand TauM raw
    flags: np.ndarray      # uint8 (n_ticks, n): bit 0 active, bit 1 saturated
    truth_tau_s_raw: np.ndarray    # int16 (n_truth, n)
    truth_tau_ext_raw: np.ndarray  # int16 (n_truth, n)
    tele_tau_s_raw: np.ndarray | None = None  # int16 (n_tele, n)
    tele_v: np.ndarray | None = None          # float32 (n_tele, n)


@dataclass
class BatchResult:
    """Outcome of :func:`run_batch`.

    Shared per-tick arrays: ``t_s`` (n_ticks,), ``tau_d_nm`` (n_ticks,), ``truth_t_s`` (n_truth,).
    Per run: ``profiles``, ``overrides``, ``metrics`` (dicts as ``judge_recording`` reports them, with
    ``mode = "batch"``), ``reports`` (:class:`bench.report.judge.Report`, each run's own limits, i.e. the
    base profile's unless an override changed them), ``passed`` and ``diverged`` (bool arrays).
    With ``keep_series=True``: :meth:`series` (a :class:`RunSeries` equal to the one the recording of the
    single run yields) and :meth:`array` (one signal for all runs, shape (n_runs, n)).
    """

    profiles: list[Profile]
    overrides: list[tuple[str, ...]]
    t_s: np.ndarray
    tau_d_nm: np.ndarray
    truth_t_s: np.ndarray
    metrics: list[dict[str, Any]]
    reports: list[Report]
    passed: np.ndarray
    diverged: np.ndarray
    wall_s: float = 0.0
    _records: list[tuple[np.ndarray, _Records]] = field(default_factory=list, repr=False)
    _tau_d_truth: np.ndarray | None = field(default=None, repr=False)
    _sp_tau_d: np.ndarray | None = field(default=None, repr=False)
    _sp: np.ndarray | None = field(default=None, repr=False)
    _tele_t_s: np.ndarray | None = field(default=None, repr=False)
    _streams: list[Any] = field(default_factory=list, repr=False)  # per run: _Stream or None

    @property
    def n_runs(self) -> int:
        return len(self.profiles)

    @property
    def n_ticks(self) -> int:
        return int(self.t_s.size)

    def metric(self, name: str) -> np.ndarray:
        """One metric for every run, as a float array (NaN where missing)."""
        return np.array([float(m.get(name, math.nan)) if m.get(name) is not None else math.nan
                         for m in self.metrics])

    def _locate(self, i: int) -> tuple[_Records, int]:
        if not self._records:
            raise ValueError("series were not kept: call run_batch(..., keep_series=True)")
        if not 0 <= i < self.n_runs:
            raise IndexError(f"run {i} out of range (0..{self.n_runs - 1})")
        for idx, rec in self._records:
            if idx[0] <= i <= idx[-1]:
                return rec, i - int(idx[0])
        raise IndexError(i)  # pragma: no cover

    def series(self, i: int) -> RunSeries:
        """The RunSeries of run ``i`` (needs ``keep_series=True``)."""
        rec, j = self._locate(i)
        return _series_of(self, rec, j, self.profiles[i], i)

    def array(self, name: str) -> np.ndarray:
        """``tau_s_nm``, ``tau_m_nm``, ``active``, ``saturated``, ``truth_tau_s_nm`` or ``truth_tau_ext_nm``
        for all runs, shape (n_runs, n_ticks) (or (n_runs, n_truth) for truth); needs keep_series."""
        return np.stack([getattr(self.series(i), name) for i in range(self.n_runs)])


def _series_of(res: BatchResult, rec: _Records, j: int, p: Profile, i: int) -> RunSeries:
    cpr = p.rig.encoders.counts_per_rev
    scale = 2.0 * math.pi / cpr                       # theta_delta_from_counts
    tau_s = p.controller.model.k_nm_per_rad * (rec.dcounts[:, j].astype(np.float64) * scale)  # extract_series
    sc = 0.001
    flags = rec.flags[:, j]
    if rec.tele_v is not None:
        tele_t, tele_s, tele_v = res._tele_t_s, rec.tele_tau_s_raw[:, j] * sc, rec.tele_v[:, j].astype(np.float64)
    else:
        tele_t = tele_s = tele_v = np.zeros(0)
    st = res._streams[i] if res._streams else None
    m = p.setpoint_decimation
    ticks = np.arange(res.n_ticks, dtype=np.int64)
    if st is None:
        sp_index = np.arange((res.n_ticks + m - 1) // m, dtype=np.int64)
        sp_tau_d = res._sp_tau_d
    else:
        sp_index = np.nonzero(st.received)[0].astype(np.int64)
        sp_tau_d = st.sent[st.received, 0]
    if st is None and not p.controller.feedforward:
        tau_d, truth_tau_d = res.tau_d_nm, res._tau_d_truth
    else:  # the tau_d the driver tracks (extract_series: the setpoint held, or extrapolated with feedforward)
        held = res._sp if st is None else st.held
        held_tick = (ticks // m) * m if st is None else st.held_tick[ticks // m]
        h = held[ticks // m]
        if p.controller.feedforward:
            tau_d = tau_d_in_effect(h[:, 0], h[:, 1], h[:, 2], np.minimum(ticks - held_tick, m), p.controller.rate_hz)
        else:
            tau_d = h[:, 0]
        truth_tau_d = tau_d[:: p.truth_decimation]
    return RunSeries(
        t_s=res.t_s, tau_d_nm=tau_d, tau_s_nm=tau_s,
        tau_m_nm=rec.tau_m_raw[:, j].astype(np.int64) * sc,
        active=(flags & _ACTIVE).astype(bool), saturated=(flags & _SATURATED).astype(bool),
        truth_t_s=res.truth_t_s, truth_tau_s_nm=rec.truth_tau_s_raw[:, j].astype(np.int64) * sc,
        truth_tau_d_nm=truth_tau_d, truth_tau_ext_nm=rec.truth_tau_ext_raw[:, j].astype(np.int64) * sc,
        telemetry_t_s=tele_t, telemetry_tau_s_nm=tele_s, telemetry_v=tele_v,
        commands_without_encoder=0, source="encoders", setpoint_index=sp_index, setpoint_tau_d_nm=sp_tau_d,
    )


# ---------------------------------------------------------------------------------------------
# the simulation
# ---------------------------------------------------------------------------------------------
def _setpoint_table(codec: Codec, p: Profile) -> np.ndarray:
    """(n_setpoints, 3): the TorqueSetpoint values the driver decodes, for k = 0 .. n_ticks/m."""
    bf = BenchFrames(codec, p)
    m = bf.setpoint_period_ticks
    n_sp = (p.n_ticks + m - 1) // m
    fid = codec.frame_id("TorqueSetpoint", 1)
    out = np.empty((n_sp, 3))
    for k in range(n_sp):
        _fid, data = bf.setpoint(k)
        s = codec.decode(fid, data).signals
        out[k] = (s["TauD"], s["TauDDot"], float(s["TauDDdot"]))
    return out


@dataclass(frozen=True)
class _Stream:
    """One run's setpoint stream as the driver sees it (only for runs whose stream is transformed)."""

    sent: np.ndarray      # (n_sp, 3): what the bench sent for setpoint k (TauD, TauDDot, TauDDdot decoded)
    received: np.ndarray  # (n_sp,) bool: setpoint k reached the driver
    held: np.ndarray      # (n_sp, 3): the setpoint the driver holds during setpoint period k
    held_tick: np.ndarray  # (n_sp,) int64: the tick at which that held setpoint arrived


def _stream(codec: Codec, p: Profile, sp: np.ndarray, transform: SetpointTransform) -> _Stream:
    """Apply ``transform`` to the bench's setpoint table; what the driver then holds, period by period."""
    sent, received = transform(sp.copy(), p)
    sent = np.asarray(sent, dtype=float)
    received = np.asarray(received, dtype=bool)
    if sent.shape != sp.shape or received.shape != sp.shape[:1]:
        raise ConfigError(f"a setpoint transform must return a {sp.shape} table and a ({sp.shape[0]},) mask",
                          field="setpoint_streams")
    if sp.shape[0] and not received[0]:
        raise ConfigError("a setpoint transform must deliver setpoint 0 (it defines the run's t = 0)",
                          field="setpoint_streams")
    fid = codec.frame_id("TorqueSetpoint", 1)
    limits = setpoint_limits(codec)
    for k in range(sent.shape[0]):  # what the frame carries (clipped to its range, quantized by the codec)
        _fid, data = frames.torque_setpoint(codec, *(float(np.clip(v, -lim, lim)) for v, lim in
                                                      zip(sent[k], limits)), 0)
        d = codec.decode(fid, data).signals
        sent[k] = (d["TauD"], d["TauDDot"], float(d["TauDDdot"]))
    last = np.maximum.accumulate(np.where(received, np.arange(received.size), 0))
    m = p.setpoint_decimation
    return _Stream(sent, received, sent[last], last.astype(np.int64) * m)


def _quantize(codec: Codec, msg: str, sig: str, v: np.ndarray, what: str) -> np.ndarray:
    """Raw integer of a scaled signal exactly as the codec encodes it (round half to even), checked."""
    sg = codec.spec(msg).by_name[sig]
    raw = np.rint(v / sg.scale) if sg.offset == 0 else np.rint((v - sg.offset) / sg.scale)
    if not np.all((raw >= sg.raw_min) & (raw <= sg.raw_max)):
        raise ConfigError(f"{msg}.{sig} out of its frame range ({what})")  # pragma: no cover - clipped before
    return raw


def _clip(v: np.ndarray, lim: float) -> np.ndarray:
    return np.minimum(np.maximum(v, -lim), lim)


def _simulate_chunk(codec: Codec, profiles: list[Profile], sp: np.ndarray, telemetry: bool,
                    diverged: np.ndarray, streams: list[_Stream | None]) -> _Records:
    p0 = profiles[0]
    n_runs = len(profiles)
    n_ticks = p0.n_ticks
    dt = p0.controller.dt_s
    m = p0.setpoint_decimation
    td = p0.truth_decimation
    substeps = p0.rig.substeps
    cpr = p0.rig.encoders.counts_per_rev
    half = cpr // 2
    th_scale = 2.0 * math.pi / cpr
    weighted = p0.rig.kind == "weighted_link"

    # ---- driver (parameters as the ParamSet frames deliver them)
    drv = [_driver_values(p) for p in profiles]
    arr = lambda key: np.array([float(d[key]) for d in drv])  # noqa: E731
    q = (float(drv[0]["Q11"]), float(drv[0]["Q12"]), float(drv[0]["Q22"]))  # equal across runs (checked)
    qp = ResClfQpBatch(arr("MODEL_J"), arr("MODEL_B"), arr("MODEL_K"), 1.0 / arr("EPS_INV"), arr("TAU_MAX"),
                       Q=None if q == (1.0, 0.0, 1.0) else [[q[0], q[1]], [q[1], q[2]]])
    dcfg = DriverConfig(control_rate_hz=p0.controller.rate_hz)
    ests = [RateEstimator(1.0 / dcfg.control_rate_hz, d["RATE_CUTOFF"]) for d in drv]
    alpha = np.array([e.alpha for e in ests])
    inv_dt = ests[0]._inv_dt
    plain = np.array([e._plain for e in ests])
    ff = np.array([bool(d["FEEDFORWARD"]) for d in drv])
    ff_all, ff_none = bool(ff.all()), not bool(ff.any())
    tele_dec = int(drv[0]["TELEMETRY_DECIMATION"])
    k_cfg = arr("MODEL_K")

    # ---- plant
    params = _plant_params(profiles)
    f = model_for(params)
    x = np.stack([np.asarray(equilibrium_state(_scalar_plant_params(p), p.rig.initial_spring_torque_nm),
                             dtype=float) for p in profiles], axis=1)  # the scalar path, as PlantCore
    im = 2 if weighted else 0
    dist = _disturbance(profiles)
    delays = np.array([p.controller.transport_delay_ticks for p in profiles], dtype=np.int64)
    max_d = int(delays.max())
    hist = np.zeros((max_d + 1, n_runs)) if max_d else None
    cols = np.arange(n_runs)
    enc = Encoder(cpr)
    sig_m = np.array([p.rig.encoders.motor_noise_counts for p in profiles])
    sig_j = np.array([p.rig.encoders.joint_noise_counts for p in profiles])
    rng_m = [np.random.default_rng(2 * p.rig.encoders.seed) if s else None for p, s in zip(profiles, sig_m)]
    rng_j = [np.random.default_rng(2 * p.rig.encoders.seed + 1) if s else None for p, s in zip(profiles, sig_j)]
    noisy_m, noisy_j = bool(sig_m.any()), bool(sig_j.any())
    nb_m = np.zeros((n_runs, _NOISE_BLOCK)) if noisy_m else None
    nb_j = np.zeros((n_runs, _NOISE_BLOCK)) if noisy_j else None
    zeros = np.zeros(n_runs)
    joint_zero_counts = None if (weighted or noisy_j) else enc.counts_batch(zeros, 0)

    # ---- records
    n_truth = (n_ticks + td - 1) // td
    rec = _Records(dcounts=np.empty((n_ticks, n_runs), np.int32), tau_m_raw=np.empty((n_ticks, n_runs), np.int16),
                   flags=np.empty((n_ticks, n_runs), np.uint8),
                   truth_tau_s_raw=np.empty((n_truth, n_runs), np.int16),
                   truth_tau_ext_raw=np.empty((n_truth, n_runs), np.int16))
    if telemetry:
        n_tele = n_ticks // tele_dec
        rec.tele_tau_s_raw = np.empty((n_tele, n_runs), np.int16)
        rec.tele_v = np.empty((n_tele, n_runs), np.float32)
    sc_m = codec.spec("MotorCommand").by_name["TauM"].scale
    prev_theta = rate = None
    tau_d: Any = 0.0
    tdd: Any = 0.0
    tddd: Any = 0.0
    sp_tick: Any = 0
    inv_rate = 1.0 / dcfg.control_rate_hz  # DriverCore._control: s = ticks since the setpoint * (1 / rate)
    per_run = any(st is not None for st in streams)
    if per_run:  # runs with a transformed stream: per-run tables (the others hold the bench's own)
        n_sp = sp.shape[0]
        own_tick = np.arange(n_sp, dtype=np.int64) * m
        held = np.stack([st.held if st is not None else sp for st in streams], axis=0)  # (n_runs, n_sp, 3)
        held_tick = np.stack([st.held_tick if st is not None else own_tick for st in streams], axis=0)
    diverged_local = np.zeros(n_runs, bool)
    for n in range(n_ticks):
        t = n * dt
        if n % m == 0:  # 1. the setpoint of this tick (read by the driver before encoder n)
            k = n // m
            if per_run:
                tau_d, tdd, tddd = held[:, k, 0], held[:, k, 1], held[:, k, 2]
                sp_tick = held_tick[:, k]
            else:
                tau_d, tdd, tddd = (float(v) for v in sp[k])
                sp_tick = k * m
        if ff_none:
            tau_x, tdd_a, tddd_a = tau_d, 0.0, 0.0
        else:  # DriverCore._control: tau_d extrapolated over the setpoint period (Taylor, 2nd order)
            age = np.minimum(n - sp_tick, m) if per_run else min(n - sp_tick, m)
            s_x = age * inv_rate
            tau_e = tau_d + s_x * (tdd + 0.5 * s_x * tddd)
            tdd_e = tdd + s_x * tddd
            if ff_all:
                tau_x, tdd_a, tddd_a = tau_e, tdd_e, tddd
            else:
                tau_x, tdd_a, tddd_a = np.where(ff, tau_e, tau_d), np.where(ff, tdd_e, 0.0), np.where(ff, tddd, 0.0)
        # 2. plant emits encoder n (and truth)
        b = n % _NOISE_BLOCK
        if b == 0:
            nblk = min(_NOISE_BLOCK, n_ticks - n)
            for r in range(n_runs):
                if rng_m[r] is not None:
                    nb_m[r, :nblk] = rng_m[r].standard_normal(nblk) * sig_m[r]
                if rng_j[r] is not None:
                    nb_j[r, :nblk] = rng_j[r].standard_normal(nblk) * sig_j[r]
        mc = enc.counts_batch(x[im], b, nb_m)
        if weighted:
            q, q_dot = x[0], x[1]
            jc = enc.counts_batch(q, b, nb_j)
        else:
            q = q_dot = zeros
            jc = joint_zero_counts if joint_zero_counts is not None else enc.counts_batch(zeros, b, nb_j)
        if n % td == 0:
            i_t = n // td
            ts_true = _spring_torque(x, params, weighted)
            rec.truth_tau_s_raw[i_t] = _quantize(codec, "PlantTruth", "TauSTrue", _clip(ts_true, 32.767), "truth")
            ext = dist.torque(t, q, q_dot) if dist is not None else zeros
            rec.truth_tau_ext_raw[i_t] = _quantize(codec, "PlantTruth", "TauExt", _clip(ext, 32.767), "truth")
        # 3. driver answers encoder n
        dc = (mc - jc + half) % cpr - half
        rec.dcounts[n] = dc
        theta = dc.astype(np.float64) * th_scale
        if prev_theta is None:
            rate = np.zeros(n_runs)
        else:
            d = (theta - prev_theta) * inv_dt
            rate = rate + alpha * (d - rate)
            if plain.any():  # cutoff inf after the ParamSet: impossible (float32(3e38) travels), kept exact
                rate = np.where(plain, d, rate)
        prev_theta = theta
        res = qp.solve(theta, rate, tau_x, tdd_a, tddd_a)
        raw = np.rint(res.tau_m / sc_m)
        rec.tau_m_raw[n] = raw
        rec.flags[n] = res.active.astype(np.uint8) | (res.saturated.astype(np.uint8) << 1)
        if telemetry and (n + 1) % tele_dec == 0:
            i_e = (n + 1) // tele_dec - 1
            rec.tele_tau_s_raw[i_e] = np.rint(np.minimum(np.maximum(k_cfg * theta, -32.768), 32.767) / 0.001)
            rec.tele_v[i_e] = np.where(res.V < _FLOAT32_MAX, res.V, _FLOAT32_MAX)
        tau_cmd = raw * sc_m
        # 4. plant integrates the tick with the (delayed) command held
        if hist is not None:
            hist[n % (max_d + 1)] = tau_cmd
            u = np.where(delays <= n, hist[(n - delays) % (max_d + 1), cols], 0.0)
        else:
            u = tau_cmd
        t_next = (n + 1) * dt
        h = t_next - t
        sub = max(1, int(math.ceil(substeps * h / dt - 1e-9)))
        x = rk4_step(f, t, x, u, params, h, sub, dist)
        bad = ~np.all(np.isfinite(x), axis=0)
        if bad.any():
            diverged_local |= bad
            x[:, bad] = 0.0
    diverged |= diverged_local
    return rec


def _spring_torque(x: np.ndarray, params: Any, weighted: bool) -> np.ndarray:
    """True spring torque (``plant_emulator.models.spring_torque``) of a batch state."""
    return params.k_nm_per_rad * (x[2] - x[0]) if weighted else params.k_nm_per_rad * x[0]


def run_batch(base: Profile, param_sets: Sequence[Mapping[str, Any]] | Sequence[Sequence[str]], *,
              keep_series: bool = False, chunk_size: int = 500, telemetry: bool = False,
              codec: Codec | None = None,
              setpoint_streams: Sequence[SetpointTransform | None] | None = None) -> BatchResult:
    """Simulate ``len(param_sets)`` offline runs of ``base`` with per-run overrides, vectorised.

    Args:
        base: the profile every run starts from.
        param_sets: per run, a mapping ``{"controller.eps_inv": 700, "rig.encoders.seed": 3}`` or a
            list of ``--set`` strings ``["controller.eps_inv=700"]``; ``{}`` is the base itself.
        keep_series: keep every run's per-tick records (about 8 B per run and tick) for
            :meth:`BatchResult.series` / :meth:`BatchResult.array`.
        chunk_size: runs simulated together (bounds the memory of the per-tick records, see module doc).
        telemetry: also reproduce the DriverTelemetry samples (TauS, V) in the kept series.
        codec: the DBC codec (default: the repository's).
        setpoint_streams: per run, None (the bench's own stream) or a :data:`SetpointTransform` that
            breaks the stream the bench sends (the hook of :mod:`bench.mutants`); the run is judged as
            usual, so its setpoint metrics compare what arrived with the profile's signal.

    Returns:
        BatchResult with per-run metrics (``compute_metrics`` on the same series the recording gives),
        reports against each run's limits, and pass/fail.

    Raises:
        ConfigError: invalid overrides, a shared field that differs (named), parameters the driver
            would refuse, or timeouts under which a watchdog would fire.
    """
    import time

    t0 = time.perf_counter()
    codec = codec or Codec.load()
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
        raise ConfigError(f"chunk_size must be an int >= 1, got {chunk_size!r}", field="chunk_size")
    profiles, overrides = build_run_profiles(base, param_sets)
    p0 = profiles[0]
    for p in profiles:  # validate all before simulating any
        _check_watchdogs(p, _driver_values(p))
    n_ticks = p0.n_ticks
    dt = p0.controller.dt_s
    sp = _setpoint_table(codec, p0)
    if setpoint_streams is not None and len(setpoint_streams) != len(profiles):
        raise ConfigError(f"setpoint_streams has {len(setpoint_streams)} entries for {len(profiles)} runs",
                          field="setpoint_streams")
    streams = [None if tf is None else _stream(codec, p, sp, tf)
               for p, tf in zip(profiles, setpoint_streams or [None] * len(profiles))]
    m = p0.setpoint_decimation
    ticks = np.arange(n_ticks, dtype=np.int64)
    tau_d = sp[ticks // m, 0] if n_ticks else np.zeros(0)
    t_s = ticks * dt
    truth_ticks = ticks[:: p0.truth_decimation]
    tele_dec = int(_driver_values(p0)["TELEMETRY_DECIMATION"])
    tele_ticks = ticks[tele_dec - 1:: tele_dec]
    n_runs = len(profiles)
    diverged = np.zeros(n_runs, bool)
    result = BatchResult(profiles=profiles, overrides=overrides, t_s=t_s, tau_d_nm=tau_d,
                         truth_t_s=truth_ticks * dt - 0.0, metrics=[], reports=[],
                         passed=np.zeros(n_runs, bool), diverged=diverged)
    result._tau_d_truth = tau_d[truth_ticks]
    result._sp_tau_d = sp[:, 0].copy()
    result._sp = sp
    result._streams = streams if any(st is not None for st in streams) else []
    result._tele_t_s = tele_ticks * dt - 0.0
    for start in range(0, n_runs, chunk_size):
        idx = np.arange(start, min(n_runs, start + chunk_size))
        chunk = [profiles[i] for i in idx]
        dv = np.zeros(idx.size, bool)
        rec = _simulate_chunk(codec, chunk, sp, telemetry, dv, [streams[i] for i in idx])
        diverged[idx] = dv
        for j, i in enumerate(idx):
            p = profiles[i]
            if dv[j]:
                metrics: dict[str, Any] = {"samples": int(n_ticks), "diverged": True}
            else:
                metrics = compute_metrics(_series_of(result, rec, j, p, int(i)), p.setpoint.signal,
                                          duration_s=p.duration_s, setpoint_period_ticks=p.setpoint_decimation,
                                          dt_s=p.controller.dt_s)
            # the same post-processing as bench.report.judge.judge_run (no timing events offline)
            metrics.update(bad_frames=0, bad_frames_on_bus=0, stale_commands=0)  # healthy in-process run
            metrics["mode"] = "batch"
            limits = p.limits
            implicit = getattr(_judge, "COVERAGE_LIMIT", None)
            if implicit is not None:  # judge_run's implicit coverage limit (when the judge has one)
                metrics["coverage"] = metrics["samples"] / p.n_ticks if p.n_ticks else 0.0
                limits = limits + (implicit,)
            rep = judge_metrics(metrics, limits, p.name)
            result.metrics.append(metrics)
            result.reports.append(rep)
            result.passed[i] = rep.passed and not dv[j]
        if keep_series:
            result._records.append((idx, rec))
        del rec  # before the next chunk allocates its records (peak memory = one chunk)
    result.wall_s = time.perf_counter() - t0
    return result
