"""Vectorised offline batches: N closed-loop runs of one profile with per-run overrides, at once.

:func:`run_batch` is the offline simulator (:mod:`bench.sim.offline`) vectorised over runs: the
same computation, done on numpy arrays of shape ``(n_runs,)`` instead of frames on an in-process
bus. Every quantity that crosses the bus in a single run is quantized here exactly as the DBC codec
would quantize it, and every arithmetic step is the one the single run does, in the same order, so
a batch run reproduces the recorded single run (in the tests: bit for bit, see
``tests/test_batch.py``).

Per tick the driver's and the plant's own code runs on arrays (:mod:`bench.sim.batch_loop`): the
driver's :class:`bench.driver.law.TorqueLaw` built from the configuration each driver holds after the
ParamSet frames (IEEE float32 round trip), the plant's model, encoders (per-run seeded noise streams)
and integration step; every value that crosses the bus is quantized as the DBC codec quantizes it
(half to even). The driver is ENABLED from tick 0. Each run is judged by the recording judge's own
finishing step (:func:`bench.report.judge.judge_series`).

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

import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bench.control import tau_d_in_effect
from bench.driver.core import FRESH_SLACK_S
from bench.driver.params import delivered
from bench.errors import ConfigError
from bench.profiles import Profile, build_from_data, profile_to_dict
from bench.protocol import Codec, frames
from bench.report.judge import COVERAGE_LIMIT, Report, judge_metrics, judge_series
from bench.report.series import RunSeries
from bench.session import BenchFrames, setpoint_limits
from bench.sim.batch_loop import ACTIVE, SATURATED, Records, Stream, simulate_chunk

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
        profiles.append(build_from_data(data, base.source, ov))
        overrides.append(ov)
    ref = profiles[0]
    for i, p in enumerate(profiles[1:], 1):
        for f in SHARED_FIELDS:
            a, b = _get(ref, f), _get(p, f)
            if a != b:
                raise ConfigError(f"run {i} ({', '.join(overrides[i]) or 'no overrides'}): {f} is {b!r} but run 0 "
                                  f"has {a!r}; every run of a batch must share {f}", field=f)
    return profiles, overrides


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


# ---------------------------------------------------------------------------------------------
# result
# ---------------------------------------------------------------------------------------------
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
    _records: list[tuple[np.ndarray, Records]] = field(default_factory=list, repr=False)
    _tau_d_truth: np.ndarray | None = field(default=None, repr=False)
    _sp_tau_d: np.ndarray | None = field(default=None, repr=False)
    _sp: np.ndarray | None = field(default=None, repr=False)
    _tele_t_s: np.ndarray | None = field(default=None, repr=False)
    _streams: list[Any] = field(default_factory=list, repr=False)  # per run: Stream or None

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

    def _locate(self, i: int) -> tuple[Records, int]:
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


def _series_of(res: BatchResult, rec: Records, j: int, p: Profile, i: int) -> RunSeries:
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
        active=(flags & ACTIVE).astype(bool), saturated=(flags & SATURATED).astype(bool),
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


def _stream(codec: Codec, p: Profile, sp: np.ndarray, transform: SetpointTransform) -> Stream:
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
    return Stream(sent, received, sent[last], last.astype(np.int64) * m)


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
    t0 = time.perf_counter()
    codec = codec or Codec.load()
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
        raise ConfigError(f"chunk_size must be an int >= 1, got {chunk_size!r}", field="chunk_size")
    result = _prepare(codec, base, param_sets, setpoint_streams)
    profiles, n_runs = result.profiles, result.n_runs
    for start in range(0, n_runs, chunk_size):
        idx = np.arange(start, min(n_runs, start + chunk_size))
        rec, dv = simulate_chunk(codec, [profiles[i] for i in idx], result._sp, telemetry,
                                 [result._streams[i] for i in idx] if result._streams else [None] * idx.size)
        result.diverged[idx] = dv
        for j, i in enumerate(idx):
            p = profiles[i]
            rep = _diverged_report(p) if dv[j] else judge_series(_series_of(result, rec, j, p, int(i)), p, mode="batch")
            result.metrics.append(rep.metrics)
            result.reports.append(rep)
            result.passed[i] = rep.passed and not dv[j]
        if keep_series:
            result._records.append((idx, rec))
        del rec  # before the next chunk allocates its records (peak memory = one chunk)
    result.wall_s = time.perf_counter() - t0
    return result


def _prepare(codec: Codec, base: Profile, param_sets: Sequence[Any],
             setpoint_streams: Sequence[SetpointTransform | None] | None) -> BatchResult:
    """Every run's profile (validated, watchdogs checked), the setpoint table and streams, the empty result."""
    profiles, overrides = build_run_profiles(base, param_sets)
    p0 = profiles[0]
    for p in profiles:  # validate all before simulating any
        _check_watchdogs(p, delivered(p))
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
    truth_ticks = ticks[:: p0.truth_decimation]
    tele_dec = p0.telemetry_decimation
    n_runs = len(profiles)
    result = BatchResult(profiles=profiles, overrides=overrides, t_s=ticks * dt, tau_d_nm=tau_d,
                         truth_t_s=truth_ticks * dt, metrics=[], reports=[],
                         passed=np.zeros(n_runs, bool), diverged=np.zeros(n_runs, bool))
    result._tau_d_truth = tau_d[truth_ticks]
    result._sp_tau_d = sp[:, 0].copy()
    result._sp = sp
    result._streams = streams if any(st is not None for st in streams) else []
    result._tele_t_s = ticks[tele_dec - 1:: tele_dec] * dt
    return result


def _diverged_report(p: Profile) -> Report:
    """A run whose state turned non-finite: no metrics but the sample count, failed."""
    metrics: dict[str, Any] = {"samples": int(p.n_ticks), "diverged": True, "bad_frames": 0,
                               "bad_frames_on_bus": 0, "stale_commands": 0, "mode": "batch",
                               "coverage": 1.0 if p.n_ticks else 0.0}
    return judge_metrics(metrics, p.limits + (COVERAGE_LIMIT,), p.name)
