"""Realtime verdicts of real runs (plant emulator and motor driver processes on the host-local bus).

Whatever the load of the machine, these assert only on verdict categories and on what the
recordings contain, never on timing figures: a run on a busy host may be INVALID, never a wrong PASS.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading

import pytest

from bench.profiles import list_profiles, load_profile
from bench.recording import read_recording
from bench.report.judge import MISSES_EVENT, TIMING_EVENT, judge_recording
from bench.runner.run import RunOptions, run_on_bus
from bench.study.grid import make_grid, run_grid
from bench.transport import resolve_bus_config

VERDICTS = ("PASS", "FAIL", "INVALID")


@pytest.mark.slow
def test_mistuned_sine_never_passes_in_realtime(tmp_path):
    """1/eps halved: FAIL when the rig kept real time, INVALID when it did not; never PASS."""
    prof = load_profile("sine", ["duration_s=1.0", "controller.eps_inv=450"])
    out = tmp_path / "mistuned.mcap"
    outcome = run_on_bus(prof, RunOptions(bus=resolve_bus_config(), output=out, mode="realtime"))
    assert outcome.verdict in ("FAIL", "INVALID"), outcome.report.as_dict()
    again = judge_recording(out)  # the recording alone gives the same verdict
    assert again.verdict == outcome.verdict
    kinds = {ev.get("kind") for _t, ev in read_recording(out).events}
    assert {MISSES_EVENT, TIMING_EVENT} <= kinds
    m = again.metrics
    for key in ("deadline_miss_pct", "host_stalls", "host_stall_s", "bad_frames", "stale_commands",
                "latency_p50_us", "latency_p99_us", "latency_max_us"):
        assert key in m, key
    assert m["bad_frames"] == 0  # a clean run: late answers are stale, not bad


def _bench(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "bench.cli", *args], capture_output=True, text=True, timeout=300)


@pytest.mark.slow
def test_invalid_run_exits_4_and_is_retried_with_every_attempt_recorded(tmp_path):
    out = tmp_path / "r.mcap"
    # a budget no run can meet (fewer than 0 ticks late): every attempt is INVALID
    loose = ("--set", "timeouts.encoder_s=0.5", "--set", "timeouts.setpoint_s=0.5", "--set", "timeouts.command_s=0.5")
    res = _bench("run", "step", "--set", "duration_s=0.2", *loose, "--set", "realtime.deadline_miss_pct=< 0",
                 "--retries", "1", "--json", "-o", str(out))
    assert res.returncode == 4, res.stderr
    body = json.loads(res.stdout)
    assert body["verdict"] == "INVALID" and "deadline_miss_pct" in body["invalid_reason"], body["invalid_reason"]
    paths = [a["recording"] for a in body["attempts"]]
    assert [a["verdict"] for a in body["attempts"]] == ["INVALID", "INVALID"]
    assert paths == [str(out), str(tmp_path / "r.retry1.mcap")]
    for p in paths:
        rec = read_recording(p)
        assert rec.metrics["verdict"] == "INVALID"  # the recording is kept and marked
        assert judge_recording(p).verdict == "INVALID"
    rep = _bench("report", str(out))
    assert rep.returncode == 4 and "INVALID: " in rep.stdout
    # a budget every run meets: the limits decide (exit 0 or 1), no retry
    res = _bench("run", "step", "--set", "duration_s=0.2", *loose, "--set", "realtime.deadline_miss_pct=<= 100",
                 "--set", "realtime.longest_host_stall_s=<= 1000", "--set", "realtime.host_stall_pct=<= 1000",
                 "--json", "-o", str(tmp_path / "ok.mcap"))
    body = json.loads(res.stdout)
    assert res.returncode in (0, 1) and body["verdict"] in ("PASS", "FAIL") and len(body["attempts"]) == 1


@pytest.mark.slow
def test_watchdog_tripped_by_a_rig_stall_is_invalid_not_a_driver_fault(tmp_path):
    """The plant is frozen for 0.2 s (longer than the driver's 20 ms encoder watchdog): the driver
    faults ENCODER_TIMEOUT as it must, and the run is INVALID naming the plant's stall."""
    prof = load_profile("step", ["duration_s=2.0"])
    frozen: list[int] = []

    def hook(frac: float, pids: dict[str, int]) -> None:
        if frac > 0.02 and not frozen:  # early: on a loaded host the run may not last long
            pid = pids["plant-emulator"]
            frozen.append(pid)
            os.kill(pid, signal.SIGSTOP)
            threading.Timer(0.2, os.kill, (pid, signal.SIGCONT)).start()  # the stall ends on its own

    out = tmp_path / "stall.mcap"
    for _attempt in range(5):  # a run the host broke before the freeze says so (INVALID): only then again
        outcome = run_on_bus(prof, RunOptions(bus=resolve_bus_config(), output=out, mode="realtime", hook=hook))
        if frozen or outcome.verdict != "INVALID":
            break
    assert frozen and outcome.aborted is not None and "ENCODER_TIMEOUT" in outcome.aborted
    assert outcome.verdict == "INVALID", outcome.report.invalid_reason
    reason = outcome.report.invalid_reason
    assert "plant-emulator stalled" in reason and "not a driver fault" in reason
    assert judge_recording(out).verdict == "INVALID"


@pytest.mark.slow
@pytest.mark.parametrize("name", list_profiles())
def test_limits_hold_with_transport_delay_and_reject_a_mistuned_controller(name):
    """Realtime adds up to a tick or two of transport delay: every shipped profile's limits hold in
    lockstep with controller.transport_delay_ticks 0, 1 and 2 (the batch is bit for bit the offline
    runs, which tests/test_bus_runs.py shows equal to lockstep), and 1/eps halved fails them all."""
    prof = load_profile(name)
    eps = prof.controller.eps_inv
    res = run_grid(prof, make_grid([f"controller.eps_inv={eps!r},{eps / 2!r}", "controller.transport_delay_ticks=0,1,2"]))
    passed = res.passed.reshape(2, 3).tolist()
    assert passed == [[True, True, True], [False, False, False]], passed
