"""Required reactions under injected faults (issue 4 §2), with the real processes over the host-local
bus in realtime. Assertions are on the recording (frames, heartbeats, events), never on this noisy
host's timing beyond the configured watchdog timeouts plus generous slack."""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from bench.faults import parse_faults
from bench.runner.fault_matrix import SCENARIOS
from bench.runner.fault_matrix.judge import judge_run
from bench.runner.fault_matrix.runs import profile_yaml, run_bench_kill
from bench.profiles import load_profile
from bench.protocol.observer import SessionObserver
from bench.protocol import Codec, frames
from bench.recording import read_recording
from bench.runner.run import RunOptions, run_on_bus
from bench.transport import host_local_channel, open_bus, resolve_bus_config

pytestmark = pytest.mark.slow

CODEC = Codec.load()
DRV = 1
PLANT = CODEC.node_ids["PLANT"]
SLACK_S = 0.1  # generous: this 2-vCPU host stalls processes for 1-8 ms (seen: > 20 ms)


def _run(tmp_path, faults, duration="1.0", name="run", timeouts=(), expect=None, stall_s=0.1, faulted=()):
    """One realtime run with ``faults``. A run whose outcome is not the expected one (``expect(outcome)``
    false, or it ended before any fault was injected) is rerun (at most three times) only when its
    recording shows a host stall long enough to have tripped another watchdog first (see
    :func:`_host_stall`); a wrong outcome on a run without one fails at once. Every attempt must keep
    the torque limit. (Until the runner marks such runs INVALID itself, the stall evidence is read
    from the recording: a gap in a loop stream as long as the watchdog that could have tripped.)"""
    prof = load_profile("step", [f"duration_s={duration}", *timeouts])
    prof = dataclasses.replace(prof, faults=parse_faults(None, "faults", faults))
    for attempt in range(4):
        out = tmp_path / f"{name}-{attempt}.mcap"
        outcome = run_on_bus(prof, RunOptions(bus=resolve_bus_config(), output=out, mode="realtime"))
        rec = read_recording(out)
        _check_torque(rec, prof.controller.tau_max)
        if _injections(rec) and (expect is None or expect(outcome)):
            break
        if _injections(rec):  # injected, wrong reaction: only a watchdog not under test could explain it
            need, streams_faulted = stall_s, faulted
        else:  # ended before the fault: any driver watchdog, tripped by a stall of any stream
            need, streams_faulted = min(prof.timeouts.setpoint_s, prof.timeouts.encoder_s), ()
        stall = _host_stall(rec, need, streams_faulted)
        assert stall is not None, (f"unexpected outcome on a run without a host stall >= {need:g} s: "
                                   f"aborted={outcome.aborted!r}, injections={len(_injections(rec))}")
    return prof, outcome, rec


#: the periodic streams of the loop and who sends them: a gap in one is a stall of its sender
_STREAMS = {"EncoderFeedback": "plant", "MotorCommand": "driver", "TorqueSetpoint": "bench"}


def _host_stall(rec, min_s, faulted=()):
    """Evidence in the recording that the host stalled a process for ``min_s`` or more, or None: a gap
    of ``min_s`` between consecutive frames of a loop stream that the fault under test does not touch
    (``faulted``: message names; frames are stamped on receipt, so the gap is its sender's stall).

    Not the plant's total emulation-clock slip (its timing event): on a loaded host it adds up many
    short stalls (seen: 0.2-0.4 s in 20-50 overruns in a 1 s run), none of which can trip a watchdog."""
    found = []
    for msg, who in _STREAMS.items():
        if msg in faulted:
            continue
        fid = CODEC.frame_id(msg, DRV)
        t = sorted(f.log_time_ns / 1e9 for f in rec.frames if f.arbitration_id == fid)
        gaps = [b - a for a, b in zip(t, t[1:])]
        if gaps and max(gaps) >= min_s:
            found.append(f"{msg} gap {max(gaps):.3f} s ({who})")
    return "; ".join(found) or None


def _aborted_with(text):
    return lambda outcome: outcome.aborted is not None and text in outcome.aborted


_LOOSE_ENC = ("timeouts.encoder_s=0.1", "timeouts.command_s=0.1")  # the setpoint watchdog is under test
_LOOSE_SP = ("timeouts.setpoint_s=0.2", "timeouts.command_s=0.1")  # the encoder watchdog is under test
_LOOSE_ALL = ("timeouts.setpoint_s=0.2", "timeouts.encoder_s=0.1", "timeouts.command_s=0.1")


def _decoded(rec):
    """(t_s, name, node_id, parsed) for every frame that passes its E2E check."""
    out = []
    observer = SessionObserver(CODEC)
    for f in rec.frames:
        try:
            name, node = CODEC.identify(f.arbitration_id)
        except Exception:  # noqa: BLE001
            continue
        if not observer.valid(name, node, f.data):
            continue
        if name == "MotorCommand":
            out.append((f.log_time_ns / 1e9, name, node, frames.parse_motor_command(CODEC, f.data)))
        elif name == "Heartbeat":
            out.append((f.log_time_ns / 1e9, name, f.arbitration_id & 0xF, frames.parse_heartbeat(CODEC, f.data)))
    return sorted(out, key=lambda x: x[0])


def _injections(rec):
    return sorted((t / 1e9, ev) for t, ev in rec.events if ev.get("kind") == "fault_injected")


def _check_torque(rec, tau_max):
    cmds = [p for _t, n, _node, p in _decoded(rec) if n == "MotorCommand"]
    assert cmds
    assert max(abs(c.tau_m_nm) for c in cmds) <= tau_max + 0.0005


def _first_after(dec, t_f, pred):
    return next((t for t, n, node, p in dec if t >= t_f and pred(n, node, p)), None)


def test_setpoint_loss_zero_torque_and_fault(tmp_path):
    prof, outcome, rec = _run(tmp_path, [{"type": "drop", "node": "bench", "message": "TorqueSetpoint",
                                          "t_start_s": 0.3}], timeouts=_LOOSE_ENC,
                              expect=_aborted_with("SETPOINT_TIMEOUT"), stall_s=0.1, faulted=("TorqueSetpoint",))
    assert outcome.aborted is not None and "SETPOINT_TIMEOUT" in outcome.aborted
    inj = _injections(rec)
    assert inj and all(ev["type"] == "drop" and ev["node"] == "bench" for _t, ev in inj)
    t_f = inj[0][0]
    dec = _decoded(rec)
    t_zero = _first_after(dec, t_f, lambda n, node, p: n == "MotorCommand" and not p.enabled and p.tau_m_nm == 0)
    t_fault = _first_after(dec, t_f, lambda n, node, p: n == "Heartbeat" and node == DRV and p.state == "FAULT"
                           and p.fault_code == "SETPOINT_TIMEOUT")
    assert t_zero is not None and t_fault is not None
    assert t_zero - t_f <= prof.timeouts.setpoint_s + SLACK_S
    assert t_fault - t_f <= prof.timeouts.setpoint_s + SLACK_S + 0.02  # + one heartbeat period
    assert any(ev.get("kind") == "driver_state" and ev.get("fault") == "SETPOINT_TIMEOUT" for _t, ev in rec.events)
    _check_torque(rec, prof.controller.tau_max)


def test_encoder_loss_faults_and_latches(tmp_path):
    """Encoder frames stop for 50 ms, then a valid stream resumes: the FAULT stays latched."""
    prof, outcome, rec = _run(tmp_path, [{"type": "drop", "node": "plant", "message": "EncoderFeedback",
                                          "t_start_s": 0.3, "t_end_s": 0.35}],
                              timeouts=("timeouts.setpoint_s=0.2", "timeouts.encoder_s=0.03"),
                              expect=_aborted_with("ENCODER_TIMEOUT"), stall_s=0.2,
                              faulted=("EncoderFeedback", "MotorCommand"))
    assert outcome.aborted is not None and "ENCODER_TIMEOUT" in outcome.aborted
    dec = _decoded(rec)
    t_f = _injections(rec)[0][0]
    t_fault = _first_after(dec, t_f, lambda n, node, p: n == "Heartbeat" and node == DRV and p.state == "FAULT")
    assert t_fault is not None and t_fault - t_f <= prof.timeouts.encoder_s + SLACK_S + 0.02
    assert next(p for t, n, node, p in dec if t >= t_fault and n == "Heartbeat" and node == DRV).fault_code \
        == "ENCODER_TIMEOUT"
    # the valid encoder stream came back (the driver answers it with zero torque), the fault stayed
    t_last_inj = _injections(rec)[-1][0]
    later = [(t, p) for t, n, node, p in dec if n == "Heartbeat" and node == DRV and t > t_last_inj + 0.03]
    resumed = [t for t, n, node, p in dec if n == "MotorCommand" and t > t_last_inj + 0.01]
    assert resumed, "no valid encoder frames (answered by commands) after the loss window"
    assert later and all(p.state == "FAULT" and p.fault_code == "ENCODER_TIMEOUT" for _t, p in later)
    assert all(not p.enabled and p.tau_m_nm == 0 for t, n, node, p in dec if n == "MotorCommand" and t >= t_fault)
    _check_torque(rec, prof.controller.tau_max)


def test_invalid_encoder_frames_fault(tmp_path):
    prof, outcome, rec = _run(tmp_path, [{"type": "corrupt", "how": "bad_crc", "node": "plant",
                                          "message": "EncoderFeedback", "t_start_s": 0.3}], timeouts=_LOOSE_SP,
                              expect=_aborted_with("ENCODER_TIMEOUT"), stall_s=0.2,
                              faulted=("EncoderFeedback", "MotorCommand"))
    assert outcome.aborted is not None and "ENCODER_TIMEOUT" in outcome.aborted
    dec = _decoded(rec)
    t_f = _injections(rec)[0][0]
    hbs = [p for t, n, node, p in dec if n == "Heartbeat" and node == DRV and t >= t_f]
    assert any(p.fault_code == "ENCODER_TIMEOUT" for p in hbs)
    # every corrupted frame was counted: the driver's RejectedFrames grew by at least the injected count
    before = [p.rejected_frames for t, n, node, p in dec if n == "Heartbeat" and node == DRV and t < t_f]
    # frames corrupted after the driver's last heartbeat (it had stopped) never reached its counter, nor
    # those still queued for it then: a driver descheduled for L seconds is up to L behind the bus (the
    # recording's host_stall events of the driver bound L; 5 ms when it never stalled)
    t_last_hb = max(t for t, n, node, p in dec if n == "Heartbeat" and node == DRV)
    lag = max([0.005] + [ev["duration_s"] + 0.005 for _t, ev in rec.events
                         if ev.get("kind") == "host_stall" and ev.get("process") == "motor-driver"])
    n_inj = sum(1 for t, ev in _injections(rec) if ev["type"] == "corrupt" and t <= t_last_hb - lag)
    assert max(p.rejected_frames for p in hbs) - (before[-1] if before else 0) >= n_inj > 0
    _check_torque(rec, prof.controller.tau_max)


def test_motor_command_loss_plant_zero_torque(tmp_path):
    prof, outcome, rec = _run(tmp_path, [{"type": "drop", "node": "driver", "message": "MotorCommand",
                                          "t_start_s": 0.3}],
                              timeouts=("timeouts.setpoint_s=0.2", "timeouts.encoder_s=0.1"),
                              expect=lambda o: o.aborted is None or "driver faulted" not in o.aborted,
                              stall_s=0.1, faulted=("MotorCommand",))
    dec = _decoded(rec)
    inj = _injections(rec)
    assert inj and all(ev["node"] == "driver" for _t, ev in inj)  # merged from the driver's fault log
    t_f = inj[0][0]
    t_zero = _first_after(dec, t_f, lambda n, node, p: n == "Heartbeat" and node == PLANT
                          and p.fault_code == "COMMAND_TIMEOUT")
    assert t_zero is not None and t_zero - t_f <= prof.timeouts.command_s + SLACK_S + 0.02
    assert any(ev.get("kind") == "plant_state" and ev.get("fault") == "COMMAND_TIMEOUT" for _t, ev in rec.events)
    if outcome.aborted is None:
        assert outcome.timing.get("command_timeouts", 0) >= 1


@pytest.mark.parametrize("fault", [
    {"type": "corrupt", "how": "bad_crc", "every_n": 10},
    {"type": "corrupt", "how": "stale_counter", "every_n": 10},
    {"type": "duplicate", "every_n": 10},
], ids=["bad_crc", "stale_counter", "duplicate"])
def test_bad_setpoints_counted_never_fault(tmp_path, fault):
    prof, outcome, rec = _run(tmp_path, [{**fault, "node": "bench", "message": "TorqueSetpoint",
                                          "t_start_s": 0.3, "t_end_s": 0.8}], timeouts=_LOOSE_ALL,
                              expect=lambda o: o.aborted is None, stall_s=0.1, faulted=("TorqueSetpoint",))
    assert outcome.aborted is None, outcome.aborted
    inj = _injections(rec)
    n_inj = sum(int((ev.get("detail") or {}).get("copies", 1)) for _t, ev in inj)
    assert n_inj >= 30
    dec = _decoded(rec)
    t_f = inj[0][0]
    before = [p.rejected_frames for t, n, node, p in dec if n == "Heartbeat" and node == DRV and t < t_f]
    after = max(p.rejected_frames for t, n, node, p in dec if n == "Heartbeat" and node == DRV)
    assert after - (before[-1] if before else 0) >= n_inj
    assert outcome.report.metrics["bad_frames"] >= n_inj
    _check_torque(rec, prof.controller.tau_max)


def test_frozen_driver_ends_run(tmp_path):
    prof, outcome, rec = _run(tmp_path, [{"type": "stop_process", "target": "driver", "t_start_s": 0.3,
                                          "duration_s": 1.0}], timeouts=_LOOSE_ALL, expect=_aborted_with("frozen"),
                              stall_s=0.1, faulted=("MotorCommand",))
    assert outcome.aborted is not None
    assert "motor-driver" in outcome.aborted and "frozen" in outcome.aborted
    kinds = [ev.get("kind") for _t, ev in rec.events]
    assert "run_aborted" in kinds and "child_frozen" in kinds
    assert any(ev.get("type") == "stop_process" for _t, ev in _injections(rec))
    dec = _decoded(rec)
    t_f = _injections(rec)[0][0]
    # the plant's own watchdog took the torque away from the frozen driver
    assert _first_after(dec, t_f, lambda n, node, p: n == "Heartbeat" and node == PLANT
                        and p.fault_code == "COMMAND_TIMEOUT") is not None
    assert rec.metrics is not None  # finished and judged


def test_killed_bench_driver_safe_no_orphans_recovered(tmp_path):
    sc = next(s for s in SCENARIOS if s.name == "sigkill_bench")
    yp = tmp_path / "p.yaml"
    prof = profile_yaml("step", ["duration_s=1.5", *_LOOSE_ENC], (), yp)
    for attempt in range(4):  # rerun only if a host stall (seen in its recording) ended the run before the kill
        rr = run_bench_kill(sc, yp, tmp_path / f"killed-{attempt}.mcap", prof)
        if rr.kill_t is not None:
            break
        assert rr.path.exists(), rr.stderr
        stall = _host_stall(read_recording(rr.path), min(prof.timeouts.setpoint_s, prof.timeouts.encoder_s))
        assert stall is not None, f"the run ended before the kill without a host stall: {rr.stderr}"
    assert rr.kill_t is not None, rr.stderr
    assert rr.rc == -signal.SIGKILL
    assert rr.orphans == 0
    assert rr.recovered is not None, rr.recover_error
    j = judge_run(sc, rr, prof)
    assert j.intact and j.extra["recording_loss_s"] <= 0.1
    assert j.t_safe is not None and j.t_safe <= prof.timeouts.setpoint_s + SLACK_S
    assert j.violations == 0 and j.used == 0
    # the bench run recovered: valid, indexed, judged again from the recording alone
    p = subprocess.run([sys.executable, "-m", "bench.cli", "report", str(rr.recovered), "--json"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode in (0, 1, 4), p.stderr  # PASS, FAIL or INVALID (the rig did not keep real time)


class _Lines(threading.Thread):
    """Collects a process's stderr lines; :meth:`wait_for` blocks until one contains a text."""

    def __init__(self, stream) -> None:
        super().__init__(daemon=True)
        self.stream, self.lines, self.cond = stream, [], threading.Condition()

    def run(self) -> None:
        for line in self.stream:
            with self.cond:
                self.lines.append(line)
                self.cond.notify_all()

    def wait_for(self, text: str, timeout: float = 10.0) -> str | None:
        with self.cond:
            self.cond.wait_for(lambda: any(text in ln for ln in self.lines), timeout)
            return next((ln for ln in self.lines if text in ln), None)


def test_clear_fault_refused_while_cause_present(tmp_path):
    """Bus-level: a real motor-driver process, ENABLE, no setpoints: FAULT; CLEAR_FAULT is received and
    refused (its 'clear_refused' event; 'enabled' and 'fault' events show the log is live), the
    driver stays in FAULT."""
    ch, port = host_local_channel()
    cfg = resolve_bus_config(None, ch, None, None, None, port)
    proc = subprocess.Popen([sys.executable, "-m", "bench.driver", *cfg.cli_args(), "--verbose", "--parent-pid",
                             str(os.getpid())], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    log = _Lines(proc.stderr)
    log.start()
    try:
        with open_bus(cfg) as bus:
            def heartbeat(pred, timeout=10.0):
                end = time.monotonic() + timeout
                while time.monotonic() < end:
                    fr = bus.recv(0.05)
                    if fr is not None and fr.arbitration_id == CODEC.frame_id("Heartbeat", DRV) \
                            and CODEC.check_e2e("Heartbeat", fr.data):
                        hb = frames.parse_heartbeat(CODEC, fr.data)
                        if pred(hb):
                            return hb
                return None

            assert heartbeat(lambda hb: True, 20.0) is not None
            bus.send(*frames.driver_control(CODEC, "OPEN_SESSION", 0, node_id=DRV, session=0x77))
            end = time.monotonic() + 10.0
            grant = None
            while grant is None and time.monotonic() < end:
                fr = bus.recv(0.05)
                if fr is not None and fr.arbitration_id == CODEC.frame_id("SessionGrant", DRV):
                    grant = frames.parse_session_grant(CODEC, fr.data)
            assert grant is not None and grant.request_tag == 0x77
            bus.send(*frames.driver_control(CODEC, "ENABLE", 1, node_id=DRV, session=grant.session))
            assert log.wait_for(" enabled") is not None, log.lines  # positive control: events are logged
            hb = heartbeat(lambda hb: hb.state == "FAULT")
            assert hb is not None and hb.fault_code in ("SETPOINT_TIMEOUT", "ENCODER_TIMEOUT")
            code = hb.fault_code
            assert log.wait_for(" fault ") is not None, log.lines
            bus.send(*frames.driver_control(CODEC, "CLEAR_FAULT", 2, node_id=DRV, session=grant.session))
            refused = log.wait_for("clear_refused")
            assert refused is not None and code in refused, log.lines  # received, and refused
            assert not any("fault_cleared" in ln for ln in log.lines)
            bus.drain()  # what the driver sent before it logged the refusal (loopback: already queued here)
            hb = heartbeat(lambda hb: True)  # sent after the CLEAR_FAULT was handled
            assert hb is not None and hb.state == "FAULT" and hb.fault_code == code
    finally:
        proc.terminate()
        proc.wait(10)
