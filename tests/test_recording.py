"""MCAP recording: writer/reader round trip, undecodable frames, damaged files."""

from __future__ import annotations

import json
import math
import struct

import pytest
from mcap.reader import make_reader

from bench.errors import RecordingError
from bench.protocol import Codec, frames
from bench.recording.reader import read_recording
from bench.recording.writer import RAW_TOPIC, RunWriter

CODEC = Codec.load()


def sample_frames() -> list[tuple[int, int, bytes]]:
    """(log time ns, id, data) of a short, realistic bus sequence (some log times equal)."""
    out = []
    t = 1_000
    out.append((t, *frames.param_set(CODEC, "EPS_INV", 900.0, 0)))
    out.append((t, *frames.param_ack(CODEC, "EPS_INV", "OK", 900.0, 0)))
    out.append((t + 1, *frames.driver_control(CODEC, "ENABLE", 0)))
    out.append((t + 1, *frames.heartbeat(CODEC, 1, "ENABLED", "NONE", 0)))
    for n in range(30):
        tn = 200_000 * n + 5_000
        if n % 5 == 0:
            out.append((tn, *frames.torque_setpoint(CODEC, 0.1 * n, 0.0, 0.0, (n // 5) % 16)))
        out.append((tn, *frames.encoder_feedback(CODEC, n, 1000 + n, 7, n % 16)))
        out.append((tn + 1, *frames.motor_command(CODEC, 0.01 * n, n, n % 16, active=n % 2 == 0)))
        if n % 10 == 0:
            out.append((tn + 2, *frames.plant_truth(CODEC, 0.5, 0.1, 0.0, 0.0)))
            out.append((tn + 2, *frames.driver_telemetry(CODEC, 0.5, 0.01 * n, 3.5)))
    return out


def write(path, items, *, events=(), metrics=None, metadata=None, attachments=None):
    w = RunWriter(path, codec=CODEC, metadata=metadata or {"run": {"mode": "test"}},
                  attachments=attachments or {"note.txt": ("text/plain", b"hello")})
    for t, fid, data in items:
        w.frame(t, fid, data)
    for t, kind, fields in events:
        w.event(t, kind, **fields)
    w.close(metrics)
    return w


def test_round_trip_frames_events_metrics(tmp_path):
    items = sample_frames()
    p = tmp_path / "run.mcap"
    w = write(p, items, events=[(5, "enabled", {"node": "driver"}), (6_000_000, "run_end", {"ticks": 30})],
              metrics={"rms_error_nm": 0.012, "samples": 30, "ok": True},
              metadata={"run": {"mode": "test", "transport": "none"}, "versions": {"x": "1"}})
    assert w.frames_written == len(items) and w.decode_errors == 0
    rec = read_recording(p)
    assert [(f.log_time_ns, f.arbitration_id, f.data) for f in rec.frames] == items
    assert rec.events == [(5, {"kind": "enabled", "node": "driver"}),
                          (6_000_000, {"kind": "run_end", "ticks": 30})]
    assert rec.metrics == {"rms_error_nm": 0.012, "samples": 30, "ok": True}
    assert rec.metadata == {"run": {"mode": "test", "transport": "none"}, "versions": {"x": "1"}}
    assert rec.run["mode"] == "test"
    assert rec.attachments == {"note.txt": b"hello"}
    assert rec.topics[RAW_TOPIC] == len(items)
    assert rec.topics["/can/EncoderFeedback"] == 30 and rec.topics["/can/MotorCommand"] == 30


def test_decoded_topics_hold_si_values(tmp_path):
    p = tmp_path / "run.mcap"
    write(p, sample_frames())
    with open(p, "rb") as fh:
        msgs = [(ch.topic, json.loads(m.data)) for _s, ch, m in make_reader(fh).iter_messages()]
    cmds = [o for t, o in msgs if t == "/can/MotorCommand"]
    assert [o["EchoSeq"] for o in cmds] == list(range(30))
    assert cmds[3]["TauM"] == pytest.approx(0.03)
    assert all(o["node_id"] == 1 for o in cmds)
    tel = [o for t, o in msgs if t == "/can/DriverTelemetry"]
    assert tel[0]["V"] == pytest.approx(3.5)


def test_recording_without_metrics(tmp_path):
    p = tmp_path / "run.mcap"
    write(p, sample_frames()[:5])
    assert read_recording(p).metrics is None


def test_undecodable_frames_kept_raw_with_decode_error_event(tmp_path):
    good = sample_frames()[:4]
    fid, ctl = frames.driver_control(CODEC, "NOP", 1)
    bad_cmd = bytearray(ctl)
    bad_cmd[2] = 9  # Command 9: not in the value table
    bad = [
        (50, 0x500, bytes(8)),  # unknown message class
        (51, CODEC.frame_id("EncoderFeedback"), bytes(5)),  # wrong length
        (52, fid, bytes(bad_cmd)),  # raw value out of the DBC range
    ]
    p = tmp_path / "run.mcap"
    w = write(p, good + bad)
    assert w.decode_errors == 3
    rec = read_recording(p)
    assert [(f.log_time_ns, f.arbitration_id, f.data) for f in rec.frames] == good + bad
    errs = [(t, ev) for t, ev in rec.events if ev["kind"] == "decode_error"]
    assert [t for t, _ in errs] == [50, 51, 52]
    assert [ev["id"] for _, ev in errs] == [0x500, CODEC.frame_id("EncoderFeedback"), fid]
    assert [ev["data"] for _, ev in errs] == [d.hex() for _, _, d in bad]
    assert all(ev["reason"] for _, ev in errs)
    assert "length" in errs[1][1]["reason"]
    assert rec.topics.get("/can/DriverControl", 0) == 1  # only the good one
    assert rec.topics.get("/can/EncoderFeedback", 0) == 0


def test_recorded_json_is_strict_even_with_nan(tmp_path):
    fid, data = frames.param_set(CODEC, "EPS_INV", 1.0, 0)
    raw = bytearray(data)
    raw[4:8] = struct.pack("<f", math.nan)
    raw[0] = CODEC.compute_crc("ParamSet", bytes(raw))
    p = tmp_path / "run.mcap"
    write(p, [(1, fid, bytes(raw))], metrics={"settling_time_s": math.nan})

    def refuse(token):
        raise ValueError(f"non-JSON token {token}")

    with open(p, "rb") as fh:
        for _s, _ch, m in make_reader(fh).iter_messages():
            json.loads(m.data, parse_constant=refuse)


@pytest.fixture()
def good_file(tmp_path):
    p = tmp_path / "good.mcap"
    write(p, sample_frames(), metrics={"a": 1.0})
    return p


def test_truncated_file_gives_recording_error_naming_the_file(good_file, tmp_path):
    blob = good_file.read_bytes()
    cuts = sorted({0, 8, 9, 20, 64, len(blob) // 3, len(blob) // 2, len(blob) - 200, len(blob) - 30,
                   len(blob) - 9, len(blob) - 1} | set(range(0, len(blob), max(1, len(blob) // 40))))
    for n in cuts:
        p = tmp_path / f"cut_{n}.mcap"
        p.write_bytes(blob[:n])
        with pytest.raises(RecordingError) as info:
            read_recording(p)
        assert str(p) in str(info.value), n


@pytest.mark.parametrize("n", [1, 4, 7])
def test_file_cut_inside_the_magic_gives_recording_error(good_file, tmp_path, n):
    p = tmp_path / "tiny.mcap"
    p.write_bytes(good_file.read_bytes()[:n])
    with pytest.raises(RecordingError, match="tiny.mcap"):
        read_recording(p)


def test_garbage_and_missing_files(tmp_path):
    p = tmp_path / "notes.mcap"
    p.write_text("this is not an MCAP file\n" * 20)
    with pytest.raises(RecordingError, match="notes.mcap"):
        read_recording(p)
    with pytest.raises(RecordingError, match="absent.mcap"):
        read_recording(tmp_path / "absent.mcap")


def test_writer_to_unwritable_path_is_recording_error(tmp_path):
    with pytest.raises(RecordingError):
        RunWriter(tmp_path / "no" / "such" / "dir" / "x.mcap", codec=CODEC)
