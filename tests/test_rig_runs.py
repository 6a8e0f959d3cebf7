"""Realtime runs in which the rig (plant emulator) runs the setpoint sequence and records the bus.

Real processes on the host-local bus. Whatever the load, these assert on what the recording holds
and on verdict categories, never on timing figures.
"""

from __future__ import annotations

import pytest

from bench.profiles import load_profile
from bench.protocol import Codec, frames
from bench.recording import read_recording
from bench.recording.rigcapture import rig_capture_path
from bench.runner.run import RunOptions, run_on_bus
from bench.transport import resolve_bus_config

CODEC = Codec.load()


def _run(tmp_path, sequencer: str, name: str = "sine", overrides=("duration_s=1.0",)):
    prof = load_profile(name, list(overrides))
    out = tmp_path / f"{sequencer}.mcap"
    outcome = run_on_bus(prof, RunOptions(bus=resolve_bus_config(), output=out, mode="realtime", sequencer=sequencer))
    return prof, outcome, read_recording(out)


@pytest.mark.slow
def test_the_rig_records_every_tick_and_sends_the_profiles_setpoints_in_step_with_them(tmp_path):
    prof, outcome, rec = _run(tmp_path, "rig")
    assert outcome.verdict in ("PASS", "FAIL", "INVALID"), outcome.aborted
    kinds = [ev.get("kind") for _t, ev in rec.events]
    assert "rig_capture_imported" in kinds and "bench_records" not in kinds
    names = [CODEC.identify(f.arbitration_id)[0] for f in rec.frames]
    first_sp = names.index("TorqueSetpoint")
    enc = [frames.parse_encoder_feedback(CODEC, f.data).seq for f, n in zip(rec.frames[first_sp:], names[first_sp:])
           if n == "EncoderFeedback"]
    completed = outcome.aborted is None  # a run the host broke (INVALID) may end early: what it holds holds
    assert len(enc) >= (prof.n_ticks if completed else 100)
    assert all((b - a) & 0xFFFF == 1 for a, b in zip(enc, enc[1:]))  # every tick recorded, none twice
    states = [ev["state"] for _t, ev in rec.events if ev.get("kind") == "driver_state"]
    assert states[:2] == ["DISABLED", "ENABLED"]  # each change once, in order (the import and the live
    assert all(a != b for a, b in zip(states, states[1:]))  # watch of the stop do not both write it)
    assert ("FAULT", "ENABLED") not in set(zip(states, states[1:]))  # a latched fault never re-enables
    if completed:  # the rig recorded the driver's answer to the stop (the bench waited for it to)
        faults = [ev["fault"] for _t, ev in rec.events if ev.get("kind") == "driver_state" and ev["state"] == "FAULT"]
        # or, on a host that stalled the rig, a watchdog trip after the profile's end (never a fault of its own)
        assert states[-1] == "DISABLED" or (outcome.verdict == "INVALID" and faults
                                            and set(faults) <= {"ENCODER_TIMEOUT", "SETPOINT_TIMEOUT"})
        assert "rig_capture_behind" not in kinds
    # setpoint k (k >= 1) was sent by the plant just before the encoder frame of tick k*m
    m = prof.setpoint_decimation
    tick0 = enc[0]
    ahead = [frames.parse_encoder_feedback(CODEC, rec.frames[i + 1].data).seq
             for i in range(first_sp + 1, len(names) - 1)
             if names[i] == "TorqueSetpoint" and names[i + 1] == "EncoderFeedback"]
    assert len(ahead) >= (prof.n_ticks // m - 1 if completed else 10)
    assert all(((t - tick0) & 0xFFFF) % m == 0 for t in ahead)
    metrics = outcome.report.metrics
    assert metrics["setpoint_fidelity_max_nm"] <= 1e-3
    if completed:
        assert metrics["setpoints_missing"] == 0
    assert metrics["bad_frames"] == 0
    assert rec.topics.get("/can/DriverControl", 0) >= 2  # ENABLE (the bench's), DISABLE (heard by the plant)


@pytest.mark.slow
def test_the_bench_sequencer_still_runs_and_records_the_same_topics(tmp_path):
    _prof, rig_outcome, rig = _run(tmp_path, "rig", "step", ("duration_s=0.3",))
    _prof, bench_outcome, bench = _run(tmp_path, "bench", "step", ("duration_s=0.3",))
    assert {rig_outcome.verdict, bench_outcome.verdict} <= {"PASS", "FAIL", "INVALID"}
    assert set(rig.topics) == set(bench.topics)
    assert "rig_capture_imported" not in [ev.get("kind") for _t, ev in bench.events]


@pytest.mark.slow
def test_a_lockstep_run_recorded_by_the_rig_is_the_offline_run_frame_for_frame(tmp_path):
    """In lockstep the plant sends the setpoints and records (the bench stays off the bus while the loop
    runs); what it records is what the bench records when it streams itself, and the offline run's."""
    from bench.sim.offline import simulate
    from test_bus_runs import _assert_same_run

    prof = load_profile("step", ["duration_s=0.3"])
    off = tmp_path / "offline.mcap"
    simulate(prof, off)
    recs = {}
    for sequencer in ("rig", "bench"):
        out = tmp_path / f"lockstep-{sequencer}.mcap"
        outcome = run_on_bus(prof, RunOptions(bus=resolve_bus_config(), output=out, mode="lockstep",
                                              sequencer=sequencer))
        assert outcome.aborted is None and outcome.verdict == "PASS", outcome.aborted
        _assert_same_run(off, out)
        recs[sequencer] = read_recording(out)
    rig, bench = recs["rig"], recs["bench"]
    kinds = [ev.get("kind") for _t, ev in rig.events]
    assert "rig_capture_imported" in kinds  # the plant recorded it ...
    assert "bench_records" not in kinds and "rig_capture_behind" not in kinds  # ... to the end of the run
    assert "rig_capture_imported" not in [ev.get("kind") for _t, ev in bench.events]
    assert set(rig.topics) == set(bench.topics)
    # the plant lingered after its last tick and recorded the stop: the driver's answer is in the file
    states = [ev["state"] for _t, ev in rig.events if ev.get("kind") == "driver_state"]
    assert states == ["DISABLED", "ENABLED", "DISABLED"]
    assert rig.topics.get("/can/DriverControl", 0) >= 2  # ENABLE (the bench's record), DISABLE (the plant's)
    assert not rig_capture_path(tmp_path / "lockstep-rig.mcap").exists()  # copied in, then dropped
