"""Robustness sweeps and controller comparison (issue 10): `bench sweep`, `bench compare`, in process.

The Dask executor is tested on a real LocalCluster in tests/test_study_dask.py.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from bench.cli import app
from bench.profiles import Limit, load_profile
from bench.sim.batch import build_run_profiles, run_batch
from bench.study.compare import compare
from bench.study.controllers import available_controllers, controller_profiles, parse_controllers
from bench.study.design import make_design
from bench.study.dists import parse_dist
from bench.study.errors import StudyConfigError
from bench.study.sweep import SweepReducer, metric_sense, plan_tasks, run_chunk, run_study

SHORT = ["duration_s=0.1"]
VARY = ["rig.k_nm_per_rad=pct(20)", "controller.transport_delay_ticks=uniform(0,2)"]


def _step():
    return load_profile("step", SHORT)


def _values(red: SweepReducer) -> dict:
    return {c: {k: v.copy() for k, v in d.items()} for c, d in red.values.items()}


def _assert_same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for c in a:
        assert a[c].keys() == b[c].keys()
        for k in a[c]:
            assert np.array_equal(a[c][k], b[c][k], equal_nan=True), (c, k)


# --------------------------------------------------------------------------------------- distributions
def test_distributions_draw_in_their_ranges():
    rng = np.random.default_rng(5)
    u = parse_dist("uniform(2,3)", key="x")
    x = np.array([u.draw(rng, 0.0, False) for _ in range(500)])
    assert x.min() >= 2.0 and x.max() < 3.0 and x.std() > 0.2
    p = parse_dist("pct(20)", key="x")
    y = np.array([p.draw(rng, 300.0, False) for _ in range(500)])
    assert y.min() >= 240.0 and y.max() <= 360.0 and y.min() < 250.0 and y.max() > 350.0
    n = parse_dist(" normal( 1 , 0.5 )", key="x")
    z = np.array([n.draw(rng, 0.0, False) for _ in range(2000)])
    assert abs(z.mean() - 1.0) < 0.05 and abs(z.std() - 0.5) < 0.05
    ticks = parse_dist("uniform(0,2)", key="d", integer=True)
    assert {ticks.draw(rng, 0, True) for _ in range(200)} == {0, 1, 2}


@pytest.mark.parametrize("text, needle", [
    ("pct(0)", "0 < p < 100"), ("pct(100)", "0 < p < 100"), ("uniform(3,3)", "a < b"), ("uniform(4,3)", "a < b"),
    ("normal(300,-1)", "sigma > 0"), ("normal(300,0)", "sigma > 0"), ("gauss(1,2)", "expected uniform"),
    ("uniform(1)", "expected uniform"), ("pct(x)", "expected uniform"), ("uniform(0,inf)", "expected uniform"),
])
def test_bad_distributions_name_the_option_and_reason(text, needle):
    with pytest.raises(StudyConfigError, match="--vary") as e:
        parse_dist(text, key="rig.k_nm_per_rad")
    assert needle in str(e.value) and e.value.field == "--vary"


def test_integer_field_needs_integer_uniform_bounds():
    with pytest.raises(StudyConfigError, match="integer field"):
        make_design(_step(), ["controller.transport_delay_ticks=uniform(0,1.5)"], samples=2, seed=0)


# --------------------------------------------------------------------------------------- design
def test_draws_depend_only_on_seed_and_sample_index():
    p = _step()
    a = make_design(p, VARY, samples=10, seed=7)
    b = make_design(p, VARY, samples=30, seed=7)
    c = make_design(p, VARY, samples=10, seed=8)
    assert [a.overrides(i) for i in range(10)] == [b.overrides(i) for i in range(10)]
    assert a.overrides(3) != c.overrides(3)
    ks = [a.overrides(i)["rig.k_nm_per_rad"] for i in range(10)]
    assert len(set(ks)) == 10 and all(240.0 <= k <= 360.0 for k in ks)


def _as_set(overrides: dict) -> list[str]:
    return [f"{k}={v!r}" for k, v in overrides.items()]


def test_varying_the_rig_keeps_the_controller_on_the_nominal_model():
    # the shipped file leaves controller.model null ("the rig's value"): loading it with a sample's
    # overrides as --set, only the design's pinning stands between a varied rig and a controller
    # handed the true plant
    p = _step()
    d = make_design(p, ["rig.k_nm_per_rad=pct(20)", "rig.J_kgm2=pct(10)"], samples=4, seed=1)
    runs = [load_profile("step", [*SHORT, *_as_set(d.overrides(i))]) for i in range(4)]
    assert len({r.rig.k_nm_per_rad for r in runs}) == 4 and len({r.rig.J_kgm2 for r in runs}) == 4
    assert all(r.controller.model.k_nm_per_rad == 300.0 and r.controller.model.J_kgm2 == 0.025 for r in runs)
    batch_runs, _ = build_run_profiles(p, [d.overrides(i) for i in range(4)])  # the batch's own path
    assert [r.rig for r in batch_runs] == [r.rig for r in runs]
    assert [r.controller.model for r in batch_runs] == [r.controller.model for r in runs]
    # varying the controller's model is explicit
    d2 = make_design(p, ["controller.model.k_nm_per_rad=pct(20)"], samples=3, seed=1)
    runs2 = [load_profile("step", [*SHORT, *_as_set(d2.overrides(i))]) for i in range(3)]
    assert len({r.controller.model.k_nm_per_rad for r in runs2}) == 3
    assert {r.rig.k_nm_per_rad for r in runs2} == {300.0}


def test_set_defines_the_nominal_model():
    p = load_profile("step", [*SHORT, "rig.k_nm_per_rad=330"])
    d = make_design(p, ["rig.k_nm_per_rad=pct(5)"], samples=2, seed=0)
    assert dict(d.pins)["controller.model.k_nm_per_rad"] == 330.0


@pytest.mark.parametrize("vary, needle", [
    ("rig.foo=pct(2)", "not a field"), ("rig.link_mass_kg=pct(2)", "not a field"),
    ("rig.kind=pct(2)", "not a numeric field"), ("controller.feedforward=pct(2)", "not a numeric field"),
    ("rig.k_nm_per_rad", "expected KEY=DIST"), ("=pct(2)", "expected KEY=DIST"), ("rig..k=pct(2)", "malformed"),
])
def test_bad_keys_are_refused(vary, needle):
    with pytest.raises(StudyConfigError, match=needle):
        make_design(_step(), [vary], samples=2, seed=0)


def test_key_varied_twice_and_bad_counts_are_refused():
    with pytest.raises(StudyConfigError, match="twice"):
        make_design(_step(), ["rig.b_nms=pct(2)", "rig.b_nms=pct(3)"], samples=2, seed=0)
    for n in (0, -3):
        with pytest.raises(StudyConfigError, match="--samples"):
            make_design(_step(), VARY, samples=n, seed=0)
    with pytest.raises(StudyConfigError, match="--seed"):
        make_design(_step(), VARY, samples=2, seed=-1)


# --------------------------------------------------------------------------------------- evaluation
def test_sweep_equals_run_batch_on_the_same_overrides_whatever_the_chunking():
    p = _step()
    d = make_design(p, VARY + ["rig.encoders.motor_noise_counts=uniform(0,2)", "rig.encoders.seed=uniform(0,999)"],
                    samples=9, seed=3)
    profs = controller_profiles(p, ["res_clf_qp"])
    reds = []
    for chunk in (9, 4, 1):
        red = SweepReducer(profs, 9)
        run_study(profs, d, chunk_runs=chunk, reducer=red)
        reds.append(_values(red))
    _assert_same(reds[0], reds[1])
    _assert_same(reds[0], reds[2])
    ref = run_batch(p, [d.overrides(i) for i in range(9)])  # the grid sweep's engine, directly
    assert np.array_equal(reds[0]["res_clf_qp"]["rms_error_nm"], ref.metric("rms_error_nm"))
    assert len(set(ref.metric("rms_error_nm"))) > 1  # the samples really differ


def test_summary_does_not_depend_on_arrival_order():
    p = _step()
    d = make_design(p, VARY, samples=8, seed=2)
    profs = controller_profiles(p, ["res_clf_qp"])
    results = [run_chunk(t) for t in plan_tasks(profs, d, 3)]
    fwd, rev = SweepReducer(profs, 8), SweepReducer(profs, 8)
    for r in results:
        fwd.add(r)
    for r in reversed(results):
        rev.add(r)
    assert fwd.summary(p.limits).as_dict() == rev.summary(p.limits).as_dict()
    s = fwd.summary(p.limits)
    x = fwd.values["res_clf_qp"]["rms_error_nm"]
    m = s.controllers["res_clf_qp"].metrics["rms_error_nm"]
    assert (m.p5, m.p50, m.p95) == tuple(np.percentile(x, [5, 50, 95]))
    assert m.worst == x.max()  # rms_error_nm <= 0.75: larger is worse
    assert s.controllers["res_clf_qp"].passed == int(fwd.passed["res_clf_qp"].sum())


def test_worst_follows_the_direction_the_limit_judges():
    lims = (Limit("a", "<=", 1.0), Limit("b", ">=", 0.4), Limit("c", ">=", 30.0), Limit("c", "<=", 45.0),
            Limit("d", "==", 0.0))
    assert metric_sense("a", lims) == ("max", ())
    assert metric_sense("b", lims) == ("min", ())
    assert metric_sense("c", lims) == ("band", (30.0, 45.0))
    assert metric_sense("d", lims) == ("target", (0.0,))
    assert metric_sense("bandwidth_hz", ()) == ("min", ())
    assert metric_sense("zero_effort_fraction", ()) is None
    from bench.study.sweep import _worst

    x = np.array([31.0, 44.0, 29.0, 40.0])
    assert _worst(x, ("band", (30.0, 45.0))) == 29.0
    assert _worst(np.array([-0.2, 0.1, 0.5]), ("target", (0.0,))) == 0.5
    assert _worst(x, ("min", ())) == 29.0 and _worst(x, ("max", ())) == 44.0


def test_a_drawn_value_the_profile_refuses_names_the_samples():
    p = _step()
    d = make_design(p, ["rig.k_nm_per_rad=normal(300,400)"], samples=6, seed=4)
    with pytest.raises(StudyConfigError, match=r"samples 0\.\.5.*rig.k_nm_per_rad.*must be > 0"):
        run_study(controller_profiles(p, ["res_clf_qp"]), d)


# --------------------------------------------------------------------------------------- controllers
def test_controllers_option():
    p = _step()
    assert parse_controllers(None, p) == ("res_clf_qp",)
    assert parse_controllers(["res_clf_qp,pd", "pd_dob,pd"]) == ("res_clf_qp", "pd", "pd_dob")
    for bad, needle in ((["lqr"], "unknown controller"), (["res_clf_qp,,pd"], "empty controller name")):
        with pytest.raises(StudyConfigError, match=needle) as e:
            parse_controllers(bad)
        assert e.value.field == "--controllers"


def test_each_controller_runs_the_same_samples_with_its_own_kind():
    p = _step()
    d = make_design(p, VARY, samples=5, seed=9)
    profs = controller_profiles(p, ["res_clf_qp", "pd", "pd_dob"])
    assert {n: q.controller.kind for n, q in profs.items()} == {"res_clf_qp": "res_clf_qp", "pd": "pd",
                                                                "pd_dob": "pd_dob"}
    red = SweepReducer(profs, 5)
    run_study(profs, d, chunk_runs=2, reducer=red)
    for name in profs:  # each controller's runs are run_batch on its own profile with the same overrides
        ref = run_batch(profs[name], [d.overrides(i) for i in range(5)])
        assert np.array_equal(red.values[name]["rms_error_nm"], ref.metric("rms_error_nm")), name
    assert not np.array_equal(red.values["pd"]["rms_error_nm"], red.values["res_clf_qp"]["rms_error_nm"])


# --------------------------------------------------------------------------------------- CLI
def _invoke(args):
    return CliRunner().invoke(app, [str(a) for a in args])


def test_cli_sweep_json_shape_and_exit_code(tmp_path):
    png = tmp_path / "h.png"
    r = _invoke(["sweep", "step", "--set", "duration_s=0.1", "--samples", "6", "--seed", "1",
                 *sum((["--vary", v] for v in VARY), []), "--json", "--png", png])
    out = json.loads(r.stdout)
    assert out["runs"] == 6 and set(out["controllers"]) == {"res_clf_qp"}
    c = out["controllers"]["res_clf_qp"]
    assert 0.0 <= c["pass_rate"] <= 1.0
    assert {"p5", "p50", "p95", "worst"} <= set(c["metrics"]["rms_error_nm"])
    m = c["metrics"]["rms_error_nm"]
    assert m["p5"] <= m["p50"] <= m["p95"] <= m["worst"]
    assert r.exit_code == (0 if c["pass_rate"] == 1.0 else 1)
    assert png.stat().st_size > 10_000


@pytest.mark.parametrize("args, needle", [
    (["--samples", "0", "--vary", "rig.b_nms=pct(5)"], "--samples"),
    (["--samples", "-4", "--vary", "rig.b_nms=pct(5)"], "--samples"),
    (["--samples", "2", "--vary", "rig.nope=pct(5)"], "--vary"),
    (["--samples", "2", "--vary", "rig.b_nms=uniform(1,1)"], "a < b"),
    (["--samples", "2", "--vary", "rig.b_nms=normal(1,-2)"], "sigma > 0"),
    (["--samples", "2", "--vary", "rig.b_nms=pct(5)", "--controllers", "lqr"], "--controllers"),
    (["--samples", "2", "--vary", "rig.b_nms=pct(5)", "--dask", "local:0"], "--dask"),
    (["--samples", "2", "--vary", "rig.b_nms=pct(5)", "--dask", "udp://x:1"], "--dask"),
    (["--samples", "2", "--vary", "rig.b_nms=pct(5)", "--chunk", "0"], "--chunk"),
])
def test_cli_sweep_bad_input_is_one_line_exit_2(args, needle):
    r = _invoke(["sweep", "step", "--set", "duration_s=0.1", *args])
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], r.stderr
    assert "Traceback" not in r.output


def test_cli_compare_rows_and_plot(tmp_path):
    png = tmp_path / "c.png"
    r = _invoke(["compare", "step", "sine", "--set", "duration_s=0.2", "--json", "--png", png])
    rows = json.loads(r.stdout)
    ctrls = available_controllers()
    assert ctrls == ("res_clf_qp", "pd", "pd_dob")
    assert [(x["profile"], x["controller"]) for x in rows] == [(p, c) for p in ("step", "sine") for c in ctrls]
    assert all({"profile", "controller", "passed", "metrics"} <= set(x) for x in rows)
    for x in rows[len(ctrls):]:
        ref = run_batch(load_profile("sine", ["duration_s=0.2", f"controller.kind={x['controller']}"]), [{}])
        assert x["metrics"]["rms_error_nm"] == ref.metrics[0]["rms_error_nm"]
        assert x["passed"] == bool(ref.passed[0])
    assert len({x["metrics"]["rms_error_nm"] for x in rows[len(ctrls):]}) == 3
    assert r.exit_code == (0 if all(x["passed"] for x in rows) else 1)
    assert png.stat().st_size > 10_000
    table = _invoke(["compare", "step", "--set", "duration_s=0.2"]).stdout
    assert "res_clf_qp" in table and "settling_time_s <= 0.025" in table


def test_cli_compare_bad_options():
    for args, needle in ((["--mode", "fast"], "--mode"), (["--controllers", "pd_dob,lqr"], "--controllers"),
                         (["--controllers", "pd,"], "--controllers")):
        r = _invoke(["compare", "step", *args])
        assert r.exit_code == 2 and needle in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


@pytest.mark.slow
def test_compare_lockstep_equals_offline(tmp_path):
    p = load_profile("step", ["duration_s=0.1"])
    off = compare([p], ["res_clf_qp"], mode="offline")[0]
    lock = compare([p], ["res_clf_qp"], mode="lockstep", out_dir=tmp_path)[0]
    assert lock.recording is not None and lock.verdict in ("PASS", "FAIL")
    for k in ("rms_error_nm", "settling_time_s", "overshoot_pct", "tau_m_chatter_rms_nm"):
        assert lock.metrics[k] == off.metrics[k], k
    assert np.array_equal(lock.series.tau_s_nm, off.series.tau_s_nm)


@pytest.mark.slow
def test_sweep_progress_bar_on_a_terminal_only():
    import subprocess
    import sys

    from test_progress import _stderr_on_a_terminal

    cmd = [sys.executable, "-m", "bench.cli", "sweep", "step", "--set", "duration_s=0.1", "--samples", "4",
           "--vary", "rig.k_nm_per_rad=pct(10)", "--chunk", "2"]
    rc, err = _stderr_on_a_terminal(cmd)
    assert rc in (0, 1) and "sweep step: 4 x 1 runs" in err and "100%" in err, err[-2000:]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert p.returncode in (0, 1) and "%" not in p.stderr, p.stderr
