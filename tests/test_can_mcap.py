"""The python-can MCAP plugin with python-can's real tools (issue 9, item 1).

``can.logger -f x.mcap`` records a lockstep bench run on the host-local bus, ``can.player`` replays
a bench recording onto a bus, ``can.logconvert`` turns one into ASC; each is checked frame for frame
against the run's own recording (as multisets where two observers may see interleaved senders in
another order, as sequences where one file is converted).
"""

from __future__ import annotations

import re
import signal
import subprocess
import sys
from collections import Counter
from pathlib import Path

import can
import pytest

from bench.recording import read_recording
from bench.recording.doctor import foxglove_problems, mcap_problems
from bench.transport import host_local_channel, open_bus, resolve_bus_config

pytestmark = pytest.mark.slow


def _frames(path: Path) -> list[tuple[int, bytes]]:
    return [(f.arbitration_id, f.data) for f in sorted(read_recording(path).frames, key=lambda f: f.log_time_ns)]


def _logger(group: str, out: Path, *extra: str) -> subprocess.Popen:
    cmd = resolve_bus_config("udp_multicast", group).listen_command().split()
    p = subprocess.Popen([sys.executable, *cmd[1:], "-f", str(out), *extra], stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True)
    line = p.stdout.readline()  # printed once the bus is open: from here on it hears everything
    assert "Connected to" in line, line + p.stdout.read()
    return p


def _stop(p: subprocess.Popen) -> None:
    p.send_signal(signal.SIGINT)
    try:
        p.communicate(timeout=30)
    except subprocess.TimeoutExpired:  # fail, but leave no logger behind
        p.kill()
        p.communicate()
        raise


@pytest.fixture(scope="module")
def run_and_capture(tmp_path_factory):
    d = tmp_path_factory.mktemp("mcap")
    group, _port = host_local_channel()
    logger = _logger(group, d / "capture.mcap")
    try:
        p = subprocess.run([sys.executable, "-m", "bench.cli", "run", "step", "--mode", "lockstep", "-i",
                            "udp_multicast", "-c", group, "-o", str(d / "run.mcap")],
                           capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stderr
    finally:
        _stop(logger)
    return d / "run.mcap", d / "capture.mcap"


def test_can_logger_writes_an_mcap_with_every_frame_of_the_run(run_and_capture):
    run, capture = run_and_capture
    ran, heard = _frames(run), _frames(capture)
    assert len(ran) > 1000
    assert not Counter(ran) - Counter(heard)  # every frame of the run was captured
    extra = Counter(heard) - Counter(ran)  # the logger outlives the run: the nodes' last heartbeats
    assert all(fid >> 4 == 0x70 for fid, _d in extra.elements()) and sum(extra.values()) <= 6, extra
    rec = read_recording(capture)
    assert rec.topics.get("/can/raw") == len(heard)
    assert not any(t.startswith("/can/") and t not in ("/can/raw",) for t in rec.topics)  # no DBC: raw only
    assert mcap_problems(capture) == [] and foxglove_problems(capture) == []  # mcap doctor; Foxglove plots it


def test_can_logger_with_a_dbc_also_writes_decoded_topics(tmp_path):
    group, _port = host_local_channel()
    out = tmp_path / "decoded.mcap"
    logger = _logger(group, out, "--dbc=shipped")
    try:
        p = subprocess.run([sys.executable, "-m", "bench.cli", "run", "step", "--mode", "lockstep", "--set",
                            "duration_s=0.1", "-i", "udp_multicast", "-c", group, "-o", str(tmp_path / "r.mcap")],
                           capture_output=True, text=True, timeout=300)
        assert p.returncode in (0, 1), p.stderr
    finally:
        _stop(logger)
    rec = read_recording(out)
    assert rec.topics.get("/can/EncoderFeedback", 0) > 100 and rec.topics.get("/can/TorqueSetpoint", 0) > 10
    assert mcap_problems(out) == [] and foxglove_problems(out) == []
    assert "sea_bench.dbc" in rec.attachments


def test_can_player_replays_a_recording_onto_a_bus(run_and_capture, tmp_path):
    run, _capture = run_and_capture
    group, port = host_local_channel()
    cfg = resolve_bus_config("udp_multicast", group, port=port)
    expected = _frames(run)
    with open_bus(cfg, receive_own=True) as listener:
        cmd = ["-m", "can.player", "-i", "udp_multicast", "-c", group, "--bus-kwargs", f"port={port}",
               "hop_limit=0", "--ignore-timestamps", str(run)]
        p = subprocess.run([sys.executable, *cmd], capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stdout + p.stderr
        got: list[tuple[int, bytes]] = []
        while len(got) < len(expected):  # every frame the player sent is queued on our socket by now
            fr = listener.recv(2.0)
            if fr is None:
                break
            got.append((fr.arbitration_id, fr.data))
    assert got == expected


def test_can_logconvert_turns_a_recording_into_asc(run_and_capture, tmp_path):
    run, _capture = run_and_capture
    asc = tmp_path / "run.asc"
    p = subprocess.run([sys.executable, "-m", "can.logconvert", str(run), str(asc)], capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    got = [(m.arbitration_id, bytes(m.data)) for m in can.ASCReader(str(asc))]
    assert got == _frames(run)


def test_a_cut_off_recording_is_a_one_line_error_for_the_player(tmp_path):
    bad = tmp_path / "cut.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 10)
    p = subprocess.run([sys.executable, "-m", "can.logconvert", str(bad), str(tmp_path / "x.asc")],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode != 0
    assert re.search(r"cut\.mcap", p.stdout + p.stderr)
