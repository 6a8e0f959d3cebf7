"""Fault specs: validation names the field, the profile's faults: section and faults files round-trip."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from bench.errors import ConfigError
from bench.faults import (
    Corrupt,
    Delay,
    Drop,
    Flood,
    Foreign,
    NonFinite,
    OutOfRange,
    ProcessFault,
    Reorder,
    check_faults,
    dump_faults_file,
    faults_for_node,
    load_faults_file,
    parse_faults,
    process_faults,
)
from bench.profiles import load_profile, load_profile_text, profile_to_dict
from bench.protocol import Codec

CODEC = Codec.load()

ALL_KINDS = [
    {"type": "drop", "node": "bench", "message": "TorqueSetpoint", "t_start_s": 1.0, "t_end_s": 2.0, "every_n": 3},
    {"type": "delay", "node": "driver", "message": "MotorCommand", "delay_s": 0.002, "probability": 0.5, "seed": 7},
    {"type": "duplicate", "node": "plant", "message": "EncoderFeedback", "copies": 2},
    {"type": "reorder", "node": "plant", "message": "EncoderFeedback", "t_start_s": 0.5},
    {"type": "corrupt", "how": "bit_flip", "node": "bench", "message": "TorqueSetpoint", "bit": 17},
    {"type": "corrupt", "how": "bit_flip", "node": "bench", "message": "*"},
    {"type": "corrupt", "how": "wrong_dlc", "node": "bench", "message": "TorqueSetpoint", "dlc": 5},
    {"type": "corrupt", "how": "stale_counter", "node": "plant", "message": "EncoderFeedback"},
    {"type": "corrupt", "how": "bad_crc", "node": "driver", "message": "MotorCommand", "every_n": 10},
    {"type": "out_of_range", "node": "bench", "message": "TorqueSetpoint", "signals": ["TauD"]},
    {"type": "out_of_range", "node": "bench", "message": "DriverControl", "extreme": "field_max"},
    {"type": "nonfinite", "node": "bench", "message": "ParamSet", "value": "inf"},
    {"type": "nonfinite", "node": "plant", "message": "ParamSet", "rate_hz": 50.0, "node_id": 1},
    {"type": "flood", "node": "plant", "rate_hz": 2000.0, "id": 0, "payload": "deadbeef"},
    {"type": "foreign", "node": "bench", "rate_hz": 100.0, "node_ids": [2, 3], "unknown_ids": False},
    {"type": "stop_process", "target": "plant", "t_start_s": 1.0, "duration_s": 0.2},
    {"type": "kill_process", "target": "driver", "t_start_s": 2.5},
]

MINIMAL = """
duration_s: 1.0
controller: {eps_inv: 900, tau_max: 30}
setpoint: {signal: {type: constant, value_nm: 1.0}}
"""


def test_every_kind_parses_to_its_dataclass():
    fs = check_faults(ALL_KINDS)
    assert [type(f) for f in fs] == [Drop, Delay, type(fs[2]), Reorder, Corrupt, Corrupt, Corrupt, Corrupt,
                                     Corrupt, OutOfRange, OutOfRange, NonFinite, NonFinite, Flood, Foreign,
                                     ProcessFault, ProcessFault]
    assert fs[0].every_n == 3 and fs[0].t_end_s == 2.0 and fs[1].probability == 0.5
    assert fs[4].bit == 17 and fs[5].bit is None and fs[6].dlc == 5
    assert fs[9].signals == ("TauD",) and fs[12].rate_hz == 50.0
    assert fs[13].payload == bytes.fromhex("deadbeef") and fs[14].node_ids == (2, 3)
    assert fs[15].duration_s == 0.2 and fs[16].duration_s is None


def test_defaults():
    (d,) = check_faults([{"type": "drop", "node": "bench"}])
    assert (d.message, d.t_start_s, d.t_end_s, d.every_n, d.probability, d.seed) == ("*", 0.0, None, 1, None, 0)
    (f,) = check_faults([{"type": "flood", "node": "bench", "rate_hz": 10}])
    assert f.id == 0 and f.payload == bytes(8)


def test_mappings_round_trip_and_python_dataclasses_validate():
    fs = check_faults(ALL_KINDS)
    assert check_faults([f.as_mapping() for f in fs]) == fs
    assert check_faults(list(fs)) == fs
    assert json.loads(json.dumps([f.as_mapping() for f in fs]))  # JSON-able
    with pytest.raises(ConfigError) as ei:
        check_faults([Delay(node="driver", message="MotorCommand", delay_s=-1.0)])
    assert ei.value.field == "faults[0].delay_s"


def test_split_by_node_and_process_faults():
    fs = check_faults(ALL_KINDS)
    assert all(f.node == "plant" for f in faults_for_node(fs, "plant"))
    assert len(faults_for_node(fs, "plant")) == 5
    assert [f.type for f in process_faults(fs)] == ["stop_process", "kill_process"]


BAD = [
    ({"type": "delay", "node": "bench", "message": "TorqueSetpoint"}, "faults[1].delay_s", "missing"),
    ({"type": "delay", "node": "bench", "delay_s": 0}, "faults[1].delay_s", "> 0"),
    ({"type": "drop", "node": "bench", "every_n": 0}, "faults[1].every_n", ">= 1"),
    ({"type": "drop", "node": "bench", "probability": 1.5}, "faults[1].probability", "<= 1"),
    ({"type": "drop", "node": "bench", "probability": 0.5, "every_n": 2}, "faults[1].every_n", "not both"),
    ({"type": "drop", "node": "robot"}, "faults[1].node", "one of"),
    ({"type": "drop"}, "faults[1].node", "missing"),
    ({"type": "drop", "node": "bench", "message": "Nope"}, "faults[1].message", "unknown message"),
    ({"type": "drop", "node": "driver", "message": "TorqueSetpoint"}, "faults[1].node", "sent by BENCH"),
    ({"type": "drop", "node": "bench", "colour": 1}, "faults[1].colour", "unknown key"),
    ({"type": "explode", "node": "bench"}, "faults[1].type", "one of"),
    ({"node": "bench"}, "faults[1].type", "missing"),
    ({"type": "drop", "node": "bench", "t_start_s": 2.0, "t_end_s": 1.0}, "faults[1].t_end_s", "> 2"),
    ({"type": "drop", "node": "bench", "t_start_s": -1}, "faults[1].t_start_s", ">= 0"),
    ({"type": "duplicate", "node": "bench", "copies": 0}, "faults[1].copies", ">= 1"),
    ({"type": "corrupt", "node": "bench"}, "faults[1].how", "missing"),
    ({"type": "corrupt", "how": "bit_flip", "node": "bench", "bit": 64}, "faults[1].bit", "<= 63"),
    ({"type": "corrupt", "how": "wrong_dlc", "node": "bench"}, "faults[1].dlc", "missing"),
    ({"type": "corrupt", "how": "wrong_dlc", "node": "bench", "dlc": 8}, "faults[1].dlc", "<= 7"),
    ({"type": "corrupt", "how": "bad_crc", "node": "bench", "dlc": 3}, "faults[1].dlc", "wrong_dlc"),
    ({"type": "corrupt", "how": "stale_counter", "node": "plant", "message": "PlantTruth"},
     "faults[1].message", "not E2E protected"),
    ({"type": "nonfinite", "node": "bench", "message": "TorqueSetpoint"}, "faults[1].message", "no float32"),
    ({"type": "nonfinite", "node": "bench", "message": "ParamSet", "signals": ["ParamId"]},
     "faults[1].signals[0]", "not a float32"),
    ({"type": "out_of_range", "node": "bench", "message": "TorqueSetpoint", "signals": ["CRC"]},
     "faults[1].signals[0]", "no value signal"),
    ({"type": "out_of_range", "node": "bench", "message": "TorqueSetpoint", "extreme": "huge"},
     "faults[1].extreme", "one of"),
    ({"type": "out_of_range", "node": "bench", "rate_hz": 10}, "faults[1].message", "not '*'"),
    ({"type": "out_of_range", "node": "bench", "message": "TorqueSetpoint", "rate_hz": 10, "every_n": 2},
     "faults[1].every_n", "replace mode"),
    ({"type": "flood", "node": "bench"}, "faults[1].rate_hz", "missing"),
    ({"type": "flood", "node": "bench", "rate_hz": 10, "payload": "00" * 9}, "faults[1].payload", "at most 8"),
    ({"type": "flood", "node": "bench", "rate_hz": 10, "id": 0x800}, "faults[1].id", "<= 2047"),
    ({"type": "flood", "node": "bench", "rate_hz": 10, "every_n": 2}, "faults[1].every_n", "unknown key"),
    ({"type": "foreign", "node": "bench", "rate_hz": 10, "node_ids": [16]}, "faults[1].node_ids[0]", "<= 15"),
    ({"type": "stop_process", "target": "plant"}, "faults[1].duration_s", "missing"),
    ({"type": "kill_process", "target": "everyone"}, "faults[1].target", "one of"),
    ({"type": "kill_process", "target": "plant", "duration_s": 1}, "faults[1].duration_s", "unknown key"),
    ("drop", "faults[1]", "mapping"),
]


@pytest.mark.parametrize("bad,field,words", BAD, ids=[b[1] + ":" + b[2] for b in BAD])
def test_validation_errors_name_the_field(bad, field, words):
    with pytest.raises(ConfigError) as ei:
        check_faults([ALL_KINDS[0], bad])
    assert ei.value.field == field, str(ei.value)
    assert words in ei.value.reason, str(ei.value)


def test_not_a_list():
    with pytest.raises(ConfigError) as ei:
        parse_faults(None, "faults", {"type": "drop"})
    assert ei.value.field == "faults"


# ------------------------------------------------------------------ the profile's faults: section
def test_profile_without_faults_is_unchanged():
    p = load_profile("step")
    assert p.faults == ()
    assert "faults" not in profile_to_dict(p)


def test_profile_faults_round_trip(tmp_path):
    text = MINIMAL + "faults:\n" + yaml.safe_dump(ALL_KINDS)
    path = tmp_path / "f.yaml"
    path.write_text(text)
    p = load_profile(str(path))
    assert p.faults == check_faults(ALL_KINDS)
    d = profile_to_dict(p)
    assert d["faults"] == [f.as_mapping() for f in p.faults]
    again = load_profile_text(yaml.safe_dump(d), "<rt>")
    assert again == p and again.faults == p.faults
    assert profile_to_dict(again) == d


def test_profile_fault_errors_name_file_and_field(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text(MINIMAL + "faults:\n  - {type: drop, node: bench}\n  - {type: delay, node: bench, delay_s: -2}\n")
    with pytest.raises(ConfigError) as ei:
        load_profile(str(path))
    assert ei.value.source == str(path) and ei.value.field == "faults[1].delay_s"
    assert "faults[1].delay_s" in str(ei.value)


def test_profile_fault_override():
    text = MINIMAL + "faults:\n  - {type: delay, node: bench, delay_s: 0.01}\n"
    p = load_profile_text(text, "<t>", ["faults[0].delay_s=0.02"])
    assert p.faults[0].delay_s == 0.02
    with pytest.raises(ConfigError) as ei:
        load_profile_text(text, "<t>", ["faults[0].delay_s=-1"])
    assert ei.value.field == "faults[0].delay_s" and "override" in str(ei.value)


def test_profile_faults_must_be_a_list():
    with pytest.raises(ConfigError) as ei:
        load_profile_text(MINIMAL + "faults: {type: drop}\n", "<t>")
    assert ei.value.field == "faults"


# ------------------------------------------------------------------ faults files
def test_faults_file_round_trip(tmp_path):
    fs = check_faults(ALL_KINDS)
    path = tmp_path / "faults.json"
    dump_faults_file(fs, path)
    assert load_faults_file(path) == fs
    bare = tmp_path / "bare.json"
    bare.write_text(json.dumps(ALL_KINDS))
    assert load_faults_file(bare) == fs


@pytest.mark.parametrize("text,field", [
    ('{"faults": [{"type": "drop", "node": "bench", "every_n": -1}]}', "faults[0].every_n"),
    ('{"fault": []}', "fault"),
    ("[1, 2", None),
    ('"drop"', "faults"),
])
def test_faults_file_errors(tmp_path, text, field):
    path = tmp_path / "f.json"
    path.write_text(text)
    with pytest.raises(ConfigError) as ei:
        load_faults_file(path)
    assert ei.value.source == str(path) and ei.value.field == field


def test_faults_file_missing(tmp_path):
    with pytest.raises(ConfigError) as ei:
        load_faults_file(Path(tmp_path) / "nope.json")
    assert "cannot read" in str(ei.value)


# ------------------------------------------------------------------ fuzz: a spec or a clear error
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_KEYS = ["type", "node", "message", "t_start_s", "t_end_s", "every_n", "probability", "seed", "delay_s",
         "copies", "max_hold_s", "how", "bit", "dlc", "signals", "extreme", "value", "rate_hz", "node_id",
         "id", "payload", "node_ids", "unknown_ids", "target", "duration_s"]
_VALUES = ["drop", "delay", "corrupt", "flood", "foreign", "nonfinite", "out_of_range", "stop_process",
           "bench", "plant", "driver", "TorqueSetpoint", "ParamSet", "*", "bit_flip", "wrong_dlc", "nan", "max"]
_scalar = st.one_of(st.none(), st.booleans(), st.integers(-5, 2**64), st.floats(allow_nan=True),
                    st.sampled_from(_VALUES), st.text(max_size=6))
_value = st.recursive(_scalar, lambda k: st.one_of(st.lists(k, max_size=3), st.dictionaries(st.text(max_size=4), k, max_size=3)),
                      max_leaves=6)
_item = st.dictionaries(st.sampled_from(_KEYS), _value, max_size=8)


_mutated = st.builds(lambda base, k, v, drop: {**{a: b for a, b in base.items() if a != drop}, k: v},
                     st.sampled_from(ALL_KINDS), st.sampled_from(_KEYS), _value, st.sampled_from(_KEYS))


@settings(max_examples=400, deadline=None)
@given(st.one_of(st.lists(st.one_of(_item, _mutated, _value), max_size=4), _value))
def test_any_faults_data_gives_specs_or_a_config_error(data):
    try:
        fs = parse_faults(None, "faults", data)
    except ConfigError as e:
        assert e.field and e.field.startswith("faults")
        return
    assert check_faults(list(fs)) == fs
