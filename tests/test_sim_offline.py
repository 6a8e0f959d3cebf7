"""Offline simulator: recording content, determinism, and re-judging / re-running from the recording."""

from __future__ import annotations

import json
import operator
import shutil

import pytest
from mcap.reader import make_reader

from bench import __version__
from bench.driver.core import DriverConfig, DriverCore
from bench.profiles import load_profile, load_profile_text
from bench.protocol import Codec, frames
from bench.session import PARAM_ORDER
from bench.recording.reader import read_recording
from bench.recording.writer import RAW_TOPIC
from bench.report.judge import (
    DBC_ATTACHMENT,
    PROFILE_ATTACHMENT,
    judge_recording,
    recording_codec,
    recording_profile,
    recording_series,
)
from bench.report.metrics import compute_metrics
from bench.sim.offline import InProcessBus, simulate

CODEC = Codec.load()
SHORT = ["duration_s=0.1"]


@pytest.fixture(scope="module")
def step_runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("sim")
    prof = load_profile("step", overrides=SHORT)
    outs = [simulate(prof, d / f"step{i}.mcap") for i in range(2)]
    return prof, outs


def _ids(name: str) -> int:
    return CODEC.frame_id(name, 1)


# ------------------------------------------------------------------ recording content
def test_outcome_and_tick_structure(step_runs):
    prof, (out, _) = step_runs
    assert out.ticks == prof.n_ticks == 500
    assert out.driver_state == "DISABLED"  # disabled at the end of the sequence
    assert set(out.param_results.values()) == {"OK"} and len(out.param_results) == len(PARAM_ORDER)
    rec = read_recording(out.path)
    assert len(rec.frames) == out.frames
    by_id: dict[int, list] = {}
    for f in rec.frames:
        by_id.setdefault(f.arbitration_id, []).append(f)
    enc = [frames.parse_encoder_feedback(CODEC, f.data) for f in by_id[_ids("EncoderFeedback")]]
    cmd = [frames.parse_motor_command(CODEC, f.data) for f in by_id[_ids("MotorCommand")]]
    assert [e.seq for e in enc] == list(range(500))
    assert [c.echo_seq for c in cmd] == list(range(500))
    assert all(c.enabled for c in cmd)  # enabled for the whole run
    assert len(by_id[_ids("TorqueSetpoint")]) == 500 // prof.setpoint_decimation
    assert len(by_id[_ids("PlantTruth")]) == 500 // prof.truth_decimation
    # each command follows its encoder frame directly (lockstep order)
    order = [f.arbitration_id for f in rec.frames if f.arbitration_id in (_ids("EncoderFeedback"), _ids("MotorCommand"))]
    assert order == [_ids("EncoderFeedback"), _ids("MotorCommand")] * 500
    times = [f.log_time_ns for f in rec.frames]
    assert times == sorted(times) and len(set(times)) == len(times)


def test_recording_has_raw_and_decoded_topics_with_json_schemas(step_runs):
    _, (out, _) = step_runs
    with open(out.path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        channels = {c.topic: c for c in summary.channels.values()}
        schemas = summary.schemas
        counts = {}
        for _s, ch, msg in reader.iter_messages():
            obj = json.loads(msg.data)
            counts[ch.topic] = counts.get(ch.topic, 0) + 1
            if ch.topic == "/can/EncoderFeedback":
                assert set(obj) >= {"Seq", "MotorCounts", "JointCounts", "node_id"}
    expected = {"EncoderFeedback", "MotorCommand", "TorqueSetpoint", "DriverControl", "ParamSet", "ParamAck", "SessionGrant",
                "Heartbeat", "PlantTruth", "DriverTelemetry"}
    assert {t for t in channels if t.startswith("/can/") and t != RAW_TOPIC} == {f"/can/{n}" for n in expected}
    for name in expected:
        ch = channels[f"/can/{name}"]
        assert ch.message_encoding == "json"
        sc = schemas[ch.schema_id]
        assert sc.encoding == "jsonschema"
        js = json.loads(sc.data)
        assert js["type"] == "object"
        assert set(js["properties"]) == {s.name for s in CODEC.spec(name).signals} | {"node_id"}
    decoded_total = sum(v for k, v in counts.items() if k.startswith("/can/") and k != RAW_TOPIC)
    assert counts[RAW_TOPIC] == decoded_total == out.frames


def test_recording_metadata_and_attachments(step_runs):
    prof, (out, _) = step_runs
    rec = read_recording(out.path)
    assert rec.run["mode"] == "offline" and rec.run["profile"] == "step"
    assert rec.run["protocol_version"] == str(CODEC.protocol_version)
    assert rec.metadata["profile"]["name"] == "step"
    assert rec.metadata["versions"]["sea_bench"] == __version__
    assert {"cantools", "mcap", "numpy"} <= set(rec.metadata["versions"])
    assert rec.attachments[DBC_ATTACHMENT].decode() == CODEC.dbc_text
    assert load_profile_text(rec.attachments[PROFILE_ATTACHMENT].decode()) == prof
    assert recording_profile(rec) == prof


def test_recording_carries_the_judged_metrics_and_limits(step_runs):
    prof, (out, _) = step_runs
    m = read_recording(out.path).metrics
    assert m["profile"] == "step" and m["passed"] is out.report.passed
    for key, val in out.report.metrics.items():
        assert m["metrics"][key] == pytest.approx(val, nan_ok=True), key
    recorded = [(r["metric"], r["op"], r["limit"]) for r in m["limits"]]
    assert set((lim.metric, lim.op, lim.value) for lim in prof.limits) <= set(recorded)  # (+ the judge's own)
    ops = {"<=": operator.le, ">=": operator.ge, "<": operator.lt, ">": operator.gt, "==": operator.eq}
    for r in m["limits"]:  # each verdict is its value against its limit
        assert r["passed"] is ops[r["op"]](r["value"], r["limit"]), r
    assert m["passed"] is all(r["passed"] for r in m["limits"])


# ------------------------------------------------------------------ determinism and re-judging
def test_two_runs_give_identical_frames_and_metrics(step_runs):
    _, (a, b) = step_runs
    ra, rb = read_recording(a.path), read_recording(b.path)
    assert [(f.log_time_ns, f.arbitration_id, f.data) for f in ra.frames] == \
        [(f.log_time_ns, f.arbitration_id, f.data) for f in rb.frames]
    assert ra.events == rb.events
    ja, jb = judge_recording(a.path), judge_recording(b.path)
    assert ja.as_dict() == jb.as_dict()
    m = ja.metrics
    assert m["samples"] == 500 and m["ticks_without_command"] == 0 and m["mode"] == "offline"
    assert 0.0 < m["settling_time_s"] < 0.05  # the step at 50 ms settles within the 100 ms run
    assert {r.limit.metric for r in ja.results} >= {lim.metric for lim in recording_profile(ra).limits}


def test_rejudge_from_the_recording_alone(step_runs, tmp_path, monkeypatch):
    _, (out, _) = step_runs
    moved = tmp_path / "elsewhere" / "run.mcap"
    moved.parent.mkdir()
    shutil.copy(out.path, moved)
    monkeypatch.setenv("SEA_BENCH_DBC", str(tmp_path / "no-such.dbc"))  # the repo DBC is out of reach
    monkeypatch.chdir(tmp_path)
    rep = judge_recording(moved)
    assert rep.as_dict() == judge_recording(out.path).as_dict()
    rec = read_recording(moved)
    prof, codec = recording_profile(rec), recording_codec(rec)
    series = recording_series(rec, prof, codec)
    direct = compute_metrics(series, prof.setpoint.signal)
    assert {k: v for k, v in rep.metrics.items() if k in direct} == direct


def test_rerunning_driver_core_on_recorded_frames_reproduces_tau_m(step_runs):
    _, (out, _) = step_runs
    rec = read_recording(out.path)
    prof, codec = recording_profile(rec), recording_codec(rec)
    driver = DriverCore(codec, DriverConfig(control_rate_hz=prof.controller.rate_hz))
    keep = {codec.frame_id(n, 1) for n in ("MotorCommand", "ParamAck", "DriverTelemetry")}
    replay = []
    for f in rec.frames:
        for fid, data in driver.on_frame(f.arbitration_id, f.data, f.log_time_ns * 1e-9):
            if fid in keep:
                replay.append((fid, data))
    recorded = [(f.arbitration_id, f.data) for f in rec.frames if f.arbitration_id in keep]
    assert len(replay) == len(recorded) > 500
    assert replay == recorded
    taus = [frames.parse_motor_command(codec, d).tau_m_nm for fid, d in replay if fid == codec.frame_id("MotorCommand", 1)]
    series = recording_series(rec, prof, codec)
    assert list(series.tau_m_nm) == taus
    assert any(t != 0.0 for t in taus)


def test_truth_follows_the_step(step_runs):
    prof, (out, _) = step_runs
    rec = read_recording(out.path)
    s = recording_series(rec, prof, recording_codec(rec))
    assert abs(s.truth_tau_s_nm[-1] - 5.0) < 0.2
    assert abs(s.truth_tau_s_nm[0]) < 1e-3


@pytest.mark.parametrize("name", ["hold_push", "weighted_sine", "chirp"])
def test_other_profiles_are_deterministic(name, tmp_path):
    prof = load_profile(name, overrides=SHORT)
    a = simulate(prof, tmp_path / "a.mcap")
    b = simulate(prof, tmp_path / "b.mcap")
    fa, fb = read_recording(a.path).frames, read_recording(b.path).frames
    assert fa == fb and len(fa) == a.frames
    assert judge_recording(a.path).as_dict() == judge_recording(b.path).as_dict()


def test_transport_delay_changes_the_run(tmp_path):
    p0 = load_profile("step", overrides=SHORT)
    p1 = load_profile("step", overrides=SHORT + ["controller.transport_delay_ticks=2"])
    f0 = read_recording(simulate(p0, tmp_path / "a.mcap").path).frames
    f1 = read_recording(simulate(p1, tmp_path / "b.mcap").path).frames
    assert f0 != f1


def test_profile_q_changes_the_run(tmp_path):
    p0 = load_profile("step", overrides=SHORT)
    p1 = load_profile("step", overrides=SHORT + ["controller.Q=[[4.0, 0.0], [0.0, 1.0]]"])
    f0 = read_recording(simulate(p0, tmp_path / "a.mcap").path).frames
    f1 = read_recording(simulate(p1, tmp_path / "b.mcap").path).frames
    assert f0 != f1


# ------------------------------------------------------------------ InProcessBus
class _Echo:
    def __init__(self, reply_to: int, reply: tuple[int, bytes]) -> None:
        self.seen: list[int] = []
        self.reply_to, self.reply = reply_to, reply

    def on_frame(self, fid, data, now_s):
        self.seen.append(fid)
        return [self.reply] if fid == self.reply_to else []


def test_in_process_bus_broadcasts_in_fifo_order():
    a = _Echo(0x11, (0x21, bytes(8)))
    b = _Echo(0x21, (0x31, bytes(8)))
    c = _Echo(-1, (0, b""))
    bus = InProcessBus({"a": a, "b": b, "c": c}, None)
    bus.send("c", [(0x11, bytes(8))], 0.0)
    assert c.seen == [0x21, 0x31]  # the sender does not hear itself
    assert a.seen == [0x11, 0x31] and b.seen == [0x11, 0x21]
    assert bus.frames == 3
