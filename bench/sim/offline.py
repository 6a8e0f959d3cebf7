"""Offline closed loop: the plant, driver and bench nodes on an in-process bus, recorded to MCAP.

Every frame is encoded with the DBC codec, recorded, and decoded again by its receivers, exactly as on
a lockstep bus run (see ``docs/architecture.md``, "Tick semantics"): for tick n the bench sends the due
setpoint, the plant sends EncoderFeedback n, the driver answers with MotorCommand n, and the plant
integrates one control period with that command held. Log times are simulated time in integer
nanoseconds (each frame 1 ns after the previous one within a tick, so the order is kept).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench.driver.core import DriverConfig, DriverCore
from bench.errors import RunError
from bench.profiles import Profile
from bench.protocol import Codec, frames
from bench.recording.metadata import recording_metadata
from bench.recording.writer import RunWriter
from bench.report.judge import judge_and_close
from bench.session import PARAM_ORDER, BenchFrames
from plant_emulator.core import PlantConfig, PlantCore

HEARTBEAT_PERIOD_S = 0.02


class InProcessBus:
    """A broadcast bus in one process: every frame is recorded and delivered to every other node.

    Nodes implement ``on_frame(arbitration_id, data, now_s) -> [(id, data), ...]``; their answers are
    sent on in FIFO order, like frames queued behind each other on a real bus.
    """

    def __init__(self, nodes: dict[str, Any], writer: RunWriter | None) -> None:
        self.nodes = nodes
        self.writer = writer
        self.frames = 0
        self._t_ns = 0

    def send(self, sender: str, out: list[tuple[int, bytes]], now_s: float) -> None:
        """Put ``out`` on the bus from ``sender`` at ``now_s`` and deliver everything that follows."""
        queue = [(sender, fid, data) for fid, data in out]
        base_ns = int(round(now_s * 1e9))
        i = 0
        while i < len(queue):
            src, fid, data = queue[i]
            i += 1
            self._t_ns = max(self._t_ns + 1, base_ns)
            self.frames += 1
            if self.writer is not None:
                self.writer.frame(self._t_ns, fid, data)
            for name, node in self.nodes.items():
                if name != src:
                    for reply in node.on_frame(fid, data, now_s):
                        queue.append((name, *reply))


@dataclass(frozen=True)
class SimOutcome:
    """What an offline run produced."""

    path: Path
    ticks: int
    frames: int
    driver_state: str
    param_results: dict[str, str]
    report: Any = None


class _BenchListener:
    """The bench node on the in-process bus: collects ParamAcks and driver heartbeats."""

    def __init__(self, codec: Codec) -> None:
        self.codec = codec
        self.acks: dict[str, str] = {}
        self.grants: list[frames.SessionGrantFrame] = []
        self._ack_id = codec.frame_id("ParamAck", 1)
        self._grant_id = codec.frame_id("SessionGrant", 1)

    def on_frame(self, arbitration_id: int, data: bytes, now_s: float) -> list:
        if arbitration_id == self._ack_id:
            f = frames.parse_param_ack(self.codec, data)
            self.acks[f.param_name or str(f.param_id)] = f.result
        elif arbitration_id == self._grant_id and self.codec.check_e2e("SessionGrant", data):
            self.grants.append(frames.parse_session_grant(self.codec, data))
        return []


def simulate(profile: Profile, output: str | Path, *, codec: Codec | None = None,
             png: str | Path | None = None) -> SimOutcome:
    """Run ``profile`` offline, record it to ``output`` (MCAP, with its metrics). Returns a summary."""
    codec = codec or Codec.load()
    out_path = Path(output)
    meta, attachments = recording_metadata(profile, codec, mode="offline", transport="in-process")
    plant = PlantCore(codec, PlantConfig.from_profile(profile))
    driver = DriverCore(codec, DriverConfig(control_rate_hz=profile.controller.rate_hz))
    bench = _BenchListener(codec)
    bf = BenchFrames(codec, profile)
    writer = RunWriter(out_path, codec=codec, metadata=meta, attachments=attachments)
    bus = InProcessBus({"bench": bench, "driver": driver, "plant": plant}, writer)
    try:
        run_sequence(bus, bench, driver, plant, bf, profile, writer)
        writer.event(int(round(profile.duration_s * 1e9)), "run_end", ticks=profile.n_ticks)
    except BaseException:
        writer.close()
        raise
    report = judge_and_close(writer, meta, attachments, png=png)
    return SimOutcome(out_path, profile.n_ticks, bus.frames, driver.state, dict(bench.acks), report)


def run_sequence(bus: InProcessBus, bench: _BenchListener, driver: DriverCore, plant: PlantCore,
                 bf: BenchFrames, profile: Profile, writer: RunWriter) -> None:
    """Configure, enable, run every tick, disable: the same sequence ``bench run`` puts on the bus."""
    dt = profile.controller.dt_s
    bus.send("bench", [bf.open_session()], 0.0)
    grant = next((g for g in bench.grants if bf.grant_matches(g)), None)
    if grant is None:
        raise RunError(f"{profile.name}: the driver granted no session")
    bf.start_session(grant.session)
    for _name, frame in bf.params():
        bus.send("bench", [frame], 0.0)
    refused = {k: v for k, v in bench.acks.items() if v != "OK"}
    if refused or len(bench.acks) < len(PARAM_ORDER):
        raise RunError(f"{profile.name}: driver refused parameters {refused or '(no ack)'}")
    bus.send("bench", [bf.control("ENABLE")], 0.0)
    m = bf.setpoint_period_ticks
    next_hb = 0.0
    for n in range(profile.n_ticks):
        t = n * dt
        if n % m == 0:
            bus.send("bench", [bf.setpoint(n // m)], t)
        bus.send("plant", plant.emit(), t)
        if t >= next_hb:
            next_hb += HEARTBEAT_PERIOD_S
            bus.send("driver", driver.poll(t), t)
            bus.send("plant", plant.heartbeat(t), t)
        for t_ev, kind, detail in _drain(driver.events):
            writer.event(int(round(t_ev * 1e9)), kind, node="driver", **detail)
        plant.advance()
    t_end = profile.n_ticks * dt
    bus.send("bench", [bf.control("DISABLE")], t_end)
    for t_ev, kind, detail in _drain(driver.events) + _drain(plant.events):
        writer.event(int(round(t_ev * 1e9)), kind, **detail)


def _drain(events: list) -> list:
    out = list(events)
    events.clear()
    return out
