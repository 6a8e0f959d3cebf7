"""Two `bench run` on one host at the same time do not interfere (issue 4, section 2).

Each `bench run` resolves its own host-local bus (a fresh ff11:: group and port). Two lockstep runs of
different profiles, started together as separate `python -m bench.cli run` processes, must both
complete, and each must equal its own offline simulation frame for frame: a single foreign frame
heard by either run's plant, driver or bench would change its loop frames or its recording.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

from bench.profiles import load_profile
from bench.protocol import Codec
from bench.recording import read_recording
from bench.sim.offline import simulate
from test_bus_runs import _assert_same_run, loop_frames

ENC_ID = Codec.load().frame_id("EncoderFeedback", 1)
RUNS = {"A": ("step", "1.0"), "B": ("weighted_sine", "1.0")}  # long enough that the loops overlap


@pytest.mark.slow
def test_two_lockstep_runs_at_once_do_not_hear_each_other(tmp_path):
    procs = {}
    for tag, (name, duration) in RUNS.items():
        out = tmp_path / f"{tag}.mcap"
        procs[tag] = (out, subprocess.Popen(
            [sys.executable, "-m", "bench.cli", "run", name, "--set", f"duration_s={duration}",
             "--mode", "lockstep", "-o", str(out)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path))
    results = {}
    try:
        for tag, (out, p) in procs.items():
            stdout, stderr = p.communicate(timeout=300)
            results[tag] = (p.returncode, stdout, stderr)
    finally:
        for _out, p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
    for tag, (rc, stdout, stderr) in results.items():
        assert rc in (0, 1), f"run {tag} exited {rc}: {stderr[-2000:]}"
        assert "Traceback" not in stderr, stderr
    # two different buses, and neither recording holds a frame of the other run
    transports = {tag: read_recording(out).run["transport"] for tag, (out, _p) in procs.items()}
    assert transports["A"] != transports["B"], transports
    assert all(t.startswith("udp_multicast:ff11:") for t in transports.values()), transports
    for tag, (name, duration) in RUNS.items():
        off = tmp_path / f"{tag}.offline.mcap"
        simulate(load_profile(name, [f"duration_s={duration}"]), off)
        _assert_same_run(off, procs[tag][0])
    # the runs really ran at the same time: their recorded loops overlap on the wall clock
    spans = {}
    for tag, (out, _p) in procs.items():
        ts = [f.log_time_ns for f in read_recording(out).frames if f.arbitration_id == ENC_ID]
        spans[tag] = (min(ts), max(ts))
    assert spans["A"][0] < spans["B"][1] and spans["B"][0] < spans["A"][1], spans
    # the comparison can tell the two runs apart (different profiles, different loop frames)
    a, b = loop_frames(procs["A"][0]), loop_frames(procs["B"][0])
    assert a["TorqueSetpoint"] != b["TorqueSetpoint"]
