"""bench.sim.batch: a vectorised batch reproduces the single offline runs (bench.sim.offline) it stands for."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.errors import ConfigError
from bench.profiles import load_profile
from bench.recording.reader import read_recording
from bench.report.judge import judge_recording, recording_codec, recording_profile, recording_series
from bench.sim.batch import SHARED_FIELDS, build_run_profiles, run_batch
from bench.sim.offline import simulate

LSB = 0.001  # MotorCommand TauM resolution, N m

SWEEP = [
    {},
    {"controller.eps_inv": 700},
    {"controller.eps_inv": 1100, "controller.feedforward": True},
    {"controller.model.k_nm_per_rad": 270, "rig.encoders.seed": 3,
     "rig.encoders.motor_noise_counts": 2.0, "rig.encoders.joint_noise_counts": 1.5},
    {"controller.transport_delay_ticks": 2, "rig.J_kgm2": 0.03, "controller.rate_cutoff_hz": math.inf,
     "controller.tau_max": 6.0},
]
EXTRA = {  # per-profile additions: per-run disturbances and link parameters on the weighted link
    "weighted_sine": [{"disturbances[0].seed": 7, "rig.link_mass_kg": 3.0, "rig.initial_spring_torque_nm": 0.5}],
    "hold_push": [{"disturbances[0].peak_nm": -2.5, "rig.joint_damping_nms": 0.2}],
}
# profile -> duration: long enough for the interesting part (the step at 0.05 s, a push at 0.5 s)
PROFILES = {"step": 0.2, "sine": 0.2, "hold_push": 0.6, "weighted_sine": 0.2}


def _single(profile, path):
    simulate(profile, path)
    rec = read_recording(path)
    series = recording_series(rec, recording_profile(rec), recording_codec(rec))
    return series, judge_recording(path)


def _metrics_agree(a: dict, b: dict) -> list[str]:
    bad = []
    for k, v in a.items():
        if k == "mode":
            continue
        w = b.get(k)
        if isinstance(v, float) and isinstance(w, float):
            if math.isnan(v) and math.isnan(w):
                continue
            if not (abs(v - w) <= max(1e-6 * abs(v), 1e-12)):
                bad.append(f"{k}: single {v!r} batch {w!r}")
        elif v != w:
            bad.append(f"{k}: single {v!r} batch {w!r}")
    return bad


@pytest.mark.parametrize("name", list(PROFILES))
def test_batch_equals_single_offline_runs(name, tmp_path):
    base = load_profile(name, [f"duration_s={PROFILES[name]}"])
    sets = SWEEP + EXTRA.get(name, [])
    res = run_batch(base, sets, keep_series=True, telemetry=True, chunk_size=3)  # 2 chunks
    assert res.n_runs == len(sets) and not res.diverged.any()
    for i, p in enumerate(res.profiles):
        single, report = _single(p, tmp_path / f"run{i}.mcap")
        batch = res.series(i)
        # the motor torque the driver sent, tick by tick
        assert single.tau_m_nm.shape == batch.tau_m_nm.shape == (base.n_ticks,)
        diff = np.abs(single.tau_m_nm - batch.tau_m_nm)
        assert np.nanmax(diff) <= LSB * (1 + 1e-9), f"run {i}: tau_m differs by {np.nanmax(diff)} N m"
        frac = float(np.mean(diff > 0.5 * LSB))
        if p.rig.kind == "locked":
            # pure IEEE arithmetic on both sides, same operations in the same order: bit-exact
            assert frac == 0.0, f"run {i}: {frac:.4%} of ticks differ"
        else:
            # the link model calls np.sin (batch) vs math.sin (single): identical on this platform's
            # numpy, but numpy does not promise it; allow a 0.5 % of ticks at most 1 LSB apart
            assert frac <= 0.005, f"run {i}: {frac:.4%} of ticks differ"
        for f in ("t_s", "tau_d_nm", "active", "saturated", "truth_t_s", "truth_tau_d_nm", "telemetry_t_s"):
            np.testing.assert_array_equal(getattr(single, f), getattr(batch, f), err_msg=f"run {i} {f}")
        for f in ("tau_s_nm", "truth_tau_s_nm", "truth_tau_ext_nm", "telemetry_tau_s_nm", "telemetry_v"):
            a, b = getattr(single, f), getattr(batch, f)
            assert a.shape == b.shape, f"run {i} {f}"
            tol = 1e-6 * np.max(np.abs(a)) if p.rig.kind != "locked" else 0.0
            np.testing.assert_allclose(a, b, rtol=0, atol=tol, err_msg=f"run {i} {f}")
        bad = _metrics_agree(report.metrics, res.metrics[i])
        assert not bad, f"run {i} ({res.overrides[i]}): " + "; ".join(bad)
        assert report.passed == bool(res.passed[i])
        assert [r.passed for r in report.results] == [r.passed for r in res.reports[i].results]


def test_sweep_actually_differs():
    """The sweep is not degenerate: the parameter sets give different torques and metrics."""
    base = load_profile("step", ["duration_s=0.2"])
    res = run_batch(base, SWEEP, keep_series=True)
    tm = res.array("tau_m_nm")
    assert tm.shape == (len(SWEEP), base.n_ticks)
    assert len({row.tobytes() for row in tm}) == len(SWEEP)
    assert len(set(res.metric("rms_error_nm"))) == len(SWEEP)
    assert res.array("saturated")[4].any()  # tau_max 6 N m on a 5 N m step saturates (the QP asks ~30 N m)


def test_chunking_and_keep_series_do_not_change_results():
    base = load_profile("sine", ["duration_s=0.1", "rig.encoders.motor_noise_counts=1.0"])
    sets = [{"controller.eps_inv": e, "rig.encoders.seed": i} for i, e in enumerate(np.linspace(500, 1500, 7))]
    a = run_batch(base, sets, chunk_size=2, keep_series=True)
    b = run_batch(base, sets, chunk_size=100)
    assert [m.items() for m in a.metrics] == [m.items() for m in b.metrics]
    np.testing.assert_array_equal(a.passed, b.passed)
    with pytest.raises(ValueError, match="keep_series"):
        b.series(0)
    c = run_batch(base, sets[3:4], keep_series=True)  # a run alone equals the same run inside a batch
    np.testing.assert_array_equal(c.series(0).tau_m_nm, a.series(3).tau_m_nm)


def test_string_overrides_equal_mapping_overrides():
    base = load_profile("step", ["duration_s=0.05"])
    a = run_batch(base, [{"controller.eps_inv": 700, "controller.feedforward": True}])
    b = run_batch(base, [["controller.eps_inv=700", "controller.feedforward=true"]])
    assert a.profiles == b.profiles and a.metrics == b.metrics


@pytest.mark.parametrize("override, field", [
    ({"duration_s": 0.1}, "duration_s"),
    ({"controller.rate_hz": 4000.0}, "controller.rate_hz"),
    ({"setpoint.rate_hz": 500.0}, "setpoint.rate_hz"),
    ({"setpoint.signal.amplitude_nm": 4.0}, "setpoint.signal"),
    ({"rig.substeps": 2}, "rig.substeps"),
    ({"rig.encoders.counts_per_rev": 4096}, "rig.encoders.counts_per_rev"),
    ({"truth_decimation": 2}, "truth_decimation"),
])
def test_shared_fields_must_be_equal(override, field):
    base = load_profile("step", ["duration_s=0.05"])
    with pytest.raises(ConfigError) as ei:
        run_batch(base, [{}, {"controller.eps_inv": 800}, override])
    assert ei.value.field == field
    assert "run 2" in str(ei.value) and field in str(ei.value)
    assert field in SHARED_FIELDS


def test_rig_kind_must_be_equal():
    base = load_profile("step", ["duration_s=0.05"])
    with pytest.raises(ConfigError) as ei:
        build_run_profiles(base, [{}, {"rig.kind": "weighted_link"}])
    assert ei.value.field == "rig.kind"


def test_shared_field_may_differ_from_base_if_all_runs_agree():
    base = load_profile("step")
    res = run_batch(base, [{"duration_s": 0.02}, {"duration_s": 0.02, "controller.eps_inv": 700}])
    assert res.n_ticks == 100


def test_invalid_inputs():
    base = load_profile("step", ["duration_s=0.05"])
    with pytest.raises(ConfigError, match="empty"):
        run_batch(base, [])
    with pytest.raises(ConfigError):
        run_batch(base, [{"controller.eps_inv": -3}])  # the profile validation, as load_profile --set
    with pytest.raises(ConfigError):
        run_batch(base, [{"controller.no_such_key": 1}])
    with pytest.raises(ConfigError):
        run_batch(base, [{}], chunk_size=0)


def test_parameter_the_driver_refuses_is_a_config_error():
    base = load_profile("step", ["duration_s=0.05"])
    # a value the driver's ParamSet range check refuses (EPS_INV in [1, 1e5]): the profile already
    # refuses it, and so does the batch given it directly, naming the field
    with pytest.raises(ConfigError, match=r"controller\.eps_inv.*outside the driver's range"):
        load_profile("step", ["controller.eps_inv=200000.0"])
    with pytest.raises(ConfigError, match="EPS_INV") as ei:
        run_batch(base, [{}, {"controller.eps_inv": 2e5}])
    assert "controller.eps_inv" in str(ei.value)


def test_one_period_encoder_timeout_is_healthy_in_both(tmp_path):
    # one control period is the shortest timeout the schema allows; it travels as float32(0.0002),
    # just below 0.0002 s, and the driver's freshness check tolerates that rounding: no fault, and the
    # batch (which refuses runs whose watchdogs would fire) agrees
    base = load_profile("step", ["duration_s=0.01", "timeouts.encoder_s=0.0002"])
    single = simulate(base, tmp_path / "w.mcap")
    assert single.driver_state == "DISABLED"  # disabled at the end of the run, never faulted
    res = run_batch(base, [{}])
    assert res.metrics[0]["samples"] == single.report.metrics["samples"]
