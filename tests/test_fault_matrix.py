"""`bench faults`: a small subset of the fault matrix, run for real (realtime, host-local bus)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from bench.errors import ConfigError
from bench.faults import check_faults, faults_to_list
from bench.runner.fault_matrix import NAMES, SCENARIOS, select

KEYS = ("fault", "injected", "detected", "time_to_safe_p50_s", "time_to_safe_max_s", "torque_limit_violations",
        "bad_frames_used", "recording_intact")


def test_every_fault_class_is_in_the_matrix():
    for name in ("drop_setpoint", "delay_setpoint", "duplicate_setpoint", "reorder_setpoint", "drop_encoder",
                 "drop_motor_command", "flood", "foreign", "out_of_range_setpoint", "nonfinite_paramset",
                 "sigstop_driver", "sigkill_plant", "sigkill_driver", "sigkill_bench"):
        assert name in NAMES
    for how in ("bit_flip", "wrong_dlc", "stale_counter", "bad_crc"):
        assert f"corrupt_setpoint_{how}" in NAMES and f"corrupt_encoder_{how}" in NAMES
    for name in ("stray_counter_then_estop", "replay_old_session", "replay_setpoint", "foreign_unicast",
                 "clock_step_back", "stale_setpoint_enable", "cross_node_payload", "plant_over_limit"):
        assert name in NAMES  # issue 12


def test_every_row_s_faults_validate_and_round_trip():
    for sc in SCENARIOS:
        faults = check_faults(list(sc.faults))
        assert check_faults(faults_to_list(faults)) == faults, sc.name


_CI = {"type": "control_inject", "node": "bench", "frames": [{"command": "ESTOP"}]}
_SP = {"node": "bench", "message": "TorqueSetpoint"}
BAD_ATTACKS = [
    # (fault, field named by the error, words in the message)
    ({**_CI, "node": "driver"}, "faults[0].node", "must be bench"),
    ({**_CI, "frames": []}, "faults[0].frames", "at least 1"),
    ({**_CI, "frames": [{"command": "REBOOT"}]}, "faults[0].frames[0].command", "must be one of"),
    ({**_CI, "frames": [{"command": "NOP", "seq": 1, "seq_delta": 2}]}, "faults[0].frames[0].seq_delta", "not both"),
    ({**_CI, "frames": [{"command": "NOP", "seq": 1 << 24}]}, "faults[0].frames[0].seq", "<= 16777215"),
    ({**_CI, "frames": [{"replay": "ENABLE", "seq_delta": 1}]}, "faults[0].frames[0].seq_delta", "not with replay"),
    ({**_CI, "frames": [{"command": "NOP", "after_s": -1}]}, "faults[0].frames[0].after_s", ">= 0"),
    ({**_CI, "frames": [{"command": "NOP", "sesion_delta": 1}]}, "faults[0].frames[0].sesion_delta", "unknown key"),
    ({"type": "replay", **_SP, "ages": []}, "faults[0].ages", "at least 1"),
    ({"type": "replay", **_SP, "ages": [0]}, "faults[0].ages[0]", ">= 1"),
    ({"type": "replay", **_SP, "ages": [2], "mode": "swap"}, "faults[0].mode", "must be one of"),
    ({"type": "replay", **_SP, "message": "PlantTruth", "ages": [2]}, "faults[0].message", "not E2E protected"),
    ({"type": "replay", **_SP, "message": "MotorCommand", "ages": [2]}, "faults[0].node", "not by BENCH"),
    ({"type": "cross_node", **_SP}, "faults[0].node_id", "missing required"),
    ({"type": "cross_node", **_SP, "node_id": 16}, "faults[0].node_id", "<= 15"),
    ({"type": "set_signals", "node": "driver", "message": "MotorCommand", "values": {}}, "faults[0].values",
     "non-empty"),
    ({"type": "set_signals", "node": "driver", "message": "MotorCommand", "values": {"CRC": 0}},
     "faults[0].values.CRC", "no value signal"),
    ({"type": "set_signals", "node": "driver", "message": "MotorCommand", "values": {"TauM": 40.0}},
     "faults[0].values.TauM", "does not fit"),
    ({"type": "clock_step", "node": "bench", "step_s": -10}, "faults[0].node", "child process"),
    ({"type": "clock_step", "node": "driver", "step_s": 0}, "faults[0].step_s", "must not be 0"),
    ({"type": "clock_step", "node": "driver"}, "faults[0].step_s", "missing required"),
    ({"type": "foreign_unicast", "node": "bench", "addresses": ["192.0.2.1"]}, "faults[0].addresses[0]",
     "not a loopback"),
    ({"type": "foreign_unicast", "node": "bench", "addresses": ["localhost"]}, "faults[0].addresses[0]",
     "not an IP address"),
    ({"type": "foreign_unicast", "node": "bench", "copies": 0}, "faults[0].copies", ">= 1"),
    ({"type": "foreign_unicast", "node": "bench", "command": "FIRE"}, "faults[0].command", "must be one of"),
]


@pytest.mark.parametrize("fault,field,words", BAD_ATTACKS, ids=[f"{b[0]['type']}-{b[1]}" for b in BAD_ATTACKS])
def test_attack_spec_errors_name_the_field(fault, field, words):
    with pytest.raises(ConfigError) as ei:
        check_faults([fault])
    assert ei.value.field == field and words in str(ei.value)
    assert "\n" not in str(ei.value)


def test_unknown_class_is_exit_2():
    p = subprocess.run([sys.executable, "-m", "bench.cli", "faults", "--only", "nope"], capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 2 and "unknown fault class nope" in p.stderr


def test_select_refuses_an_unknown_class_naming_it_and_the_known_ones():
    with pytest.raises(ConfigError) as err:
        select(["drop_setpoint", "nope"])
    assert err.value.field == "--only"
    assert "unknown fault class nope;" in str(err.value) and "drop_setpoint" in str(err.value)


def test_select_keeps_only_the_named_classes():
    assert [s.name for s in select(["flood", "drop_setpoint"])] == [n for n in NAMES if n in ("flood", "drop_setpoint")]
    assert select([]) == select(None) and len(select(None)) == len(NAMES)


@pytest.mark.slow
def test_matrix_subset_json():
    only = ["drop_setpoint", "corrupt_setpoint_bad_crc", "duplicate_setpoint"]
    # looser encoder/command watchdogs: the setpoint watchdog is under test, and a loaded host must not
    # trip the others first
    cmd = [sys.executable, "-m", "bench.cli", "faults", "--json", "--set", "timeouts.encoder_s=0.1",
           "--set", "timeouts.command_s=0.1"]
    for n in only:
        cmd += ["--only", n]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    rows = json.loads(p.stdout)
    assert sorted(r["fault"] for r in rows) == sorted(only)
    rows = sorted(rows, key=lambda r: only.index(r["fault"]))
    for r in rows:
        for k in KEYS:
            assert k in r, k
        assert r["torque_limit_violations"] == 0
        assert r["bad_frames_used"] == 0
        assert r["recording_intact"] is True
        assert r["injected"] > 0 and r["detected"] > 0
    drop = rows[0]
    assert drop["time_to_safe_max_s"] is not None and drop["time_to_safe_max_s"] <= 0.05 + 0.1
    assert rows[1]["detected"] >= rows[1]["injected"]
    assert p.returncode == 0, p.stderr
