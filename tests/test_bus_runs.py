"""End-to-end runs of the real processes over a real python-can bus (no mocks).

The host-local bus (udp_multicast on a fresh ff11:: group, hop_limit=0) runs everywhere; the same
tests run on SocketCAN vcan0 where it exists (marked ``vcan``; CI runs them inside the vcan VM).
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from bench.profiles import list_profiles, load_profile
from bench.protocol import Codec
from bench.recording import read_recording
from bench.report.judge import judge_recording
from bench.runner.run import RunOptions, run_on_bus
from bench.sim.offline import simulate
from bench.transport import resolve_bus_config

CODEC = Codec.load()
LOOP_MESSAGES = ("EncoderFeedback", "MotorCommand", "TorqueSetpoint", "PlantTruth", "DriverTelemetry")


def _has_vcan0() -> bool:
    return Path("/sys/class/net/vcan0").exists()


def _bus(kind: str):
    if kind == "vcan":
        if not _has_vcan0():
            pytest.skip("no vcan0 on this host (CI runs these inside ../shared/vcan-vm)")
        return resolve_bus_config("socketcan", "vcan0")
    return resolve_bus_config()


BUSES = [pytest.param("host", id="host-local"), pytest.param("vcan", id="vcan0", marks=pytest.mark.vcan)]


def _opts(bus_kind: str, **kw) -> RunOptions:
    """Run options; inside the vcan VM (TCG, ~15x slower) children take far longer to start."""
    if bus_kind == "vcan":
        kw.setdefault("startup_timeout_s", 300.0)
        kw.setdefault("reply_timeout_s", 30.0)
        kw.setdefault("spin", "none")  # an emulated CPU: busy-polling only starves the other process
        kw.setdefault("pin_cpus", False)
    return RunOptions(bus=_bus(bus_kind), **kw)


def loop_frames(path: Path) -> dict[str, list[bytes]]:
    """The control-loop frames of a recording, per message, in order (payload bytes)."""
    out: dict[str, list[bytes]] = {m: [] for m in LOOP_MESSAGES}
    for f in read_recording(path).frames:
        try:
            name = CODEC.identify(f.arbitration_id)[0]
        except Exception:  # noqa: BLE001
            continue
        if name in out:
            out[name].append(f.data)
    return out


def _assert_same_run(offline: Path, bus_run: Path) -> None:
    a, b = loop_frames(offline), loop_frames(bus_run)
    for name in LOOP_MESSAGES:
        assert len(a[name]) > 0, name
        if a[name] != b[name]:
            i = next((i for i, (x, y) in enumerate(zip(a[name], b[name])) if x != y), min(len(a[name]), len(b[name])))
            fid = CODEC.frame_id(name)
            show = [(CODEC.decode(fid, x).signals if x is not None else None) for x in
                    (a[name][i] if i < len(a[name]) else None, b[name][i] if i < len(b[name]) else None)]
            raise AssertionError(f"{name}: lockstep frames differ from offline at #{i} of {len(a[name])}/"
                                 f"{len(b[name])}: offline {show[0]} lockstep {show[1]}")
    ma = judge_recording(offline).metrics
    mb = judge_recording(bus_run).metrics
    for key, val in ma.items():
        if key in ("mode",) or not isinstance(val, (int, float)):
            continue
        assert mb[key] == pytest.approx(val, rel=1e-12, abs=1e-12, nan_ok=True), key


@pytest.mark.slow
@pytest.mark.parametrize("bus_kind", BUSES)
@pytest.mark.parametrize("name", list_profiles())
def test_lockstep_equals_offline(tmp_path, name, bus_kind):
    duration = "0.12" if bus_kind == "vcan" else "0.4"
    prof = load_profile(name, [f"duration_s={duration}"])
    off = tmp_path / "offline.mcap"
    simulate(prof, off)
    out = tmp_path / "lockstep.mcap"
    outcome = run_on_bus(prof, _opts(bus_kind, output=out, mode="lockstep"))
    assert outcome.aborted is None
    _assert_same_run(off, out)


@pytest.mark.slow
def test_lockstep_equals_offline_under_cpu_load(tmp_path):
    """Both cores busy with other processes: lockstep must still be the offline computation."""
    burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        prof = load_profile("weighted_sine", ["duration_s=0.3"])
        off = tmp_path / "offline.mcap"
        simulate(prof, off)
        out = tmp_path / "lockstep.mcap"
        outcome = run_on_bus(prof, RunOptions(bus=_bus("host"), output=out, mode="lockstep"))
    finally:
        for p in burners:
            p.kill()
            p.wait()
    assert outcome.aborted is None
    _assert_same_run(off, out)


@pytest.mark.slow
@pytest.mark.parametrize("bus_kind", BUSES)
def test_realtime_run_records_timing(tmp_path, bus_kind):
    # Generous watchdogs: this checks the realtime machinery, not this shared machine's latency.
    slow = ["controller.rate_hz=100", "setpoint.rate_hz=50", "duration_s=1.0"] if bus_kind == "vcan" else []  # TCG
    prof = load_profile("step", ["duration_s=0.3", "timeouts.encoder_s=0.5", "timeouts.setpoint_s=0.5",
                                 "timeouts.command_s=0.5", *slow])
    out = tmp_path / "rt.mcap"
    outcome = run_on_bus(prof, _opts(bus_kind, output=out, mode="realtime"))
    assert outcome.aborted is None
    tm = outcome.timing
    assert 0.0 < tm["achieved_rate_hz"] < math.inf and tm["ticks"] > 0  # a figure, not bounded: host load
    assert 0.0 <= tm["late_cycle_pct"] <= 100.0
    assert 0.0 < tm["latency_p50_us"] <= tm["latency_p99_us"] <= tm["latency_max_us"]
    assert tm["commands_applied"] > 0
    # every bench frame is 8 bytes: 111 bits on classic CAN without stuffing (44+64 bits plus 3 of
    # interframe space), so at 1 Mbit/s the load is frames/s * 111 us; CAN FD's 5 Mbit/s data phase
    # carries the same traffic in less time
    assert tm["frames_per_s"] > prof.setpoint.rate_hz
    assert tm["bus_load_classic_1m_pct"] == pytest.approx(tm["frames_per_s"] * 111e-4, rel=1e-9)
    assert 0.0 < tm["bus_load_fd_1m_5m_pct"] < tm["bus_load_classic_1m_pct"]
    rec = read_recording(out)
    assert rec.metrics is not None and "metrics" in rec.metrics
    # the loop frames are in /can/capture (compact, as the run goes), the control plane per frame too
    assert rec.topics.get("/can/capture", 0) > 0 and rec.topics.get("/can/Heartbeat", 0) > 0
    assert "/can/MotorCommand" not in rec.topics
    assert len(loop_frames(out)["MotorCommand"]) > 100
    again = judge_recording(out)
    assert again.metrics["samples"] > 0
    assert rec.metrics["verdict"] in ("PASS", "FAIL", "INVALID") and again.verdict == rec.metrics["verdict"]


@pytest.mark.slow
@pytest.mark.parametrize("victim", ["motor-driver", "plant-emulator"])
def test_child_killed_ends_run_with_finished_recording(tmp_path, victim):
    prof = load_profile("step", ["duration_s=2.0", "timeouts.encoder_s=0.5", "timeouts.setpoint_s=0.5",
                                 "timeouts.command_s=0.5"])
    killed: list[int] = []
    all_pids: dict[str, int] = {}

    def hook(frac: float, pids: dict[str, int]) -> None:
        all_pids.update(pids)
        if frac > 0.1 and not killed:
            os.kill(pids[victim], signal.SIGKILL)
            killed.append(pids[victim])

    out = tmp_path / "killed.mcap"
    outcome = run_on_bus(prof, RunOptions(bus=_bus("host"), output=out, mode="realtime", hook=hook))
    assert killed
    assert outcome.aborted is not None and victim in outcome.aborted and "SIGKILL" in outcome.aborted
    assert outcome.finished_s is not None and outcome.finished_s >= 0.0  # measured from the abort
    rec = read_recording(out)  # a finished, indexed MCAP
    assert any(ev.get("kind") == "run_aborted" for _t, ev in rec.events)
    assert set(all_pids) == {"motor-driver", "plant-emulator"}
    for pid in all_pids.values():  # no orphans: both children are gone and reaped
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)


def _rig_ticks(capture: Path) -> int:
    from bench.recording.rigcapture import read_status

    st = read_status(capture)
    return st.tick if st is not None else 0


@pytest.mark.slow
def test_ctrl_c_disables_stops_children_and_finishes_the_recording(tmp_path):
    """SIGINT to `bench run`: exit 3, a clear message, a finished recording, no child left behind."""
    out = tmp_path / "int.mcap"
    cmd = [sys.executable, "-m", "bench.cli", "run", "step", "--set", "duration_s=30", "--set", "timeouts.setpoint_s=0.5",
           "--set", "timeouts.encoder_s=0.5", "--set", "timeouts.command_s=0.5", "-o", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    children: set[int] = set()
    # wait until the run is streaming: the rig's capture (its path is on the plant's command line)
    # holds more than the setup's frames once setpoints flow
    import time

    deadline = time.monotonic() + 60
    streaming = False
    while time.monotonic() < deadline and proc.poll() is None and not streaming:
        kids = Path(f"/proc/{proc.pid}/task/{proc.pid}/children")
        if kids.exists():
            children |= {int(p) for p in kids.read_text().split()}
        for pid in children:
            try:
                argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if b"--capture" in argv:
                cap = Path(argv[argv.index(b"--capture") + 1].decode())
                streaming = cap.exists() and cap.stat().st_size > 0 and _rig_ticks(cap) > 2000
        time.sleep(0.05)  # polling an external process's progress, not synchronising our own code
    assert streaming
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGINT)
    _stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 3
    assert "interrupted" in stderr and "recording" in stderr and "Traceback" not in stderr
    rec = read_recording(out)
    assert any(ev.get("kind") == "run_aborted" for _t, ev in rec.events)
    assert rec.topics.get("/can/DriverControl", 0) >= 2  # ENABLE, and the DISABLE of the shutdown
    assert len(children) == 2
    for pid in children:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)


@pytest.mark.slow
def test_attach_to_a_driver_already_on_the_bus(tmp_path):
    """HIL as a firmware developer runs it: `plant-emulator` and `motor-driver` started on their own,
    then `bench run --attach` finds the driver by its heartbeat, configures, runs and judges it."""
    overrides = ["duration_s=0.5", "timeouts.encoder_s=0.5", "timeouts.setpoint_s=0.5", "timeouts.command_s=0.5"]
    prof = load_profile("step", overrides)
    cfg = _bus("host")
    sets = [a for o in overrides for a in ("--set", o)]
    procs = [subprocess.Popen([sys.executable, "-m", "bench.driver", *cfg.cli_args(), "--parent-pid", str(os.getpid())]),
             subprocess.Popen([sys.executable, "-m", "plant_emulator", "step", *sets, *cfg.cli_args(),
                               "--parent-pid", str(os.getpid())])]
    try:
        out = tmp_path / "attached.mcap"
        for attempt in range(3):  # a run the host broke real time in says so (INVALID): only that is rerun
            outcome = run_on_bus(prof, RunOptions(bus=cfg, output=out, attach=True, startup_timeout_s=60))
            if outcome.verdict != "INVALID":
                break
            assert outcome.report.invalid_reason, outcome.report.as_dict()
    finally:
        for p in procs:
            p.terminate()
            p.wait(timeout=30)
    assert [p.returncode for p in procs] == [0, 0]  # both stopped cleanly on SIGTERM (no crash, no kill)
    rec = read_recording(out)
    assert rec.run["mode"] == "attached"
    if outcome.verdict == "INVALID":
        pytest.skip(f"the host broke real time in 3 attached runs: {outcome.report.invalid_reason}")
    assert outcome.aborted is None
    assert outcome.report.metrics["samples"] > 0.9 * prof.n_ticks
    # the attached driver really tracked the step (untracked, |error| would be 5 N m for 90 % of the run)
    assert outcome.report.metrics["rms_error_nm"] < 1.5
    assert outcome.report.metrics["fraction_below_0p1_nm"] > 0.5
