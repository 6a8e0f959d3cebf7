"""Recordings Foxglove can open and plot (issue 9, item 6), checked with real runs: a realtime run, a
killed and recovered one (real processes on the host-local bus; the ``can.logger`` captures are
checked in tests/test_can_mcap.py).

Each file must pass the ``mcap doctor``-style checks (bench/recording/doctor.py: every CRC, the
summary, the indexes, the statistics) and every topic but the binary ``/can/capture`` must be one
Foxglove's MCAP loader decodes (JSON with a JSON Schema it maps, bytes as base64). A realtime
recording must carry the judged ticks as ``/loop/tick``. Recordings written before base64 (payloads
as hex) still read back, built here with the mcap writer.
"""

from __future__ import annotations

import binascii
import json
import subprocess
import sys
from pathlib import Path

import jsonschema
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from bench.can_mcap import McapReader
from bench.profiles import load_profile
from bench.recording import read_recording
from bench.recording.doctor import foxglove_problems, mcap_problems
from bench.recording.loop_topics import LOOP_TOPIC, bucket_ticks
from bench.recording.reader import stream_recording
from bench.recording.recover import recover
from bench.recording.writer import CAPTURE_SCHEMA_ENCODING, CAPTURE_TOPIC, RAW_TOPIC
from bench.report.judge import first_tick_ns, judge_and_amend, recording_codec, recording_series
from bench.runner.run import RunOptions, run_on_bus
from bench.transport import resolve_bus_config
from test_loop_topics import _reference

pytestmark = pytest.mark.slow
OPAQUE = (CAPTURE_TOPIC,)
#: watchdogs loose enough that a loaded host does not end the run in its first ticks
LOOSE = ("timeouts.setpoint_s=0.2", "timeouts.encoder_s=0.1", "timeouts.command_s=0.1")


def _messages(path: Path, topic: str):
    with path.open("rb") as fh:
        yield from make_reader(fh).iter_messages(topics=[topic], log_time_order=False)


def _assert_valid(path: Path) -> None:
    assert mcap_problems(path) == []
    assert foxglove_problems(path, opaque=OPAQUE) == []


@pytest.fixture(scope="module")
def realtime(tmp_path_factory):
    prof = load_profile("sine", ["duration_s=1.0", *LOOSE])
    out = tmp_path_factory.mktemp("rt") / "rt.mcap"
    outcome = run_on_bus(prof, RunOptions(bus=resolve_bus_config(), output=out, mode="realtime"))
    assert outcome.report is not None, outcome.aborted
    judge_and_amend(out)  # the judge step of a bus run with this branch's judge (see bench/report/judge.py)
    return prof, out


def test_a_realtime_recording_passes_the_doctor_and_foxglove_can_plot_every_topic(realtime):
    _prof, out = realtime
    _assert_valid(out)
    topics = read_recording(out).topics
    assert topics.get(CAPTURE_TOPIC, 0) > 0 and topics.get(RAW_TOPIC, 0) > 0 and topics.get(LOOP_TOPIC, 0) > 0
    with out.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    channels = list(summary.channels.values())
    assert len({c.topic for c in channels}) == len(channels)  # one channel per topic (amending copies none twice)
    cap = next(c for c in channels if c.topic == CAPTURE_TOPIC)
    assert summary.schemas[cap.schema_id].encoding == CAPTURE_SCHEMA_ENCODING  # a schema record, described


def test_raw_payloads_are_base64_as_the_schema_says(realtime):
    _prof, out = realtime
    n = 0
    for schema, _ch, msg in _messages(out, RAW_TOPIC):
        assert json.loads(schema.data)["properties"]["data"]["contentEncoding"] == "base64"
        obj = json.loads(msg.data)
        assert len(binascii.a2b_base64(obj["data"], strict_mode=True)) == obj["dlc"]
        n += 1
    assert n > 10


def test_the_loop_topic_holds_the_decimated_judged_ticks_of_the_run(realtime):
    prof, out = realtime
    rec = stream_recording(out)
    series = recording_series(rec, prof, recording_codec(rec))
    m = bucket_ticks(prof.controller.rate_hz, n_ticks=prof.n_ticks)
    ticks = _reference(series, m)
    assert len(ticks) > 100
    msgs = list(_messages(out, LOOP_TOPIC))
    validator = jsonschema.Draft202012Validator(json.loads(msgs[0][0].data))
    for _s, _c, msg in msgs:
        validator.validate(json.loads(msg.data))
    got = [json.loads(msg.data) for _s, _c, msg in msgs]
    assert [round(g["t_s"] * prof.controller.rate_hz) for g in got] == ticks
    errors = (series.tau_d_nm - series.tau_s_nm).tolist()
    assert max(g["error_nm"] for g in got) == pytest.approx(max(errors))  # the worst tick is in
    t0 = first_tick_ns(rec, series)
    frames_t = [f.log_time_ns for f in rec.frames]
    assert min(frames_t) < t0 < max(frames_t)
    assert msgs[0][2].log_time == t0 and msgs[-1][2].log_time <= max(frames_t)  # on the frames' clock
    judge_and_amend(out)  # judging again replaces the topic
    assert sum(1 for _ in _messages(out, LOOP_TOPIC)) == len(ticks)


def test_a_lockstep_runs_loop_topic_spans_the_run_on_the_recordings_clock(tmp_path):
    """Lockstep ticks at its own, uneven pace: every /loop/tick message is logged at the log time of its
    tick's encoder frame (not at tick time, nor at a mean pace: both drift from the frames)."""
    import json

    prof = load_profile("sine", ["duration_s=0.5"])
    out = tmp_path / "ls.mcap"
    outcome = run_on_bus(prof, RunOptions(bus=resolve_bus_config(), output=out, mode="lockstep"))
    assert outcome.aborted is None, outcome.aborted
    _assert_valid(out)
    rec = stream_recording(out)
    codec = recording_codec(rec)
    series = recording_series(rec, prof, codec)
    t0 = first_tick_ns(rec, series)
    enc: dict[int, int] = {}
    for f in rec.frames:
        if f.log_time_ns >= t0 and codec.identify(f.arbitration_id)[0] == "EncoderFeedback":
            enc.setdefault(int(codec.decode(f.arbitration_id, f.data).signals["Seq"]), f.log_time_ns)
    msgs = list(_messages(out, LOOP_TOPIC))
    assert len(msgs) > 10
    rate = prof.controller.rate_hz
    for _s, _c, msg in msgs:
        tick = series.tick0 + round(json.loads(msg.data)["t_s"] * rate)
        assert msg.log_time == enc[tick & 0xFFFF], tick


def test_a_killed_realtime_run_recovered_passes_the_doctor(tmp_path):
    from bench.runner.fault_matrix import SCENARIOS
    from bench.runner.fault_matrix.runs import profile_yaml, run_bench_kill

    sc = next(s for s in SCENARIOS if s.name == "sigkill_bench")
    yp = tmp_path / "p.yaml"
    prof = profile_yaml("step", ["duration_s=1.5", *LOOSE], (), yp)
    for attempt in range(3):  # a host stall may end the run before the kill: then try again
        rr = run_bench_kill(sc, yp, tmp_path / f"killed-{attempt}.mcap", prof)
        if rr.kill_t is not None:
            break
    assert rr.kill_t is not None and rr.recovered is not None, (rr.stderr, rr.recover_error)
    assert mcap_problems(rr.path) != []  # cut off: no summary, no footer
    _assert_valid(rr.recovered)
    rec = read_recording(rr.recovered)
    assert len(rec.frames) > 1000 and rec.topics.get(RAW_TOPIC, 0) > 0
    again = tmp_path / "again.mcap"  # `bench recover` also writes the judged ticks
    p = subprocess.run([sys.executable, "-m", "bench.cli", "recover", str(rr.recovered), "-o", str(again)],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    _assert_valid(again)
    rec = stream_recording(again)
    series = recording_series(rec, prof, recording_codec(rec))
    ticks = _reference(series, bucket_ticks(prof.controller.rate_hz, n_ticks=prof.n_ticks))
    assert len(ticks) > 10 and sum(1 for _ in _messages(again, LOOP_TOPIC)) == len(ticks)


# the can.logger captures (raw only, and with the DBC's decoded topics): tests/test_can_mcap.py


# ------------------------------------------------------------------ recordings in the old form (hex)
_OLD_RAW_SCHEMA = {"title": "CanFrame", "type": "object", "properties": {
    "id": {"type": "integer"}, "dlc": {"type": "integer"}, "data": {"type": "string", "description": "payload, hex"}}}
#: payloads whose hex text is also valid base64 ("1234", "abcdef01"): only the schema tells the forms apart
_OLD_FRAMES = [(1_000, 0x101, bytes.fromhex("1234")), (2_000, 0x102, bytes.fromhex("abcdef01")),
               (3_000, 0x103, bytes(range(8))), (4_000, 0x104, b"")]


def _old_form(path: Path, *, finish: bool = True) -> None:
    with path.open("wb") as fh:
        w = Writer(fh, chunk_size=64)
        w.start(profile="", library="sea-bench (before base64)")
        sid = w.register_schema("CanFrame", "jsonschema", json.dumps(_OLD_RAW_SCHEMA).encode())
        ch = w.register_channel(RAW_TOPIC, "json", sid)
        esid = w.register_schema("BenchEvent", "jsonschema", b'{"type": "object", "properties": {}}')
        w.register_channel("/bench/events", "json", esid)
        for t, fid, data in _OLD_FRAMES:
            w.add_message(ch, t, b'{"id":%d,"dlc":%d,"data":"%s"}' % (fid, len(data), data.hex().encode()), t, 0)
        if finish:
            w.finish()
        else:
            w.flush()  # the chunks are on disk, the summary never written: a killed writer's file


def test_a_recording_in_the_old_form_reads_back_the_same_frames(tmp_path):
    old = tmp_path / "old.mcap"
    _old_form(old)
    assert mcap_problems(old) == []
    want = [(fid, data) for _t, fid, data in _OLD_FRAMES]
    assert [(f.arbitration_id, f.data) for f in read_recording(old).frames] == want
    assert [(f.arbitration_id, f.data) for f in stream_recording(old).frames] == want
    assert [(m.arbitration_id, bytes(m.data)) for m in McapReader(old)] == want  # can.player / can.logconvert


def test_a_cut_off_recording_in_the_old_form_recovers_in_its_own_form(tmp_path):
    cut = tmp_path / "cut.mcap"
    _old_form(cut, finish=False)
    res = recover(cut)
    assert mcap_problems(res.output) == []
    assert [(f.arbitration_id, f.data) for f in read_recording(res.output).frames] == [
        (fid, data) for _t, fid, data in _OLD_FRAMES]


def test_the_doctor_finds_a_damaged_chunk_and_topics_foxglove_cannot_decode(tmp_path, realtime):
    _prof, out = realtime
    blob = bytearray(out.read_bytes())
    bad = tmp_path / "flipped.mcap"
    blob[len(blob) // 3] ^= 0xFF  # inside a chunk of the data section
    bad.write_bytes(bytes(blob))
    assert mcap_problems(bad) != []
    odd = tmp_path / "odd.mcap"
    with odd.open("wb") as fh:
        w = Writer(fh)
        w.start()
        cbor = w.register_channel("/cbor", "cbor", 0)
        sid = w.register_schema("N", "jsonschema", b'{"type": "object", "properties": {"x": {"type": "null"}}}')
        null = w.register_channel("/null", "json", sid)
        w.add_message(cbor, 1, b"\xa0", 1)
        w.add_message(null, 2, b'{"x": null}', 2)
        w.finish()
    assert mcap_problems(odd) == []
    assert len(foxglove_problems(odd)) == 2
