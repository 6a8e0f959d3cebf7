"""The bench as a node of one run: what it sends and hears, records, and watches (heartbeats, children).

:class:`BenchNode` sends and records every frame it hears (or, while the rig records a realtime run,
only observes them); :class:`WireTap` records what the bench puts on the wire. Used by
:mod:`bench.runner.run` and :mod:`bench.runner.rigstream`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from bench.errors import ProtocolError, RunError
from bench.procutil import Stall
from bench.protocol import Codec, frames
from bench.recording.writer import RunWriter
from bench.runner.children import Children
from bench.runner.faultwire import ProcessFaults
from bench.transport import Bus

#: a child without a heartbeat this long while streaming is frozen (heartbeats every 20 ms; this
#: host stalls processes up to ~20 ms)
HEARTBEAT_SILENCE_S = 0.5  # at least; 2.5x the profile's longest watchdog when that is longer
#: how long the driver may take to report ENABLED after the ENABLE frame
ENABLE_WAIT_S = 1.0


def check_enabled(state: str | None, fault_code: str, enabled: bool, waited_s: float) -> bool:
    """The driver's state while the stream runs (``state`` None: not heard yet): True once it was
    ENABLED; RunError when it faulted (before or after enabling) or has not enabled within
    :data:`ENABLE_WAIT_S` of the ENABLE frame."""
    if state == "FAULT":
        if enabled:
            raise RunError(f"driver faulted during the run: {fault_code}")
        raise RunError(f"driver did not enable (state FAULT, fault {fault_code})")
    if state == "ENABLED":
        return True
    if not enabled and waited_s > ENABLE_WAIT_S:
        raise RunError(f"driver did not enable (state {state}, fault {fault_code})")
    return enabled


class BenchNode:
    """The bench node of one run: sends, records every frame it hears, watches heartbeats."""

    def __init__(self, bus: Bus, writer: RunWriter, codec: Codec, children: Children, node_id: int) -> None:
        self.bus, self.writer, self.codec, self.children = bus, writer, codec, children
        self.node_id = node_id
        self.heartbeats: dict[int, Any] = {}
        self.acks: dict[str, str] = {}
        self.grants: list[frames.SessionGrantFrame] = []
        self.session = 0  # the session granted to this bench (ParamAck frames are checked against it)
        self.last_cmd_seq: int | None = None
        self.commands = 0
        self.cpu_pct: float | None = None  # the bench's own CPU use while streaming (realtime)
        self.ticks_since_start = 0  # encoder frames heard since the first setpoint
        self.bad_frames = 0
        self._streaming = False
        self._sp_id = codec.frame_id("TorqueSetpoint", node_id)
        self._enc_id = codec.frame_id("EncoderFeedback", node_id)
        self._hb_class = codec.spec("Heartbeat").message_class
        self._ack_id = codec.frame_id("ParamAck", node_id)
        self._grant_id = codec.frame_id("SessionGrant", node_id)
        self._cmd_id = codec.frame_id("MotorCommand", node_id)
        self._echo_seq = codec.field_reader("MotorCommand", "EchoSeq")
        self._next_child_check = 0.0
        self._plant_node = codec.node_ids["PLANT"]
        self._node_state: dict[int, tuple[str, str]] = {}
        self._last_hb: dict[int, float] = {}
        self.t_first_setpoint: float | None = None  # time.time() of the first setpoint sent
        self.process_faults: ProcessFaults | None = None
        self.watch_silence = False  # set while streaming with children
        self.silence_s = HEARTBEAT_SILENCE_S
        self._next_flush = 0.0
        self.flush_period_s: float | None = None
        self.live: Any = None  # a bench.live.LiveView when the run is watched live
        self.t_profile_mono: float | None = None  # time.monotonic() of the profile's setpoint 0
        self.t_stream_end_mono: float | None = None
        self.bench_stalls: list[Stall] = []  # setpoints sent more than a setpoint period late
        self.driver_fault: tuple[float, str] | None = None  # (time.monotonic(), code) first FAULT heard
        #: (ticks run, ticks of the profile, seconds) when the rig ran the sequence and fell that far behind
        self.rig_behind: tuple[int, int, float] | None = None
        #: False while the rig records the run (bench/runner/rigstream.py): frames heard are observed only
        self.record = True
        self.record_after_ns = 0  # frames logged before this were recorded by the rig
        self.handover_wall_ns: int | None = None
        self.capture_imported = False
        self.importing = False  # the rig's control-plane frames are being imported (node-state events)
        self.tap: WireTap | None = None

    def send(self, frame: tuple[int, bytes]) -> None:
        """Record what is queued, then send and record the frame: the recording's order is the
        order in which the bench heard and acted (what was on the bus before each setpoint). The
        bus is a :class:`WireTap` (under the bench's FaultyBus, if any): it records what actually
        went on the wire."""
        self.drain()
        self.bus.send(*frame)
        if self.live is not None:  # the bench's own frames (setpoints) are part of the view too
            self.live.frame(*frame)
        if frame[0] == self._sp_id:
            if self.t_first_setpoint is None:
                self.t_first_setpoint = time.time()
            self._streaming = True

    def pump(self, timeout_s: float) -> None:
        """Receive (and record) frames for up to ``timeout_s``, stopping early after one frame."""
        fr = self.bus.recv(timeout_s)
        self._check_children()
        if fr is not None:
            self._take(fr)
        self._housekeeping()

    def _housekeeping(self) -> None:
        """Process faults that are due; the time-bounded flush of the recording."""
        if self.process_faults is not None and self.t_first_setpoint is not None:
            self.process_faults.poll(time.time() - self.t_first_setpoint)
        if self.flush_period_s is not None:
            now = time.monotonic()
            if now >= self._next_flush:
                self._next_flush = now + self.flush_period_s
                flush_recording(self.writer)

    def _check_children(self, silence: bool = False) -> None:
        now = time.monotonic()
        if now >= self._next_child_check:
            self._next_child_check = now + 0.01
            dead = self.children.dead()
            if dead is not None:
                raise RunError(dead.describe_exit())
            if silence and self.watch_silence:
                self._check_silence(now)

    def _check_silence(self, now: float) -> None:
        for node, name in ((self.node_id, "motor-driver"), (self._plant_node, "plant-emulator")):
            self.check_frozen(name, self._last_hb.get(node), now)

    def check_frozen(self, name: str, last: float | None, now: float, what: str = "heartbeat") -> None:
        """Raise RunError when child ``name``, last heard at ``last`` (monotonic), has been silent longer
        than the silence limit: its exit if it died, else that it is frozen (a ``child_frozen`` event)."""
        if last is None or last <= 0 or now - last <= self.silence_s:
            return
        child = self.children.get(name)
        if child is None:
            return
        if child.proc.poll() is not None:
            raise RunError(child.describe_exit())
        state = child.describe_state()
        self.writer.event(time.time_ns(), "child_frozen", child=name, pid=child.proc.pid,
                          silent_s=round(now - last, 4), process_state=state)
        raise RunError(f"{name} (pid {child.proc.pid}) is frozen: no {what} for {now - last:.2f} s "
                       f"(process state: {state})")

    def _take(self, fr) -> None:
        fid, data = fr.arbitration_id, fr.data
        t_ns = int(fr.timestamp_s * 1e9)
        if self.record and t_ns >= self.record_after_ns:
            self.writer.frame(t_ns, fid, data)
        if self.live is not None:
            self.live.frame(fid, data)
        self.observe(t_ns, fid, data)

    def observe(self, t_ns: int, fid: int, data: bytes) -> None:
        """What a frame tells the bench: heartbeats (node-state events), acks, grants, commands."""
        if fid == self._enc_id:
            self.ticks_since_start += self._streaming
        elif fid == self._cmd_id:
            if len(data) == 8 and self.codec.check_e2e("MotorCommand", data, self.node_id):
                self.last_cmd_seq = self._echo_seq(data)
                self.commands += 1
        elif (ids := self.codec.split_id(fid))[0] == self._hb_class:
            node = ids[1]
            if self.codec.check_e2e("Heartbeat", data, node):
                try:
                    hb = self.heartbeats[node] = frames.parse_heartbeat(self.codec, data)
                except ProtocolError:  # valid CRC, content outside the DBC: recorded, counted, not used
                    self.bad_frames += 1
                    return
                self._last_hb[node] = time.monotonic()
                key = (hb.state, hb.fault_code)
                if node == self.node_id and hb.state == "FAULT" and self.driver_fault is None:
                    self.driver_fault = (time.monotonic(), hb.fault_code)
                if self._node_state.get(node) != key and (self.record or self.importing):  # else: at import
                    self._node_state[node] = key
                    kind = ("driver_state" if node == self.node_id else
                            "plant_state" if node == self._plant_node else "node_state")
                    self.writer.event(t_ns, kind, node_id=node, state=hb.state,
                                      fault=hb.fault_code, rejected_frames=hb.rejected_frames)
        elif fid == self._ack_id:
            if not self.codec.check_e2e("ParamAck", data, self.node_id, self.session):
                self.bad_frames += 1
                return
            try:
                f = frames.parse_param_ack(self.codec, data)
            except ProtocolError:
                self.bad_frames += 1
                return
            self.acks[f.param_name or str(f.param_id)] = f.result
        elif fid == self._grant_id:
            if len(data) == 8 and self.codec.check_e2e("SessionGrant", data, self.node_id):
                self.grants.append(frames.parse_session_grant(self.codec, data))

    def drain(self, check: bool = True) -> int:
        """Record every frame already queued, without sleeping; returns how many."""
        service = getattr(self.bus, "service", None)
        if service is not None:
            service()
        frames_ = self.bus.drain()
        for fr in frames_:
            self._take(fr)
        if check:
            self._check_children(silence=True)
            self._housekeeping()
        return len(frames_)

    def wait(self, done: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not done():
            left = deadline - time.monotonic()
            if left <= 0:
                raise RunError(f"no {what} within {timeout_s:g} s")
            self.pump(min(left, 0.05))


class WireTap:
    """The bench's bus with every sent frame recorded as it goes on the wire (injected ones too)."""

    def __init__(self, bus: Bus, writer: RunWriter) -> None:
        self._bus, self._writer = bus, writer
        self.recv, self.drain, self.close = bus.recv, bus.drain, bus.close
        self.record = True  # False while the rig records (it hears what the bench sends)

    def send(self, arbitration_id: int, data: bytes) -> None:
        self._bus.send(arbitration_id, data)
        if self.record:
            self._writer.frame(time.time_ns(), arbitration_id, data)

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self._bus, name)


def flush_recording(writer: RunWriter) -> None:
    """Put everything recorded so far into the file (captured frames, the open chunk, the stream)."""
    writer.flush()
