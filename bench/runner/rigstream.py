"""Runs in which the rig runs the sequence and records, and the bench configures and collects.

The default for a realtime ``bench run`` with its own children (see :func:`rig_runs_sequence`): the
plant emulator is started with ``--capture`` and ``--sequence-tag`` (:mod:`plant_emulator.rigside`).
The bench configures the driver as always, records until it sends setpoint 0 and ENABLE, then stops
reading the bus: it wakes every :data:`POLL_S` to read the capture's header (the plant's loop instant,
the last driver heartbeat, the emulated tick), checks its children and follows the run's progress.
After the run it stops the driver (reading the bus again), stops the children and copies the capture
into the recording (:func:`import_capture`): the file has the same topics as before, the frames of the
streaming window as the plant heard and sent them.

Why (measured, ``benchmarks/bench_realtime.py``): a bench that woke for each of 1,000 setpoints per
second and received ~12,800 frames per second took its CPU time from the two busy-polling loop
processes in 0.2-0.3 ms slices, ~500 per second on each: most of the deadline misses of a run.

Not used (the bench streams as before) with ``--attach`` (no plant emulator), for profiles with faults
(injected on the bench's or the children's paths around the bench's own stream; process faults are
timed by the bench). A run watched ``--live`` is sequenced by the rig too: the live view reads the
blocks the plant closed at each of the bench's polls (:class:`LiveFeed`), not the bus. A lockstep run
is sequenced and recorded by the rig too (:func:`stream_by_rig` with ``lockstep_reply_timeout_s``): a
bench that received the two frames of every tick woke in the middle of each round trip and took CPU
from the two loop processes (measured: ~4,500 -> ~5,000 ticks/s without it, ``--lockstep`` of
``benchmarks/bench_realtime.py``).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from bench.errors import ProtocolError, RecordingError, RunError
from bench.profiles import Profile
from bench.protocol import frames
from bench.recording.rigcapture import HEADER, closed_blocks, iter_blocks, iter_control, latest_by_id, read_status
from bench.recording.writer import CAPTURE_HEAD
from bench.runner.benchstream import LOCKSTEP_TIMEOUT_S
from bench.runner.driverctl import driver_state
from bench.runner.node import ENABLE_WAIT_S, check_enabled

#: how often the bench looks at the rig while the run goes (its only wake-ups)
POLL_S = 0.01
#: the bench sleeps this long between configuring the driver and sending setpoint 0
SETTLE_S = 0.05


#: how long the bench waits for the plant to record the end of a run before stopping it
CATCH_UP_S = 0.5
#: what :func:`read_status` gives back while the plant keeps its header busy (it is running)
_BUSY: Any = object()


def rig_runs_sequence(mode: str, attach: bool, profile: Profile, sequencer: str) -> bool:
    """Whether the plant emulator sends the setpoints (see the module doc): realtime and lockstep runs
    with their own children and no faults (a realtime run watched ``--live`` too: the view reads the
    rig's capture, see :class:`LiveFeed`)."""
    if sequencer != "rig" or attach or profile.faults:
        return False
    return mode in ("lockstep", "realtime")


class LiveFeed:
    """Feeds a live view from the rig's capture while the plant records the run: at each of the bench's
    polls, the last frame of each id in the blocks the plant closed since the previous one (a block is
    512 frames, ~40 ms of a 5 kHz loop). The bench still receives nothing while the loop runs."""

    def __init__(self, live: Any, capture: Path) -> None:
        self.live, self.capture = live, capture
        self.offset = HEADER.size

    def poll(self, st: Any) -> None:
        """Take what the plant committed up to its open block (status ``st``)."""
        payloads, self.offset = closed_blocks(self.capture, self.offset, st.open_block)
        if payloads:
            latest: dict[int, bytes] = {}
            for p in payloads:
                latest_by_id(p, latest)
            self.live.latest(latest)


def rig_records(mode: str, sequences: bool) -> bool:
    """Whether the plant emulator records the run: a realtime or lockstep run it sequences. (A lockstep
    recording is the offline simulator's frame for frame whoever records it: the plant hears and sends
    every loop frame in the order the loop runs.)"""
    return sequences and mode in ("realtime", "lockstep")


def _driver_heartbeat(s: Any, status: Any) -> Any:
    if status.driver_hb_mono_s <= 0:
        return None
    try:
        return frames.parse_heartbeat(s.codec, status.driver_heartbeat)
    except ProtocolError:
        return None


def stream_by_rig(s: Any, bf: Any, profile: Profile, capture: Path, progress: Any,
                  lockstep_reply_timeout_s: float | None = None) -> None:
    """Send setpoint 0 and ENABLE, then watch the rig until it ran the whole profile.

    ``lockstep_reply_timeout_s``: a lockstep run, in the offline simulator's order: ENABLE first, its
    ENABLED heartbeat waited for (this long at most, the bench still recording), then setpoint 0. Its
    rig is not held to the wall clock: it only has to keep making progress (:data:`LOCKSTEP_TIMEOUT_S`).

    Raises :class:`RunError` as the bench's own stream does: a child died, the driver did not enable
    or faulted (with its heartbeat's fault code), a node went silent, the plant fell far behind (or,
    in lockstep, stopped advancing)."""
    lockstep = lockstep_reply_timeout_s is not None
    if lockstep:
        s.send(bf.control("ENABLE"))
        s.wait(lambda: driver_state(s) == "ENABLED", lockstep_reply_timeout_s, "ENABLED heartbeat")
        s.drain()
    s.writer.flush()
    s.record = False  # from here on the plant records what is on the bus
    if s.tap is not None:
        s.tap.record = False
    s.handover_wall_ns = time.time_ns()
    if not lockstep:
        # Let the loops run alone before the profile starts: while the bench configured the driver it took
        # every frame off the bus, and on a CPU shared with a busy-polling loop the scheduler paid it back
        # in ~4 ms slices every 8 ms (measured), which reached into the first ticks of the judged window.
        time.sleep(SETTLE_S)
    # straight onto the bus: the bench's send first takes every queued frame off the socket, here the
    # settle's (the plant has them), work that would again land on a loop's CPU at t = 0
    s.bus.send(*bf.setpoint(0))
    t0 = s.t_profile_mono = time.monotonic()
    s.t_first_setpoint = time.time()
    if not lockstep:
        s.bus.send(*bf.control("ENABLE"))
    cpu0 = time.process_time()
    n_ticks = profile.n_ticks
    give_up = t0 + 1.5 * profile.duration_s + 2.0
    progressed = (0, t0)  # lockstep: the last tick count seen, and when it changed
    enabled = lockstep
    st = None
    feed = LiveFeed(s.live, capture) if s.live is not None else None
    while True:
        time.sleep(POLL_S)
        s._check_children()
        now = time.monotonic()
        try:
            st = read_status(capture, st)
        except RecordingError as exc:
            raise RunError(str(exc)) from exc
        if st is None:
            if now - t0 > ENABLE_WAIT_S:
                raise RunError(f"the plant emulator wrote no capture ({capture})")
            continue
        if feed is not None:
            feed.poll(st)
        hb = _driver_heartbeat(s, st)
        state = hb.state if hb is not None and st.driver_hb_mono_s >= t0 else None
        if state == "FAULT" and s.driver_fault is None:
            s.driver_fault = (st.driver_hb_mono_s, hb.fault_code)
        enabled = check_enabled(state, hb.fault_code if hb else "?", enabled, now - t0)
        _check_silence(s, st, now)
        if progress is not None:
            progress(min(1.0, st.tick / n_ticks))
        if st.done:
            break
        if lockstep:
            progressed = _lockstep_progress(st.tick, progressed, now)
        elif now > give_up:  # its clock slipped that far in stalls: the rig did not keep real time (INVALID)
            s.rig_behind = (st.tick, n_ticks, now - t0)
            raise RunError(f"the plant emulator ran {st.tick} of {n_ticks} ticks in {now - t0:.1f} s")
    # the judged window ends where the plant ended the profile, not when the bench woke to see it
    s.t_stream_end_mono = st.done_mono_s if st.done_mono_s > t0 else time.monotonic()
    s.cpu_pct = 100.0 * (time.process_time() - cpu0) / (time.monotonic() - t0)
    if hb is not None:  # what the driver said last (ENABLED): the stop that follows waits for a change
        s.heartbeats[s.node_id] = hb
    s.bus.drain()  # the frames queued while the bench slept: the plant recorded them


def _lockstep_progress(tick: int, last: tuple[int, float], now: float) -> tuple[int, float]:
    """(tick, when it was first seen); RunError when a lockstep rig has not advanced for
    :data:`LOCKSTEP_TIMEOUT_S` (each tick waits for the driver's command: the driver stopped answering)."""
    if tick != last[0]:
        return tick, now
    if now - last[1] > LOCKSTEP_TIMEOUT_S:
        raise RunError(f"lockstep stalled at tick {tick}: no motor command for {LOCKSTEP_TIMEOUT_S:g} s")
    return last


def _check_silence(s: Any, st: Any, now: float) -> None:
    s.check_frozen("plant-emulator", st.loop_mono_s, now, what="loop")
    s.check_frozen("motor-driver", st.driver_hb_mono_s, now)


def plant_stopped_recording(capture: Path, s: Any) -> bool:
    """True when the plant is gone or has not run its loop for 50 ms (it no longer records)."""
    child = s.children.get("plant-emulator")
    if child is None or child.proc.poll() is not None:
        return True
    try:
        st = read_status(capture, _BUSY)
    except RecordingError:
        return True
    if st is _BUSY:  # the plant is rewriting its status: it is recording
        return False
    return st is None or time.monotonic() - st.loop_mono_s > 0.05


def wait_recorded(s: Any, capture: Path, t_mono: float, timeout_s: float = CATCH_UP_S) -> bool:
    """Before the plant is stopped: wait until it has recorded what the bus carried up to ``t_mono``
    (the bench has heard the driver's answer to the stop; the plant, the recorder, may not have taken it
    off its socket yet: a loop tick that began after ``t_mono`` has). False, with a ``rig_capture_behind``
    event in the recording, when the plant did not get there within ``timeout_s`` or is gone."""
    until = time.monotonic() + timeout_s
    st = None
    while True:
        try:
            st = read_status(capture, st)
        except RecordingError:
            st = None
        if st is not None and st.loop_mono_s > t_mono:
            return True
        child = s.children.get("plant-emulator")
        if time.monotonic() > until or child is None or child.proc.poll() is not None:
            s.writer.event(time.time_ns(), "rig_capture_behind", waited_s=timeout_s,
                           reason="the plant emulator did not record the end of the run before it was stopped")
            return False
        time.sleep(POLL_S / 5)  # polls the plant's loop instant; bounded by timeout_s


def import_capture(s: Any, capture: Path, t_run: list[int]) -> int:
    """Copy the rig's capture (frames logged from the handover on) into the run's recording: blocks to
    /can/capture as they are, control-plane frames to /can/raw and the decoded topics, heartbeats
    through the session's bookkeeping (the node-state events). Counts the traffic of the streaming
    window. Returns the frames imported."""
    writer = s.writer
    after = getattr(s, "handover_wall_ns", None)
    n_total, last_ns = 0, None
    try:
        for n, first, last, payload in iter_blocks(capture, after_ns=after):
            writer.capture_block(first, last, n, payload)
            n_total, last_ns = n_total + n, last
            if t_run[0] <= first < (t_run[1] or first + 1):
                dlc = round((len(payload) - CAPTURE_HEAD.size * n) / n)  # every loop frame has 8
                writer.traffic[dlc] = writer.traffic.get(dlc, 0) + n
    except (OSError, ValueError, RecordingError) as exc:  # what came before the bad block is kept
        writer.event(time.time_ns(), "capture_unreadable", path=str(capture), reason=str(exc), frames_kept=n_total)
    s.importing = True
    try:
        for t_ns, fid, data in iter_control(capture):
            if after is not None and t_ns < after:
                continue
            writer.control_frame(t_ns, fid, data)
            s.observe(t_ns, fid, data)
    finally:
        s.importing = False
    writer.event(time.time_ns(), "rig_capture_imported", frames=n_total, setpoints_by="plant-emulator")
    s.capture_imported = True
    s.record_after_ns = last_ns + 1 if last_ns is not None else (after or 0)
    return n_total
