"""The profile JSON Schema: generated from the validator, shipped current, accepted by every shipped
profile, and rejecting broken ones as the validator does."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import pytest

from bench.errors import ConfigError
from bench.faults.attack_spec import KEYS as ATTACK_KEYS
from bench.faults.examples import FAULT_EXAMPLES
from bench.faults.parse import _KEYS as FRAME_KEYS
from bench.faults.spec import FAULT_TYPES
from bench.profiles import json_schema, list_profiles
from bench.profiles.loader import parse_yaml
from bench.profiles.schema import build_profile
from bench.validation import Ctx

jsonschema = pytest.importorskip("jsonschema")

REPO = Path(__file__).resolve().parents[1]
SHIPPED = REPO / "profiles" / "profile.schema.json"
FIRST_LINE = "# yaml-language-server: $schema=./profile.schema.json"
SCHEMA = json_schema.profile_json_schema()
VALIDATOR = jsonschema.Draft202012Validator(SCHEMA)


def _shipped_profiles() -> list[Path]:
    paths = sorted((REPO / "profiles").glob("*.yaml"))
    assert {p.stem for p in paths} <= set(list_profiles()) and len(paths) >= 7
    return paths


def _doc(path: Path) -> dict:
    return parse_yaml(path.read_text(), str(path))


def test_shipped_schema_is_current():
    assert SHIPPED.read_text() == json_schema.schema_text(), "run: bench schema > profiles/profile.schema.json"


def test_bench_schema_prints_it():
    p = subprocess.run([sys.executable, "-m", "bench.cli", "schema"], capture_output=True, text=True, cwd=REPO,
                       timeout=120)
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout) == SCHEMA


def test_schema_is_a_valid_draft_2020_12_schema():
    jsonschema.Draft202012Validator.check_schema(SCHEMA)
    assert set(SCHEMA["$defs"]) == {"signal", "disturbance", "fault"}
    assert len(SCHEMA["$defs"]["fault"]["oneOf"]) == len(FAULT_TYPES)


@pytest.mark.parametrize("path", _shipped_profiles(), ids=lambda p: p.stem)
def test_every_shipped_profile_names_the_schema_and_passes_it(path):
    assert path.read_text().splitlines()[0] == FIRST_LINE
    assert (path.parent / "profile.schema.json").is_file()
    errors = [e.message for e in VALIDATOR.iter_errors(_doc(path))]
    assert errors == []


def test_every_probe_document_passes_the_schema():
    """The schema is never stricter than the validator on what the validator accepts."""
    for doc in json_schema._probes():
        build_profile(copy.deepcopy(doc), Ctx("<probe>"), "probe")
        assert [e.message for e in VALIDATOR.iter_errors(doc)] == []


def _step() -> dict:
    return _doc(REPO / "profiles" / "step.yaml")


BROKEN = {
    "unknown_key": (lambda d: d["controller"].__setitem__("eps", 1), "controller.eps"),
    "unknown_top": (lambda d: d.__setitem__("durration_s", 1), "durration_s"),
    "wrong_type": (lambda d: d["controller"].__setitem__("eps_inv", "900"), "controller.eps_inv"),
    "bool_number": (lambda d: d["controller"].__setitem__("feedforward", 1), "controller.feedforward"),
    "float_int": (lambda d: d.setdefault("rig", {}).__setitem__("substeps", 1.5), "rig.substeps"),
    "eps_zero": (lambda d: d["controller"].__setitem__("eps_inv", 0), "controller.eps_inv"),
    "substeps_big": (lambda d: d.setdefault("rig", {}).__setitem__("substeps", 65), "rig.substeps"),
    "rate_fast": (lambda d: d["controller"].__setitem__("rate_hz", 20001.0), "controller.rate_hz"),
    "missing": (lambda d: d["controller"].pop("eps_inv"), "controller.eps_inv"),
    "bad_signal_type": (lambda d: d["setpoint"]["signal"].__setitem__("type", "saw"), "setpoint.signal.type"),
    "missing_signal_field": (lambda d: d["setpoint"]["signal"].pop("amplitude_nm"), "setpoint.signal.amplitude_nm"),
    "bad_limit": (lambda d: d["limits"].__setitem__("rms_error_nm", "=< 1"), "limits.rms_error_nm"),
    "bad_metric": (lambda d: d["limits"].__setitem__("rms_err", "<= 1"), "limits.rms_err"),
    "bad_fault": (lambda d: d.__setitem__("faults", [{"type": "drop", "node": "nobody"}]), "faults[0].node"),
    "duration_long": (lambda d: d.__setitem__("duration_s", 601.0), "duration_s"),
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_a_broken_profile_is_rejected_by_the_schema_and_the_validator(case):
    fn, field = BROKEN[case]
    d = _step()
    assert list(VALIDATOR.iter_errors(d)) == []
    fn(d)
    assert list(VALIDATOR.iter_errors(d)), f"the schema accepted {case}"
    with pytest.raises(ConfigError) as ei:
        build_profile(d, Ctx("p.yaml"), "step")
    assert ei.value.field == field


def test_the_schema_follows_the_validator(monkeypatch):
    """Generated, not copied: change a bound in the validator and the schema changes with it."""
    import bench.profiles.schema as schema_mod

    assert SCHEMA["properties"]["duration_s"]["maximum"] == schema_mod.MAX_DURATION_S
    monkeypatch.setattr(schema_mod, "MAX_DURATION_S", 5.0)
    assert json_schema.profile_json_schema()["properties"]["duration_s"]["maximum"] == 5.0


def test_bounds_from_other_fields_are_left_to_the_validator():
    wobble = next(v for v in SCHEMA["$defs"]["disturbance"]["oneOf"] if v["properties"]["type"] == {"const": "wobble"})
    t_end = wobble["properties"]["t_end_s"]
    assert "exclusiveMinimum" not in json.dumps(t_end) and "maximum" in json.dumps(t_end)


def test_fault_examples_cover_every_type_and_key():
    keys = {**FRAME_KEYS, **ATTACK_KEYS}
    assert set(keys) == set(FAULT_TYPES)
    for kind in FAULT_TYPES:
        used = {k for f in FAULT_EXAMPLES if f["type"] == kind for k in f}
        assert used == set(keys[kind]), kind
