"""bench mutants: every shipped profile rejects the deliberately broken variants of the bench.

The matrix runs the shipped profiles at their shipped durations (0.3-4 s, one vectorised batch per
profile, ~25 s of CPU in all): shortened variants judge different runs (a 2 s chirp is another
profile), and the point is that *these* limits reject *these* mutants.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from bench.errors import ConfigError
from bench.mutants.catalog import MUTABLE_FIELDS, MUTANT_NAMES, MUTANTS, Mutant, mutant
from bench.mutants.matrix import NONE, matrix_ok, run_matrix
from bench.profiles import list_profiles, load_profile, load_profile_text
from bench.sim.batch import run_batch

#: what the issue asks to see caught, at least (mutant -> profiles)
MUST_FAIL = {
    "eps_halved": ("step", "sine", "chirp", "square", "weighted_sine", "hold_push", "chirp_ff"),
    "delay_5_ticks": ("sine", "step"),
    "setpoints_flat": ("chirp", "chirp_ff", "sine", "step", "square", "weighted_sine"),
    "setpoints_late_20ms": ("chirp", "chirp_ff", "sine", "step", "square", "weighted_sine"),
    "setpoints_dropped_half": tuple(list_profiles()),
    "feedforward_sign_flipped": ("chirp_ff",),
    "tau_max_one_third": ("step",),
    "rate_estimator_cutoff_10hz": ("chirp",),
}


@pytest.fixture(scope="module")
def rows():
    return run_matrix()


def test_matrix_is_ok_on_every_shipped_profile(rows):
    bad = [r.as_dict() for r in rows if not r.ok]
    assert not bad, bad
    assert matrix_ok(rows)
    assert {r.profile for r in rows} == set(list_profiles())
    assert {(r.mutant, r.profile) for r in rows} == {(m, p) for m in (NONE, *MUTANT_NAMES) for p in list_profiles()}


def test_the_mutants_the_issue_names_are_caught(rows):
    by = {(r.mutant, r.profile): r for r in rows}
    for m, profiles in MUST_FAIL.items():
        for p in profiles:
            r = by[(m, p)]
            assert r.verdict == "FAIL" and r.failed_limits, r.as_dict()
    # the holes of issue 13, each caught by the check that was missing
    assert "setpoint_fidelity_max_nm <= 0.001" in by[("setpoints_flat", "chirp")].failed_limits
    assert "bandwidth_hz >= 20" in by[("setpoints_flat", "chirp")].failed_limits  # no input: no bandwidth
    assert by[("setpoints_late_20ms", "sine")].failed_limits == ("setpoint_fidelity_max_nm <= 0.001",)
    assert "setpoints_missing == 0" in by[("setpoints_dropped_half", "hold_push")].failed_limits
    assert "zero_effort_transient_fraction >= 0.4" in by[("tau_max_one_third", "step")].failed_limits


def test_every_exemption_is_explained_and_not_stale(rows):
    exempt = [r for r in rows if r.verdict == "EXEMPT"]
    assert exempt
    for r in exempt:
        assert r.reason and len(r.reason) > 20, r.as_dict()
        if r.observed is None:  # structural: the mutant is the identity here
            assert r.reason.startswith("not applicable: ")
        else:  # from the profile's reviewed list: run anyway, and really not caught
            assert r.observed == "PASS" and not r.stale, r.as_dict()
            assert r.mutant in {e.mutant for e in load_profile(r.profile).mutant_exemptions}


def test_loosened_limit_lets_a_mutant_pass_and_the_matrix_fails():
    loose = ["limits.rms_error_nm=<= 1", "limits.max_error_nm=<= 1"]
    rows = run_matrix(["sine"], only=["eps_halved"], overrides=loose)
    verdicts = {r.mutant: r.verdict for r in rows}
    assert verdicts == {NONE: "PASS", "eps_halved": "PASS"}
    assert not matrix_ok(rows)
    assert matrix_ok(run_matrix(["sine"], only=["eps_halved"]))


def test_failing_unmutated_profile_fails_the_matrix():
    rows = run_matrix(["step"], only=["tau_max_one_third"], overrides=["limits.overshoot_pct=<= 0.5"])
    assert rows[0].mutant == NONE and rows[0].verdict == "FAIL"
    assert not matrix_ok(rows)


def test_stale_exemption_fails_the_matrix(tmp_path):
    text = open(load_profile("sine").source).read() + (
        "  - mutant: eps_halved\n    reason: claimed uncatchable, but the rms limit catches it\n")
    p = tmp_path / "sine.yaml"
    p.write_text(text)
    rows = run_matrix([str(p)], only=["eps_halved"])
    r = [r for r in rows if r.mutant == "eps_halved"][0]
    assert r.verdict == "EXEMPT" and r.observed == "FAIL" and r.stale
    assert not matrix_ok(rows)


def test_mutants_cannot_touch_limits_signal_or_duration():
    for m in MUTANTS:
        for name in list_profiles():
            for o in m.override_strings(load_profile(name)):
                assert o.partition("=")[0] in MUTABLE_FIELDS
    bad = Mutant("loosen", "edits a limit", overrides=lambda p: ("limits.rms_error_nm=<= 9",))
    with pytest.raises(ValueError, match="may not override limits.rms_error_nm"):
        bad.override_strings(load_profile("sine"))


def test_stream_hook_identity_is_the_unmutated_run_and_drops_are_held():
    base = load_profile("sine", ["duration_s=0.05"])
    same = lambda table, p: (table, np.ones(table.shape[0], bool))  # noqa: E731
    res = run_batch(base, [{}, {}, {}], keep_series=True,
                    setpoint_streams=[None, same, mutant("setpoints_dropped_half").stream])
    a, b, c = res.series(0), res.series(1), res.series(2)
    np.testing.assert_array_equal(a.tau_m_nm, b.tau_m_nm)  # the per-run stream path computes the same
    assert res.metrics[0] == res.metrics[1]
    np.testing.assert_array_equal(c.setpoint_index, np.arange(0, 50, 2))
    m = base.setpoint_decimation
    odd = (np.arange(res.n_ticks) // m) % 2 == 1
    np.testing.assert_array_equal(c.tau_d_nm[odd], c.tau_d_nm[np.nonzero(odd)[0] - m])  # held one period
    assert res.metrics[2]["setpoints_missing"] == 25


def test_exemption_list_is_validated():
    good = open(load_profile("sine").source).read()
    with pytest.raises(ConfigError, match="mutant_exemptions") as ei:
        load_profile_text(good.replace("mutant: tau_max_one_third", "mutant: no_such_mutant"), source="x.yaml")
    assert "no_such_mutant" in str(ei.value)
    dup = good + "  - mutant: tau_max_one_third\n    reason: again\n"
    with pytest.raises(ConfigError, match="exempted twice"):
        load_profile_text(dup, source="x.yaml")
    with pytest.raises(ConfigError, match="reason"):
        load_profile_text(good + "  - mutant: eps_halved\n", source="x.yaml")


def test_cli_json_rows_and_bad_input():
    p = subprocess.run([sys.executable, "-m", "bench.cli", "mutants", "--profile", "step", "--only",
                        "tau_max_one_third", "--only", "feedforward_sign_flipped", "--json"],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    rows = json.loads(p.stdout)
    assert [(r["mutant"], r["verdict"]) for r in rows] == [
        (NONE, "PASS"), ("tau_max_one_third", "FAIL"), ("feedforward_sign_flipped", "EXEMPT")]
    assert set(rows[1]) == {"mutant", "profile", "verdict", "failed_limits"}
    assert rows[2]["reason"].startswith("not applicable")
    p = subprocess.run([sys.executable, "-m", "bench.cli", "mutants", "--only", "nope"],
                       capture_output=True, text=True)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "unknown mutant 'nope'" in p.stderr
    loose = subprocess.run([sys.executable, "-m", "bench.cli", "mutants", "--profile", "sine", "--only",
                            "eps_halved", "--set", "limits.rms_error_nm=<= 1", "--set", "limits.max_error_nm=<= 1"],
                           capture_output=True, text=True)
    assert loose.returncode == 1 and "NOT CAUGHT" in loose.stdout
