"""Deadline accounting and the INVALID verdict, without real processes (a scripted bus and clock).

- the plant's realtime loop knows, tick by tick, whether the command for tick n was received
  before tick n+1 began (by its receive timestamp, so a plant descheduled for a moment does not
  turn an on-time command into a miss), and records its own stalls;
- the judge turns a realtime recording's stall and miss events into ``deadline_miss_pct`` and the
  host-stall figures, and into INVALID when they break the profile's ``realtime:`` budget; an
  offline or lockstep recording with the same events is never INVALID.
"""

from __future__ import annotations

import math
import shutil

import pytest

from bench.errors import ConfigError
from bench.procutil import StallMeter, TickRanges
from bench.profiles import DEFAULT_REALTIME_BUDGET, Limit, load_profile
from bench.protocol import AliveCounter, Codec, frames
from bench.recording import read_recording
from bench.recording.writer import RunWriter
from bench.report.judge import MISSES_EVENT, STALL_EVENT, TIMING_EVENT, judge_recording
from bench.sim.offline import simulate
from bench.transport import Frame
from plant_emulator.core import PlantConfig, PlantCore
from plant_emulator.process import run_realtime

CODEC = Codec.load()
DT = 1.0 / 5000.0


def _frame(ts: float, fid: int, data: bytes) -> Frame:
    """A received frame stamped ``ts`` on the loop's (monotonic) clock, as the transport stamps them."""
    return Frame(ts, fid, data, ts)


class Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


class ScriptedBus:
    """The driver side of the loop, scripted: answers encoder frame n after ``latency_s(n)`` (None:
    never); ``pause_after(n)``: the plant is descheduled this long right after sending encoder n."""

    def __init__(self, clock: Clock, latency_s, pause_after, ts_offset_s: float = 0.0) -> None:
        self.clock, self.latency_s, self.pause_after = clock, latency_s, pause_after
        self.ts_offset_s = ts_offset_s  # receive timestamps on another clock
        self.queue: list[Frame] = []
        self.counter = AliveCounter()
        self.enc_id = CODEC.frame_id("EncoderFeedback", 1)
        self.cmd_id = CODEC.frame_id("MotorCommand", 1)
        self.pending_pause = 0.0
        fid, data = frames.torque_setpoint(CODEC, 0.0, 0.0, 0.0, AliveCounter().next(), node_id=1)
        self.queue.append(_frame(clock.t + ts_offset_s, fid, data))  # the run's first setpoint, before tick 0

    def send(self, fid: int, data: bytes) -> None:
        if fid != self.enc_id:
            return
        seq = frames.parse_encoder_feedback(CODEC, data).seq
        lat = self.latency_s(seq)
        if lat is not None:
            cid, cdata = frames.motor_command(CODEC, 0.0, seq, self.counter.next(), node_id=1)
            self.queue.append(_frame(self.clock.t + lat + self.ts_offset_s, cid, cdata))
            self.queue.sort(key=lambda f: f.timestamp_s)
        self.pending_pause = self.pause_after(seq)

    def recv(self, timeout_s: float):
        if self.pending_pause:
            self.clock.t += self.pending_pause
            self.pending_pause = 0.0
        if self.queue and self.queue[0].timestamp_s - self.ts_offset_s <= self.clock.t + timeout_s:
            fr = self.queue.pop(0)
            self.clock.t = max(self.clock.t, fr.timestamp_s - self.ts_offset_s)
            return fr
        self.clock.t += max(timeout_s, 1e-6)  # a real clock always moves on
        return None


def _plant() -> PlantCore:
    return PlantCore(CODEC, PlantConfig.from_profile(load_profile("sine", ["duration_s=0.05"])))


def _run(latency_s, pause_after=lambda n: 0.0, ticks: int = 80, ts_offset_s: float = 0.0):
    clock = Clock()
    bus = ScriptedBus(clock, latency_s, pause_after, ts_offset_s)
    return run_realtime(bus, _plant(), lambda: False, clock=clock, max_ticks=ticks)


def test_plant_counts_each_tick_whose_command_came_after_the_next_tick_began():
    # 10: answered early in tick 11 (late, still applied); 20: answered in tick 22 (stale: refused);
    # 21, 22: never answered
    late = {10: 1.1 * DT, 20: 2.1 * DT, 21: None, 22: None}
    stats = _run(lambda n: late.get(n, 0.25 * DT))
    assert stats.first_measured_tick == 0
    assert stats.missed_ticks.ranges == [[10, 1], [20, 3]]
    assert stats.stale_commands == 1
    assert stats.bad_frames == 0 and stats.stalls == []


def test_a_command_counts_by_when_it_was_received_not_when_the_plant_read_it():
    # After sending encoder 30 and 40 the plant is descheduled for 1.3 periods, so it reads both
    # answers after the next tick should have begun. Tick 30's answer was received at 0.25 periods:
    # on time. Tick 40's was received at 1.2 periods, after tick 41 began: a miss, even though the
    # plant read it before it got round to starting tick 41.
    stats = _run(lambda n: 1.2 * DT if n == 40 else 0.25 * DT,
                 pause_after=lambda n: 1.3 * DT if n in (30, 40) else 0.0)
    assert stats.missed_ticks.ranges == [[40, 1]]
    assert stats.overruns == 0


def test_timestamps_on_another_clock_fall_back_to_the_read_time():
    # e.g. a transport stamping frames with a clock the plant does not use: still counted, by read time
    # (tick 40's answer came after tick 41 began; the plant, descheduled, read it before starting 41)
    stats = _run(lambda n: 1.2 * DT if n == 40 else 0.25 * DT, pause_after=lambda n: 1.3 * DT if n == 40 else 0.0,
                 ts_offset_s=-1e6)
    assert stats.missed_ticks.ranges == [[40, 1]]


def test_plant_stall_is_recorded_with_its_length():
    stats = _run(lambda n: 0.25 * DT, pause_after=lambda n: 5 * DT if n == 40 else 0.0)
    assert [s.process for s in stats.stalls] == ["plant-emulator"]
    assert stats.stalls[0].duration_s == pytest.approx(5 * DT, rel=0.2)
    assert stats.overruns == 1  # the emulation clock slipped instead of running on with a stale command


def test_stall_meter_counts_work_and_lateness_not_intended_idle_time():
    clock = Clock()
    m = StallMeter(DT, "x", clock)
    m.before_wait(0.0)
    m.after_wait(None)  # the first iteration only sets the reference
    # (timeout, time the iteration took, frame received this long after the wait began or None)
    script = [(0.0, 0.1 * DT, None),      # a busy-polling iteration: no stall
              (3 * DT, 3.5 * DT, None),   # slept 3 periods by choice, woke 0.5 late: no stall
              (0.0, 3 * DT, None),        # a busy-polling iteration descheduled for 3 periods: stall
              (5 * DT, 3 * DT, 1 * DT)]   # a frame came after 1 period, the loop woke 2 later: stall
    for timeout, took, frame_after in script:
        m.before_wait(timeout)
        t_before = clock.t
        clock.t += took
        m.after_wait(None if frame_after is None else t_before + frame_after)
    assert m.count == 2
    assert [s.duration_s for s in m.stalls] == [pytest.approx(3 * DT), pytest.approx(2 * DT)]


def test_tick_ranges():
    r = TickRanges()
    for t in (3, 4, 5, 9, 10, 20):
        r.add(t)
    assert r.ranges == [[3, 3], [9, 2], [20, 1]]


# ------------------------------------------------------------------ the verdict, from the recording alone
@pytest.fixture(scope="module")
def offline_step(tmp_path_factory):
    path = tmp_path_factory.mktemp("rt") / "step.mcap"
    simulate(load_profile("step"), path)
    return path


def _as_realtime(src, dst, mode: str, stalls=(), missed=(), stream_s: float = 0.3):
    """A copy of an offline recording as if it were a ``mode`` run with these stalls and misses."""
    rec = read_recording(src)
    meta = dict(rec.metadata)
    meta["run"] = {**rec.run, "mode": mode}
    atts = {k: ("text/plain", v) for k, v in rec.attachments.items()}
    with RunWriter(dst, codec=CODEC, metadata=meta, attachments=atts) as w:
        for f in rec.frames:
            w.frame(f.log_time_ns, f.arbitration_id, f.data)
        first_tick = next(iter(_enc_ticks(rec)), 0)
        for process, t_run_s, dur in stalls:
            w.event(0, STALL_EVENT, process=process, t_run_s=t_run_s, duration_s=dur)
        w.event(0, MISSES_EVENT, ranges=[[first_tick + a, c] for a, c in missed])
        w.event(0, TIMING_EVENT, stream_s=stream_s)
    return dst


def _enc_ticks(rec):
    """Tick numbers of the recorded encoder frames after the first setpoint (offline: 0, 1, ...)."""
    seen = False
    for f in rec.frames:
        name = CODEC.identify(f.arbitration_id)[0]
        seen |= name == "TorqueSetpoint"
        if seen and name == "EncoderFeedback":
            yield frames.parse_encoder_feedback(CODEC, f.data).seq


def test_realtime_recording_within_budget_keeps_its_verdict(offline_step, tmp_path):
    path = _as_realtime(offline_step, tmp_path / "ok.mcap", "realtime",
                        stalls=[("motor-driver", 0.1, 0.0005)], missed=[(5, 10)])
    rep = judge_recording(path)
    m = rep.metrics
    assert m["deadline_miss_pct"] == pytest.approx(100 * 10 / 1500)
    assert (m["host_stalls"], m["longest_host_stall_s"]) == (1, 0.0005)
    assert m["stalls"] == [{"process": "motor-driver", "t_run_s": 0.1, "duration_s": 0.0005}]
    assert rep.verdict == "PASS" and rep.as_dict()["verdict"] == "PASS"


@pytest.mark.parametrize("stalls, missed, words", [
    ([("motor-driver", 0.1, 0.0005), ("plant-emulator", 0.2, 0.0042)], [], ["plant-emulator", "4.2 ms", "t = 0.200 s"]),
    ([], [(0, 200)], ["deadline_miss_pct 13.33"]),
])
def test_realtime_recording_over_budget_is_invalid(offline_step, tmp_path, stalls, missed, words):
    path = _as_realtime(offline_step, tmp_path / "bad.mcap", "realtime", stalls=stalls, missed=missed)
    rep = judge_recording(path)
    assert rep.passed  # the limits hold ...
    assert rep.verdict == "INVALID"  # ... but say nothing: the rig did not keep real time
    d = rep.as_dict()
    assert d["verdict"] == "INVALID" and "\n" not in d["invalid_reason"]
    for w in words:
        assert w in d["invalid_reason"], d["invalid_reason"]


def test_stalls_outside_the_judged_window_do_not_count(offline_step, tmp_path):
    path = _as_realtime(offline_step, tmp_path / "out.mcap", "realtime",
                        stalls=[("plant-emulator", -1.0, 0.010), ("motor-driver", 0.5, 0.010)])
    rep = judge_recording(path)
    assert rep.metrics["host_stalls"] == 0 and rep.verdict == "PASS"


@pytest.mark.parametrize("mode", ["offline", "lockstep"])
def test_offline_and_lockstep_are_never_invalid(offline_step, tmp_path, mode):
    path = _as_realtime(offline_step, tmp_path / "x.mcap", mode,
                        stalls=[("plant-emulator", 0.2, 0.05)], missed=[(0, 1000)])
    rep = judge_recording(path)
    assert rep.verdict == "PASS" and "deadline_miss_pct" not in rep.metrics


def test_realtime_budget_section(tmp_path):
    src = shutil.copy(load_profile("step").source, tmp_path / "p.yaml")
    text = open(src).read() + "realtime:\n  deadline_miss_pct: '<= 1'\n  host_stalls: '<= 3'\n"
    (tmp_path / "p.yaml").write_text(text)
    p = load_profile(str(tmp_path / "p.yaml"))
    by = {lim.metric: lim for lim in p.realtime_budget}
    assert by["deadline_miss_pct"] == Limit("deadline_miss_pct", "<=", 1.0)
    assert by["host_stalls"] == Limit("host_stalls", "<=", 3.0)
    assert by["longest_host_stall_s"] in DEFAULT_REALTIME_BUDGET  # defaults stay for the others
    assert load_profile("step").realtime_budget == DEFAULT_REALTIME_BUDGET
    for bad in ("realtime:\n  rms_error_nm: '<= 1'\n", "realtime_limits:\n  rms_error_nm: '<= 1'\n"):
        (tmp_path / "q.yaml").write_text(open(src).read() + bad)
        with pytest.raises(ConfigError):
            load_profile(str(tmp_path / "q.yaml"))
    assert not math.isnan(DEFAULT_REALTIME_BUDGET[0].value)


@pytest.mark.parametrize("process, code, explained", [
    ("plant-emulator", "ENCODER_TIMEOUT", True), ("motor-driver", "ENCODER_TIMEOUT", True),
    ("bench", "ENCODER_TIMEOUT", False),  # the bench does not send encoder frames
    ("bench", "SETPOINT_TIMEOUT", True), ("plant-emulator", "SETPOINT_TIMEOUT", False),
])
def test_a_watchdog_trip_is_put_down_to_a_stall_only_of_a_process_that_feeds_it(process, code, explained):
    from types import SimpleNamespace

    from bench.procutil import Stall
    from bench.runner.rigtime import RigTime, stall_behind_abort

    prof = load_profile("step")  # encoder watchdog 20 ms, setpoint 50 ms
    timeout = prof.timeouts.encoder_s if code == "ENCODER_TIMEOUT" else prof.timeouts.setpoint_s
    session = SimpleNamespace(driver_fault=(100.0, code))
    rig = RigTime(stalls=[Stall(process, 100.0 - 1.2 * timeout, 1.1 * timeout)], t_profile_mono=99.0)
    reason = stall_behind_abort(f"driver faulted during the run: {code}", session, rig, prof)
    assert (reason is not None) == explained
    if explained:
        assert process in reason and code in reason and "not a driver fault" in reason
    short = RigTime(stalls=[Stall(process, 100.0 - 0.5 * timeout, 0.2 * timeout)], t_profile_mono=99.0)
    assert stall_behind_abort(f"driver faulted during the run: {code}", session, short, prof) is None


def _abort_reason(code: str, stalls, *, rig_sequenced: bool = False):
    from types import SimpleNamespace

    from bench.runner.rigtime import RigTime, stall_behind_abort

    prof = load_profile("step")  # encoder watchdog 20 ms, setpoint 50 ms
    session = SimpleNamespace(driver_fault=(100.0, code), capture_imported=rig_sequenced)
    return stall_behind_abort(f"driver faulted during the run: {code}", session,
                              RigTime(stalls=list(stalls), t_profile_mono=99.0), prof)


@pytest.mark.parametrize("process, explained", [("plant-emulator", True), ("bench", False)])
def test_when_the_rig_sends_the_setpoints_its_stall_explains_a_setpoint_timeout(process, explained):
    from bench.procutil import Stall

    reason = _abort_reason("SETPOINT_TIMEOUT", [Stall(process, 100.0 - 0.07, 0.06)], rig_sequenced=True)
    assert (reason is not None) == explained


def test_back_to_back_stalls_of_the_plant_and_the_driver_explain_an_encoder_timeout_together():
    from bench.procutil import Stall

    # 7 ms of the plant, then 6 ms of the driver: 13 of the watchdog's 20 ms; neither alone is half of it
    pair = [Stall("plant-emulator", 99.95, 0.007), Stall("motor-driver", 99.958, 0.006)]
    reason = _abort_reason("ENCODER_TIMEOUT", pair)
    assert reason is not None and "plant-emulator" in reason and "motor-driver" in reason and "13.0 ms" in reason
    for one in pair:
        assert _abort_reason("ENCODER_TIMEOUT", [one]) is None
    # the same two stalls 60 ms apart never starved the driver for one timeout
    apart = [Stall("plant-emulator", 99.90, 0.007), Stall("motor-driver", 99.96, 0.006)]
    assert _abort_reason("ENCODER_TIMEOUT", apart) is None


def test_overlapping_stalls_are_counted_once():
    from bench.procutil import Stall
    from bench.runner.rigtime import densest_span

    # both processes descheduled together (the whole VM): 8 ms, not 16
    both = [Stall("plant-emulator", 99.95, 0.008), Stall("motor-driver", 99.95, 0.008)]
    assert densest_span(both, 0.02, 99.8, 100.0)[1] == pytest.approx(0.008)
    assert _abort_reason("ENCODER_TIMEOUT", both) is None


def test_a_rig_that_fell_behind_real_time_makes_the_run_invalid_naming_its_worst_stall():
    from types import SimpleNamespace

    from bench.procutil import Stall
    from bench.runner.rigtime import RigTime, stall_behind_abort

    prof = load_profile("hold_push")  # 4 s, 5 kHz
    rig = RigTime(stalls=[Stall("plant-emulator", 101.0, 0.004), Stall("plant-emulator", 102.0, 0.031),
                          Stall("motor-driver", 103.0, 0.05)], t_profile_mono=100.0)
    behind = SimpleNamespace(driver_fault=None, rig_behind=(18722, 20000, 8.0))
    reason = stall_behind_abort("the plant emulator ran 18722 of 20000 ticks in 8.0 s", behind, rig, prof)
    assert reason is not None and "fell behind real time" in reason and "2 plant stalls" in reason
    assert "31.0 ms" in reason and "t = 2.000 s" in reason  # the plant's worst, not the driver's
    on_time = SimpleNamespace(driver_fault=None, rig_behind=None)  # another abort: not the rig's doing
    assert stall_behind_abort("motor-driver exited with code 1", on_time, rig, prof) is None
