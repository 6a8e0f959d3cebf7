"""Bad CLI input exits 2 with one clear line on stderr and no traceback (issue 4, section 3).

Exit codes (bench/cli.py): 0 pass, 1 a limit failed, 2 invalid input, 3 aborted.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from bench.cli import app
from bench.profiles import load_profile
from bench.protocol import Codec
from bench.recording.metadata import recording_metadata
from bench.sim.offline import simulate

CODEC = Codec.load()


def invoke(args: list[str]):
    return CliRunner().invoke(app, [str(a) for a in args])


def assert_invalid(res, *needles: str) -> str:
    """Exit 2, exactly one non-empty stderr line starting with 'error:', naming ``needles``; no traceback."""
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    assert res.exit_code == 2, (res.exit_code, res.output)
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, res.stderr
    line = lines[0]
    assert line.startswith("error: "), line
    assert "Traceback" not in res.output and "Traceback" not in res.stderr
    for n in needles:
        assert n in line, (n, line)
    return line


@pytest.fixture
def garbage(tmp_path) -> Path:
    p = tmp_path / "garbage.mcap"
    p.write_bytes(b"this is not an MCAP file\x00\xff" * 10)
    return p


@pytest.fixture
def in_tmp(tmp_path, monkeypatch) -> Path:
    monkeypatch.chdir(tmp_path)  # default outputs (runs/...) land here
    return tmp_path


# ------------------------------------------------------------------ profiles and --set
@pytest.mark.parametrize("cmd", ["sim", "run"])
def test_unknown_profile(in_tmp, cmd):
    res = invoke([cmd, "no_such_profile", "-o", in_tmp / "x.mcap"])
    assert_invalid(res, "no_such_profile", "no profile named")
    assert not (in_tmp / "x.mcap").exists()


def test_profile_file_that_is_not_a_profile(in_tmp, garbage):
    assert_invalid(invoke(["sim", garbage, "-o", in_tmp / "x.mcap"]), str(garbage))


@pytest.mark.parametrize("cmd", ["sim", "run"])
@pytest.mark.parametrize("override, needle", [
    ("controller.no_such_key=1", "no_such_key"),
    ("no_such_section.x=1", "no_such_section"),
    ("duration_s", "path=value"),
    ("=3", "empty path"),
])
def test_bad_set_path(in_tmp, cmd, override, needle):
    res = invoke([cmd, "step", "--set", override, "-o", in_tmp / "x.mcap"])
    assert_invalid(res, needle)
    assert not (in_tmp / "x.mcap").exists()


@pytest.mark.parametrize("cmd", ["sim", "run"])
@pytest.mark.parametrize("override, needle", [
    ("duration_s=abc", "duration_s"),
    ("duration_s=-1", "duration_s"),
    ("controller.eps_inv=nan", "eps_inv"),
    ("controller.rate_hz=[1, 2]", "rate_hz"),
])
def test_bad_set_value(in_tmp, cmd, override, needle):
    res = invoke([cmd, "step", "--set", override, "-o", in_tmp / "x.mcap"])
    assert_invalid(res, needle)
    assert not (in_tmp / "x.mcap").exists()


# ------------------------------------------------------------------ run options
@pytest.mark.parametrize("mode", ["warp", "", "LOCKSTEP", "offline"])
def test_unknown_mode(in_tmp, mode):
    res = invoke(["run", "step", "--mode", mode, "-o", in_tmp / "x.mcap"])
    assert_invalid(res, "--mode", repr(mode))
    assert not (in_tmp / "x.mcap").exists()


def test_attach_needs_realtime(in_tmp):
    assert_invalid(invoke(["run", "step", "--attach", "--mode", "lockstep", "-o", in_tmp / "x.mcap"]), "--mode")


@pytest.mark.parametrize("iface", [[], ["--interface", "udp_multicast"]])
@pytest.mark.parametrize("channel", ["ff02::1", "ff15::5ea:1", "ff0e::1", "239.1.2.3", "::1", "not-an-address"])
def test_host_local_channel_outside_ff11_is_refused(in_tmp, iface, channel):
    res = invoke(["run", "step", *iface, "--channel", channel, "-o", in_tmp / "x.mcap"])
    line = assert_invalid(res, "--channel", channel)
    assert "ff11::/16" in line or "not an IPv6 multicast group" in line
    assert not (in_tmp / "x.mcap").exists()


@pytest.mark.parametrize("args, needle", [
    (["--port", "80"], "--port"),
    (["--bitrate", "-5"], "--bitrate"),
    (["--interface", "socketcan"], "--channel"),
    (["--interface", "no_such_interface", "--channel", "x"], "--interface"),
])
def test_bad_bus_options(in_tmp, args, needle):
    assert_invalid(invoke(["run", "step", *args, "-o", in_tmp / "x.mcap"]), needle)


@pytest.mark.parametrize("node_id", ["99", "-1"])
def test_bad_node_id(in_tmp, node_id):
    res = invoke(["run", "step", "--mode", "lockstep", "--node-id", node_id, "-o", in_tmp / "x.mcap"])
    assert_invalid(res, "--node-id")
    assert not (in_tmp / "x.mcap").exists()


def test_output_in_missing_directory(in_tmp):
    assert_invalid(invoke(["sim", "step", "-o", in_tmp / "no" / "such" / "x.mcap"]), "cannot open")


# ------------------------------------------------------------------ report / recover
def test_report_missing_recording(in_tmp):
    assert_invalid(invoke(["report", in_tmp / "nope.mcap"]), "nope.mcap", "no such recording")


def test_report_garbage_file(garbage):
    assert_invalid(invoke(["report", garbage]), str(garbage))


def test_report_directory(in_tmp):
    assert_invalid(invoke(["report", in_tmp]), str(in_tmp))


def _mcap_with(path: Path, attachments: dict) -> Path:
    from bench.recording.writer import RunWriter

    RunWriter(path, codec=CODEC, metadata={}, attachments=attachments).close()
    return path


def test_report_mcap_that_is_not_a_bench_recording(tmp_path):
    path = _mcap_with(tmp_path / "empty.mcap", {})
    assert_invalid(invoke(["report", path]), str(path), "not a bench recording")


def test_report_recording_with_binary_attachment(tmp_path):
    from bench.report.judge import DBC_ATTACHMENT, PROFILE_ATTACHMENT

    _meta, att = recording_metadata(load_profile("step"), CODEC, mode="offline", transport="in-process")
    path = _mcap_with(tmp_path / "bin.mcap", {PROFILE_ATTACHMENT: att[PROFILE_ATTACHMENT],
                                              DBC_ATTACHMENT: ("text/plain", b"\xff\xfe\x00\x81")})
    assert_invalid(invoke(["report", path]), str(path))


@pytest.mark.parametrize("fraction", [0.25, 0.5, 0.9])
def test_report_cut_off_recording_is_refused_in_one_line(tmp_path, fraction):
    """A recording cut short (bench killed) is not judged: exit 2, one line naming the file (`bench
    recover` makes it readable, see test_recover_*)."""
    full = tmp_path / "full.mcap"
    simulate(load_profile("step", ["duration_s=0.05"]), full)
    cut = tmp_path / "cut.mcap"
    blob = full.read_bytes()
    cut.write_bytes(blob[: int(len(blob) * fraction)])
    assert_invalid(invoke(["report", cut]), str(cut), "not a readable bench recording")


@pytest.mark.parametrize("content", [b"", b"this is not an MCAP file\n" * 20, pytest.param(
    b"\x89MCAP0\r\n" + b"\x00" * 3, id="magic-then-3-bytes")])
def test_recover_non_mcap_file(tmp_path, content):
    path = tmp_path / "not.mcap"
    path.write_bytes(content)
    assert_invalid(invoke(["recover", path, "-o", tmp_path / "out.mcap"]), str(path))


def test_recover_recording_cut_at_any_offset_exits_cleanly(tmp_path):
    """A bench killed mid-write cuts its recording anywhere: `bench recover` rebuilds it (exit 0, a readable
    file) or refuses in one line (exit 2), never a traceback."""
    from bench.recording import read_recording

    full = tmp_path / "full.mcap"
    simulate(load_profile("step", ["duration_s=0.05"]), full)
    blob = full.read_bytes()
    cut, out = tmp_path / "cut.mcap", tmp_path / "cut.recovered.mcap"
    recovered = 0
    for n in range(8, len(blob), max(1, len(blob) // 100)):
        cut.write_bytes(blob[:n])
        res = invoke(["recover", cut, "-o", out])
        if res.exit_code == 0:
            read_recording(out)
            recovered += 1
        else:
            assert_invalid(res, str(cut))
    assert recovered > 0


def test_recover_missing_file(tmp_path):
    assert_invalid(invoke(["recover", tmp_path / "nope.mcap"]), "nope.mcap")


# ------------------------------------------------------------------ --json
def test_sim_json_is_valid_json_with_the_report_keys(in_tmp):
    res = invoke(["sim", "step", "--set", "duration_s=0.05", "--json"])
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    assert res.exit_code in (0, 1), res.output
    doc = json.loads(res.stdout)  # stdout holds the JSON document only
    assert {"profile", "passed", "metrics", "limits"} <= set(doc), sorted(doc)
    assert doc["profile"] == "step"
    assert isinstance(doc["passed"], bool) and res.exit_code == (0 if doc["passed"] else 1)
    assert isinstance(doc["metrics"], dict) and doc["metrics"]
    assert isinstance(doc["limits"], (list, dict))
    assert list((in_tmp / "runs").glob("step-offline-*.mcap"))  # the default output, in the cwd


# ------------------------------------------------------------------ the real process
@pytest.mark.parametrize("args", [
    ["run", "step", "--mode", "warp"],
    ["run", "step", "--channel", "ff02::1"],
    ["sim", "step", "--set", "duration_s=abc"],
    ["report", "/nonexistent/run.mcap"],
])
def test_real_process_exits_2_without_traceback(tmp_path, args):
    p = subprocess.run([sys.executable, "-m", "bench.cli", *args, "-o", str(tmp_path / "x.mcap")]
                       if args[0] != "report" else [sys.executable, "-m", "bench.cli", *args],
                       capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert p.returncode == 2, (p.returncode, p.stderr)
    assert "Traceback" not in p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), p.stderr
