"""What the rig does for a realtime run beside the physics: record the bus, run the setpoint sequence.

A HIL target runs the test sequence and the logging on its real-time side; the host only configures
and collects. With ``--capture`` the plant emulator records every frame it hears or sends
(:class:`CaptureTap`, under any fault injector: what was on the wire); with ``--sequence-tag`` it
also sends the profile's setpoints 1, 2, ... itself, on its emulated clock (:class:`SetpointSequencer`):
the bench sends setpoint 0 and ENABLE, then sleeps until the run is over. Setpoints timed by the
emulated clock stay aligned with the physics when the host deschedules the plant (its clock slips,
the sequence with it); the bench's wake-ups, once 1,000 per second, no longer take CPU from the loops.
"""

from __future__ import annotations

import math
import time
from typing import Any

from bench.profiles import Profile
from bench.protocol import Codec, frames
from bench.recording.rigcapture import RigCaptureWriter
from bench.recording.writer import CAPTURE_ONLY_MESSAGES
from bench.session import BenchFrames


def loop_frame_ids(codec: Codec, driver_node_id: int) -> frozenset[int]:
    """The ids of the loop's messages (kept in blocks only, not also as control-plane records)."""
    return frozenset(codec.frame_id(name, driver_node_id) for name in CAPTURE_ONLY_MESSAGES)


class CaptureTap:
    """A bus that records every frame received or sent on the wrapped bus into a rig capture."""

    def __init__(self, bus: Any, capture: RigCaptureWriter, clock=time.monotonic) -> None:
        self._bus, self.capture, self._clock = bus, capture, clock

    def send(self, arbitration_id: int, data: bytes) -> None:
        """Send, and record the frame at the instant it went out."""
        self._bus.send(arbitration_id, data)
        self.capture.add(self._clock(), arbitration_id, data)

    def recv(self, timeout_s: float | None) -> Any:
        """Receive, and record the frame at its receive instant."""
        fr = self._bus.recv(timeout_s)
        if fr is not None:
            self._add(fr)
        return fr

    def drain(self) -> list[Any]:
        """Every frame already queued, each recorded at its receive instant."""
        out = self._bus.drain()
        for fr in out:
            self._add(fr)
        return out

    def _add(self, fr: Any) -> None:
        t = fr.received_mono_s
        now = self._clock()
        if not now - 1.0 < t <= now:  # a stamp not on this clock (as the loop also checks): the read time
            t = now
        self.capture.add(t, fr.arbitration_id, fr.data)

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self._bus, name)


class SetpointSequencer:
    """Sends setpoint k of the profile at emulated tick k * m (k >= 1; the bench sends setpoint 0),
    in the session the driver granted to the bench whose OPEN_SESSION carried ``request_tag``; after
    the last one it holds the last value (fresh frames) until stopped, as the bench used to."""

    def __init__(self, codec: Codec, profile: Profile, driver_node_id: int, request_tag: int) -> None:
        self.codec = codec
        self.frames = BenchFrames(codec, profile, driver_node_id, request_tag=request_tag)
        self.m = profile.setpoint_decimation
        self.n_ticks = profile.n_ticks
        self.n_setpoints = int(math.ceil(profile.n_ticks / self.m))
        self._grant_id = codec.frame_id("SessionGrant", driver_node_id)
        self._node = driver_node_id

    def on_frame(self, arbitration_id: int, data: bytes) -> None:
        """Follow the bench's session (its SessionGrant): ``frames.session``, 0 until it is granted."""
        if arbitration_id != self._grant_id or not self.codec.check_e2e("SessionGrant", data, self._node):
            return
        grant = frames.parse_session_grant(self.codec, data)
        if self.frames.grant_matches(grant):
            self.frames.start_session(grant.session)

    def started(self) -> None:
        """The bench's setpoint 0 was seen: the next setpoint the sequencer sends is number 1."""
        self.frames.setpoint(0)  # the bench sent it with frame count 0; keep the count in step

    def due(self, rel_tick: int) -> tuple[int, bytes] | None:
        """The setpoint frame to send before tick ``rel_tick``'s encoder frame, if any."""
        if not self.frames.session or rel_tick <= 0 or rel_tick % self.m:
            return None
        k = min(rel_tick // self.m, self.n_setpoints - 1)
        return self.frames.setpoint(k)


__all__ = ["CaptureTap", "SetpointSequencer", "loop_frame_ids"]
