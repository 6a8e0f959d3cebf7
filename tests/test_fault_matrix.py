"""`bench faults`: a small subset of the fault matrix, run for real (realtime, host-local bus)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from bench.errors import ConfigError
from bench.faults.matrix import NAMES, select

KEYS = ("fault", "injected", "detected", "time_to_safe_p50_s", "time_to_safe_max_s", "torque_limit_violations",
        "bad_frames_used", "recording_intact")


def test_every_fault_class_is_in_the_matrix():
    for name in ("drop_setpoint", "delay_setpoint", "duplicate_setpoint", "reorder_setpoint", "drop_encoder",
                 "drop_motor_command", "flood", "foreign", "out_of_range_setpoint", "nonfinite_paramset",
                 "sigstop_driver", "sigkill_plant", "sigkill_driver", "sigkill_bench"):
        assert name in NAMES
    for how in ("bit_flip", "wrong_dlc", "stale_counter", "bad_crc"):
        assert f"corrupt_setpoint_{how}" in NAMES and f"corrupt_encoder_{how}" in NAMES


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
