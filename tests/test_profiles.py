"""Profile schema, loader, overrides and round trip."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest
import yaml

from bench.errors import ConfigError
from bench.profiles import (
    Limit,
    Profile,
    list_profiles,
    load_profile,
    load_profile_text,
    profile_to_dict,
)

SHIPPED = ["chirp", "hold_push", "sine", "square", "step", "weighted_sine"]

MINIMAL = """
duration_s: 1.0
controller: {eps_inv: 900, tau_max: 30}
setpoint: {signal: {type: constant, value_nm: 1.0}}
"""


def _write(tmp_path: Path, text: str, name: str = "p.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _err(tmp_path: Path, text: str, overrides=()) -> ConfigError:
    p = _write(tmp_path, text)
    with pytest.raises(ConfigError) as ei:
        load_profile(str(p), overrides)
    return ei.value


def _step_dict() -> dict:
    return yaml.safe_load(Path(load_profile("step").source).read_text())


# --- shipped profiles ----------------------------------------------------------------------------
def test_list_profiles_has_all_shipped():
    assert set(SHIPPED) <= set(list_profiles())


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_profile_loads(name):
    p = load_profile(name)
    assert isinstance(p, Profile)
    assert p.name == name and p.description
    assert p.controller.eps_inv == 900.0
    assert p.limits, "every shipped profile has limits"
    assert p.controller.rate_hz % p.setpoint.rate_hz == 0
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.duration_s = 1.0  # type: ignore[misc]


@pytest.mark.parametrize("name", SHIPPED)
def test_round_trip(name):
    p = load_profile(name)
    d = profile_to_dict(p)
    text = yaml.safe_dump(d, sort_keys=False)
    assert load_profile_text(text, "<rt>") == p
    assert profile_to_dict(load_profile_text(text, "<rt>")) == d


def test_round_trip_with_everything(tmp_path):
    p = load_profile(
        "weighted_sine",
        [
            "controller.tau_max=.inf",
            "controller.rate_cutoff_hz=.inf",
            "controller.Q=[[2.0, 0.5], [0.5, 1.0]]",
            "controller.model.k_nm_per_rad=250",
            "limits.rms_error_nm={min: 0.0, max: 0.3}",
            "setpoint.signal={type: sum, terms: [{type: sine, amplitude_nm: 1, freq_hz: 2},"
            " {type: sequence, segments: [{duration_s: 1, signal: {type: ramp, end_nm: 2, t1_s: 0.5}}]}]}",
        ],
    )
    assert p.controller.tau_max == math.inf
    assert p.controller.model.k_nm_per_rad == 250.0 and p.controller.model.J_kgm2 == p.rig.J_kgm2
    assert load_profile_text(yaml.safe_dump(profile_to_dict(p)), "<rt>") == p


def test_defaults_filled_and_name_from_stem(tmp_path):
    p = load_profile(str(_write(tmp_path, MINIMAL, "my_exp.yaml")))
    assert p.name == "my_exp"
    assert p.rig.kind == "locked" and p.rig.substeps == 4 and p.rig.encoders.counts_per_rev == 2**18
    assert p.controller.feedforward is False and p.controller.rate_hz == 5000.0
    assert p.setpoint.rate_hz == 1000.0 and p.setpoint_decimation == 5
    assert p.timeouts.encoder_s == 0.0006 and p.truth_decimation == 5
    assert p.controller.model.k_nm_per_rad == p.rig.k_nm_per_rad
    assert p.disturbances == () and p.limits == ()


def test_step_profile_values():
    p = load_profile("step")
    s = p.setpoint.signal
    assert (s.evaluate(0.0)[0], s.evaluate(0.05)[0]) == (0.0, 5.0)
    assert p.controller.tau_max == 30.0 and p.duration_s == 0.3


# --- overrides -----------------------------------------------------------------------------------
def test_overrides_change_values():
    p = load_profile("step", ["controller.eps_inv=1100", "controller.feedforward=true", "setpoint.signal.amplitude_nm=3"])
    assert p.controller.eps_inv == 1100.0
    assert p.controller.feedforward is True
    assert p.setpoint.signal.amplitude_nm == 3.0
    assert load_profile("step").controller.eps_inv == 900.0  # file untouched


def test_override_list_index_and_inf():
    p = load_profile("hold_push", ["disturbances[1].peak_nm=-2.5", "controller.tau_max=.inf"])
    assert p.disturbances[1].peak_nm == -2.5
    assert p.controller.tau_max == math.inf


def test_override_creates_missing_section(tmp_path):
    p = load_profile(str(_write(tmp_path, MINIMAL)), ["rig.encoders.seed=7", "timeouts.setpoint_s=0.01"])
    assert p.rig.encoders.seed == 7 and p.timeouts.setpoint_s == 0.01


@pytest.mark.parametrize(
    "override, field",
    [
        ("controller.eps_invv=900", "controller.eps_invv"),
        ("controler.eps_inv=900", "controler"),
        ("disturbances[9].peak_nm=1", "disturbances[9]"),
        ("duration_s.x=1", "duration_s.x"),
        ("controller.eps_inv=-5", "controller.eps_inv"),
        ("controller.eps_inv=true", "controller.eps_inv"),
    ],
)
def test_bad_override_names_override(override, field):
    with pytest.raises(ConfigError) as ei:
        load_profile("hold_push", [override])
    e = ei.value
    assert e.source == "<override>" and e.field == field
    assert override in str(e) and field in str(e)


@pytest.mark.parametrize("override", ["noequals", "a..b=1", "=3", "a[x]=1"])
def test_malformed_override(override):
    with pytest.raises(ConfigError) as ei:
        load_profile("step", [override])
    assert ei.value.source == "<override>"


# --- validation errors name file and field ----------------------------------------------------
def _mutate(tmp_path, fn):
    d = _step_dict()
    fn(d)
    return _err(tmp_path, yaml.safe_dump(d))


CASES = {
    "unknown_key": (lambda d: d["controller"].__setitem__("eps", 1), "controller.eps", "allowed keys"),
    "unknown_top": (lambda d: d.__setitem__("durration_s", 1), "durration_s", "duration_s"),
    "wrong_type": (lambda d: d["controller"].__setitem__("eps_inv", "900"), "controller.eps_inv", "number"),
    "bool_number": (lambda d: d["controller"].__setitem__("eps_inv", True), "controller.eps_inv", "boolean"),
    "bool_int": (lambda d: d["rig"].__setitem__("substeps", True), "rig.substeps", "integer"),
    "float_int": (lambda d: d["rig"].__setitem__("substeps", 1.5), "rig.substeps", "integer"),
    "eps_zero": (lambda d: d["controller"].__setitem__("eps_inv", 0), "controller.eps_inv", "> 0"),
    "neg_stiffness": (lambda d: d["rig"].__setitem__("k_nm_per_rad", -1.0), "rig.k_nm_per_rad", "> 0"),
    "nan": (lambda d: d["rig"].__setitem__("J_kgm2", float("nan")), "rig.J_kgm2", "NaN"),
    "inf": (lambda d: d.__setitem__("duration_s", float("inf")), "duration_s", "finite"),
    "tau_max_big": (lambda d: d["controller"].__setitem__("tau_max", 40), "controller.tau_max", "<= 32"),
    "missing": (lambda d: d["controller"].pop("eps_inv"), "controller.eps_inv", "missing"),
    "missing_signal_field": (
        lambda d: d["setpoint"]["signal"].pop("amplitude_nm"),
        "setpoint.signal.amplitude_nm",
        "missing",
    ),
    "rate_divide": (lambda d: d["setpoint"].__setitem__("rate_hz", 700.0), "setpoint.rate_hz", "divide"),
    "rate_faster": (lambda d: d["setpoint"].__setitem__("rate_hz", 10000.0), "setpoint.rate_hz", "divide"),
    "dist_locked": (
        lambda d: d.__setitem__("disturbances", [{"type": "push", "t_s": 0.1, "peak_nm": 1, "duration_s": 0.1}]),
        "disturbances",
        "weighted_link",
    ),
    "link_on_locked": (lambda d: d["rig"].__setitem__("link_mass_kg", 1.0), "rig.link_mass_kg", "weighted_link"),
    "peak_too_big": (
        lambda d: d["setpoint"]["signal"].update(amplitude_nm=30.0, offset_nm=5.0),
        "setpoint.signal",
        "32.7",
    ),
    "bad_metric": (lambda d: d["limits"].__setitem__("rms_err", "<= 1"), "limits.rms_err", "rms_error_nm"),
    "bad_limit": (lambda d: d["limits"].__setitem__("rms_error_nm", "=< 1"), "limits.rms_error_nm", "op"),
    "bad_signal_type": (lambda d: d["setpoint"]["signal"].__setitem__("type", "saw"), "setpoint.signal.type", "chirp"),
    "q_not_spd": (
        lambda d: d["controller"].__setitem__("Q", [[1.0, 2.0], [2.0, 1.0]]),
        "controller.Q",
        "positive definite",
    ),
    "q_asym": (lambda d: d["controller"].__setitem__("Q", [[1.0, 0.1], [0.0, 1.0]]), "controller.Q", "symmetric"),
    "timeout_short": (
        lambda d: d.__setitem__("timeouts", {"encoder_s": 0.0001}),
        "timeouts.encoder_s",
        "control period",
    ),
    "cpr": (lambda d: d["rig"]["encoders"].__setitem__("counts_per_rev", 2**19), "rig.encoders.counts_per_rev", "<="),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_validation_error_names_file_and_field(tmp_path, case):
    fn, field, words = CASES[case]
    e = _mutate(tmp_path, fn)
    assert e.field == field
    assert str(tmp_path / "p.yaml") in str(e)
    assert field in str(e)
    assert words in str(e)


@pytest.mark.parametrize("value", [0.0, -1.0])
def test_run_duration_not_positive_is_refused(tmp_path, value):
    e = _err(tmp_path, MINIMAL.replace("duration_s: 1.0", f"duration_s: {value}"))
    assert e.field == "duration_s"
    assert "must be > 0" in str(e) and str(tmp_path / "p.yaml") in str(e)


@pytest.mark.parametrize("value", [0.0, -0.2])
def test_push_duration_not_positive_is_refused(tmp_path, value):
    d = yaml.safe_load(Path(load_profile("hold_push").source).read_text())
    assert d["disturbances"][1]["type"] == "push"
    d["disturbances"][1]["duration_s"] = value
    e = _err(tmp_path, yaml.safe_dump(d))
    assert e.field == "disturbances[1].duration_s"
    assert "must be > 0" in str(e)


def test_disturbance_errors_indexed(tmp_path):
    d = yaml.safe_load(Path(load_profile("hold_push").source).read_text())
    d["disturbances"][2]["peak_nm"] = "big"
    e = _err(tmp_path, yaml.safe_dump(d))
    assert e.field == "disturbances[2].peak_nm"
    d["disturbances"][2]["peak_nm"] = 1.0
    d["disturbances"][3]["t_end_s"] = 1.0  # before t_start_s
    e = _err(tmp_path, yaml.safe_dump(d))
    assert e.field == "disturbances[3].t_end_s"
    d["disturbances"][3]["t_end_s"] = 3.5
    d["disturbances"][0]["ramp_s"] = 0.05  # half_sine has no ramp
    assert _err(tmp_path, yaml.safe_dump(d)).field == "disturbances[0].ramp_s"


def test_bad_yaml_has_line_column(tmp_path):
    e = _err(tmp_path, "duration_s: 1\ncontroller: {eps_inv: 900\n")
    assert str(tmp_path / "p.yaml") in str(e) and "line" in str(e) and "column" in str(e)


def test_duplicate_key_rejected(tmp_path):
    e = _err(tmp_path, MINIMAL + "duration_s: 2\n")
    assert "duplicate" in str(e) and "line" in str(e)


@pytest.mark.parametrize("text", ["", "- 1\n- 2\n", "42\n", "just text\n", "null\n"])
def test_non_mapping_top(tmp_path, text):
    e = _err(tmp_path, text)
    assert "mapping" in str(e) and str(tmp_path / "p.yaml") in str(e)


def test_impossible_timestamp_is_config_error(tmp_path):
    _err(tmp_path, MINIMAL + "description: 2020-13-45\n")


def test_unknown_profile_name_lists_available():
    with pytest.raises(ConfigError) as ei:
        load_profile("no_such_profile")
    assert "step" in str(ei.value)


def test_missing_file():
    with pytest.raises(ConfigError):
        load_profile("/nonexistent/x.yaml")


def test_recursive_alias_is_config_error():
    text = MINIMAL.replace("{type: constant, value_nm: 1.0}", "&s {type: sum, terms: [*s]}")
    with pytest.raises(ConfigError) as ei:
        load_profile_text(text, "<t>")
    assert "setpoint.signal" in str(ei.value)


# --- limits --------------------------------------------------------------------------------------
def test_limit_check():
    assert Limit("max_error_nm", "<=", 0.2).check(0.2)
    assert not Limit("max_error_nm", "<", 0.2).check(0.2)
    assert Limit("bandwidth_hz", ">=", 20).check(25)
    assert not Limit("bandwidth_hz", ">", 20).check(20)
    assert Limit("rejected_frames", "==", 0).check(0)
    for op in ("<=", "<", ">=", ">", "=="):
        assert not Limit("x", op, 1.0).check(float("nan"))
    assert not Limit("x", "<=", 1.0).check(None)


def test_limit_min_max(tmp_path):
    p = load_profile_text(MINIMAL + "limits: {overshoot_pct: {min: 0, max: 10}, latency_p99_us: '<500'}", "<t>")
    assert p.limits == (
        Limit("overshoot_pct", ">=", 0.0),
        Limit("overshoot_pct", "<=", 10.0),
        Limit("latency_p99_us", "<", 500.0),
    )
