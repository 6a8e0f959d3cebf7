"""The rig runs the setpoint sequence and records the bus (plant_emulator/rigside.py, bench/recording/rigcapture.py).

A scripted driver and clock (the harness of tests/test_realtime_accounting.py) drive the real plant
loop with a real capture file: the plant sends setpoint k just before the encoder frame of emulated
tick k*m, byte for byte the frame the bench would have sent in the granted session; a plant stall
(its clock slips) does not move the sequence against the physics; the capture holds every frame the
plant heard or sent, in order, and reads back as the recording's blocks and control-plane frames.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from bench.profiles import load_profile
from bench.protocol import Codec, frames
from bench.recording.rigcapture import RigCaptureWriter, iter_blocks, iter_control, read_status
from bench.recording.writer import unpack_capture
from bench.session import BenchFrames
from plant_emulator.core import PlantConfig, PlantCore
from plant_emulator.process import run_realtime
from plant_emulator.rigside import CaptureTap, SetpointSequencer, loop_frame_ids
from tests.test_realtime_accounting import DT, Clock, ScriptedBus

CODEC = Codec.load()
SESSION = 0x5E07
TAG = 0x1234
PROFILE = load_profile("sine", ["duration_s=0.02"])  # 100 ticks, a setpoint every 5


def _bench_frames() -> BenchFrames:
    bf = BenchFrames(CODEC, PROFILE, 1, request_tag=TAG)
    bf.start_session(SESSION)
    return bf


class _Driver(ScriptedBus):
    """The scripted driver, plus the session handshake the real bench and driver do before setpoint 0."""

    def __init__(self, clock: Clock, pause_after=lambda n: 0.0, grant_tag: int = TAG) -> None:
        super().__init__(clock, lambda n: 0.25 * DT, pause_after)
        self.queue.clear()
        t = clock.t
        gid, gdata = frames.session_grant(CODEC, SESSION, grant_tag, 0, node_id=1)
        sid, sdata = _bench_frames().setpoint(0)  # the bench's own setpoint 0, in the session
        self.queue += [_rx(t, gid, gdata), _rx(t, sid, sdata)]
        self.sent: list[tuple[float, int, bytes]] = []

    def send(self, fid: int, data: bytes) -> None:
        self.sent.append((self.clock.t, fid, bytes(data)))
        super().send(fid, data)


def _rx(t: float, fid: int, data: bytes):
    from bench.transport import Frame

    return Frame(t, fid, data, t)


def _run(tmp_path: Path, pause_after=lambda n: 0.0, ticks: int = 100, grant_tag: int = TAG):
    clock = Clock()
    bus = _Driver(clock, pause_after, grant_tag)
    cap = RigCaptureWriter(tmp_path / "rig.capture", loop_ids=loop_frame_ids(CODEC, 1), size_hint=1 << 16)
    seq = SetpointSequencer(CODEC, PROFILE, 1, TAG)
    plant = PlantCore(CODEC, PlantConfig.from_profile(PROFILE))
    stats = run_realtime(CaptureTap(bus, cap, clock=clock), plant, lambda: False, clock=clock, max_ticks=ticks,
                         capture=cap, sequencer=seq)
    cap.close()
    return bus, stats, tmp_path / "rig.capture"


def _ordered(bus: _Driver) -> list[tuple[str, bytes]]:
    """What the plant sent, in order, as (message name, payload)."""
    return [(CODEC.identify(fid)[0], data) for _t, fid, data in bus.sent]


def test_setpoint_k_goes_out_just_before_the_encoder_frame_of_tick_k_times_m(tmp_path):
    bus, stats, _ = _run(tmp_path)
    m = PROFILE.setpoint_decimation
    sent = _ordered(bus)
    expected = _bench_frames()
    expected.setpoint(0)
    n_setpoints = 0
    for i, (name, data) in enumerate(sent):
        if name != "TorqueSetpoint":
            continue
        n_setpoints += 1
        nxt = next(d for nm, d in sent[i + 1:] if nm == "EncoderFeedback")
        tick = frames.parse_encoder_feedback(CODEC, nxt).seq - stats.first_measured_tick
        k = tick // m
        assert tick % m == 0 and k >= 1
        assert data == expected.setpoint(k)[1]  # the bench's frame, byte for byte (value, count, session CRC)
    assert n_setpoints == (100 - stats.first_measured_tick - 1) // m


def test_a_grant_for_another_bench_request_starts_no_sequence(tmp_path):
    bus, _stats, _ = _run(tmp_path, grant_tag=TAG + 1)
    assert "TorqueSetpoint" not in {name for name, _ in _ordered(bus)}


def test_a_plant_stall_moves_the_sequence_with_the_emulated_clock(tmp_path):
    # descheduled for 7.3 periods after encoder 32: the clock slips; setpoint 7 still precedes tick 35's frame
    bus, stats, _ = _run(tmp_path, pause_after=lambda n: 7.3 * DT if n == 32 else 0.0)
    assert stats.overruns == 1
    sent = _ordered(bus)
    names = [n for n, _ in sent]
    ticks = [frames.parse_encoder_feedback(CODEC, d).seq - stats.first_measured_tick
             for n, d in sent if n == "EncoderFeedback"]
    assert ticks == list(range(ticks[0], ticks[0] + len(ticks)))  # no tick skipped: the physics did not jump
    sp_before = [frames.parse_encoder_feedback(CODEC, sent[i + 1][1]).seq - stats.first_measured_tick
                 for i, n in enumerate(names[:-1]) if n == "TorqueSetpoint" and names[i + 1] == "EncoderFeedback"]
    assert 35 in sp_before and all(t % PROFILE.setpoint_decimation == 0 for t in sp_before)


def test_the_capture_holds_every_frame_heard_and_sent_in_order(tmp_path):
    bus, stats, path = _run(tmp_path, ticks=110)
    blocks = list(iter_blocks(path))
    captured = [f for _n, _a, _b, payload in blocks for f in unpack_capture(payload)]
    assert sum(n for n, *_ in blocks) == len(captured)
    sent = [(fid, data) for _t, fid, data in bus.sent]
    got_sent = [(f.arbitration_id, f.data) for f in captured
                if CODEC.identify(f.arbitration_id)[0] in ("EncoderFeedback", "PlantTruth", "Heartbeat",
                                                           "TorqueSetpoint")
                and (f.arbitration_id, f.data) in set(sent)]
    assert got_sent == sent  # every frame the plant sent, in the order it sent them
    cmds = [f for f in captured if CODEC.identify(f.arbitration_id)[0] == "MotorCommand"]
    answered = sum(1 for _t, fid, _d in bus.sent if fid == bus.enc_id)  # the script answers every encoder frame
    unread = sum(1 for f in bus.queue if f.arbitration_id == bus.cmd_id)
    assert len(cmds) == answered - unread > 100  # every command the plant read, once
    times = [f.log_time_ns for f in captured]
    assert times == sorted(times)
    control = list(iter_control(path))  # the control plane: the grant and the plant's heartbeats
    names = {CODEC.identify(fid)[0] for _t, fid, _d in control}
    assert names == {"SessionGrant", "Heartbeat"}
    st = read_status(path)
    assert st.started and st.done and st.tick >= PROFILE.n_ticks


def test_the_capture_survives_a_killed_writer_up_to_the_last_commit(tmp_path):
    """What the plant committed is in the file even if it never closes it (SIGKILL): the map is shared."""
    path = tmp_path / "k.capture"
    cap = RigCaptureWriter(path, loop_ids=frozenset(), size_hint=1 << 16)
    for i in range(1500):  # three blocks, the file grown on the way
        cap.add(1.0 + i * 1e-4, 0x100 + (i % 3), bytes([i % 256]) * 8)
        if i % 5 == 4:
            cap.commit()
    # not closed: read as another process would
    got = [f for _n, _a, _b, p in iter_blocks(path) for f in unpack_capture(p)]
    assert len(got) == 1500 and got[-1].data == bytes([1499 % 256]) * 8
    cap.add(2.0, 0x101, b"\x01" * 8)  # added, not committed: not (yet) in the file
    assert sum(n for n, *_ in iter_blocks(path)) == 1500
    cap.close()
    assert sum(n for n, *_ in iter_blocks(path)) == 1501


def test_frames_before_the_handover_are_left_out(tmp_path):
    path = tmp_path / "h.capture"
    cap = RigCaptureWriter(path, loop_ids=frozenset(), size_hint=1 << 16)
    for i in range(600):
        cap.add(10.0 + i * 1e-3, 0x100, i.to_bytes(2, "little") * 4)
    cap.close()
    allf = [f for _n, _a, _b, p in iter_blocks(path) for f in unpack_capture(p)]
    cut = allf[550].log_time_ns
    kept = [f for _n, _a, _b, p in iter_blocks(path, after_ns=cut) for f in unpack_capture(p)]
    assert kept == allf[550:]


@pytest.mark.parametrize("bad", [b"", b"NOTACAPTURE" + b"\0" * 80])
def test_a_file_that_is_not_a_capture_is_refused_by_name(tmp_path, bad):
    from bench.errors import RecordingError

    p = tmp_path / "x.capture"
    p.write_bytes(bad)
    with pytest.raises(RecordingError, match="x.capture"):
        list(iter_blocks(p))


def _commit_forever(path: str, ready, stop) -> None:
    """A plant's capture: frames added and the header rewritten every 20 us (a plant ticks every
    200 us), the file growing."""
    import time

    cap = RigCaptureWriter(Path(path), loop_ids=frozenset({0x100}), size_hint=1 << 16)
    ready.set()
    tick = 0
    while not stop.is_set():
        t_next = time.perf_counter() + 20e-6
        while time.perf_counter() < t_next:  # paced like a loop, not parked
            pass
        for _ in range(6):
            cap.add(1.0, 0x100, b"\x55" * 8)
        tick += 1
        cap.tick, cap.loop_ns, cap.done_ns, cap.driver_hb = tick, 1000 * tick, 1000 * tick, tick.to_bytes(8, "little")
        cap.commit()
    cap.close()


def test_the_bench_never_reads_a_header_the_plant_is_rewriting(tmp_path):
    """The bench polls the header while the plant commits every tick: each read is one commit's
    fields (a read that saw a zeroed or half-written header once ended a run as "wrote no capture")."""
    import multiprocessing as mp

    path = tmp_path / "live.capture"
    ctx = mp.get_context("spawn")
    ready, stop = ctx.Event(), ctx.Event()
    writer = ctx.Process(target=_commit_forever, args=(str(path), ready, stop))
    writer.start()
    try:
        assert ready.wait(60)
        torn, last_end, reads, st = [], 0, 0, None
        while reads < 100_000 or last_end < (1 << 20):  # and past a few growths of the file
            # a header the plant is in the middle of rewriting gives the last one read
            st = read_status(path, st)
            reads += 1
            if (st is None or round(st.loop_mono_s * 1e9) != 1000 * st.tick or round(st.done_mono_s * 1e9) != 1000 * st.tick
                    or st.driver_heartbeat != st.tick.to_bytes(8, "little") or st.end < last_end):
                torn.append(st)
            else:
                last_end = st.end
    finally:
        stop.set()
        writer.join(30)
    assert not torn, f"{len(torn)} of {reads} reads torn, e.g. {torn[:2]}"


def test_a_live_view_reads_the_blocks_the_plant_closed_and_the_last_frame_of_each_id(tmp_path):
    """While the plant writes, the bench's live feed takes each closed block once, never the open one."""
    from bench.recording.rigcapture import BLOCK_FRAMES, HEADER, closed_blocks, latest_by_id

    path = tmp_path / "feed.capture"
    cap = RigCaptureWriter(path, loop_ids=frozenset({0x100, 0x101}), size_hint=1 << 16)
    sent = []
    offset, seen = HEADER.size, []
    for i in range(3 * BLOCK_FRAMES + 100):  # three closed blocks, the fourth open
        fid = 0x100 + (i % 2)
        data = i.to_bytes(4, "little") * 2
        cap.add(1.0 + i * 1e-4, fid, data)
        sent.append((fid, data))
        if i % 7 == 6:
            cap.commit()
            payloads, offset = closed_blocks(path, offset, read_status(path).open_block)
            seen += [(f.arbitration_id, f.data) for p in payloads for f in unpack_capture(p)]
    assert seen == sent[:3 * BLOCK_FRAMES]  # each closed block once, in order; nothing of the open one
    cap.close()
    payloads, _ = closed_blocks(path, HEADER.size, read_status(path).open_block)
    last = latest_by_id(payloads[-1])
    assert last == {0x100: sent[3 * BLOCK_FRAMES - 2][1], 0x101: sent[3 * BLOCK_FRAMES - 1][1]}
