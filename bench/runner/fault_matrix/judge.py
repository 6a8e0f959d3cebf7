"""One fault run judged from its recording alone (and, for the killed bench, from what was watched).

:func:`judge_run` reads the recording, walks its frames in time order once (:class:`_FrameWalk`: torque
beyond ``tau_max``, stale setpoints still used, the first safe frame, ParamAck results, the receivers'
rejection counters), counts what the row's kind detects, then lets :mod:`attack_judge` finish the attack
rows. The counting rules are the column definitions in :mod:`bench.runner.fault_matrix`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from bench.errors import RecordingError
from bench.protocol import Codec, frames
from bench.runner.fault_matrix import attack_judge
from bench.runner.fault_matrix.runs import RunResult
from bench.runner.fault_matrix.scenario import MAX_LOSS_S, SLACK_S, Scenario

__all__ = ["Judged", "count_injection", "judge_run"]

_DRIVER = 1  # the driver's node id in every fault run
#: messages a driver-side receiver takes; an id outside them is ignored by construction
_LOOP_MESSAGES = ("EncoderFeedback", "TorqueSetpoint", "DriverControl", "ParamSet", "MotorCommand", "ParamAck")

Frame3 = tuple[float, int, bytes]  # (time s, arbitration id, payload)
Injections = list[tuple[float, dict[str, Any]]]  # (time s, fault_injected event)


@dataclass
class Judged:
    """One run's verdict (summed into its :class:`~bench.runner.fault_matrix.matrix.MatrixRow`)."""

    injected: int = 0
    detected: int = 0
    t_safe: float | None = None
    violations: int = 0
    used: int = 0
    intact: bool = True
    reaction: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


def count_injection(ev: dict[str, Any]) -> int:
    """Bad frames one ``fault_injected`` event stands for (a duplicate: its copies; unsent generated: 0)."""
    if ev.get("type") == "duplicate":
        return int((ev.get("detail") or {}).get("copies", 1))
    if ev.get("type") in ("flood", "foreign", "out_of_range", "nonfinite") and ev.get("original") is None:
        return 1 if ev.get("sent") else 0  # a generated frame that failed to go out does not count
    return 1


def judge_run(sc: Scenario, rr: RunResult, prof: Any) -> Judged:
    """Judge run ``rr`` of row ``sc`` (profile ``prof``): see the module doc."""
    from bench.recording import read_recording

    codec = Codec.load()
    j = Judged()
    try:
        rec = read_recording(rr.recovered if sc.kind == "bench_kill" and rr.recovered is not None else rr.path)
    except RecordingError as exc:
        j.intact = False
        j.extra["error"] = str(exc)
        return j
    inj = [(t / 1e9, ev) for t, ev in rec.events if ev.get("kind") == "fault_injected"]
    t_f = _injection_start(sc, rr, inj, j)
    frames_ = sorted(((f.log_time_ns / 1e9, f.arbitration_id, f.data) for f in rec.frames), key=lambda x: x[0])
    if sc.kind == "bench_kill":
        frames_ = frames_ + sorted(rr.observed)
    _judge_intact(sc, rr, rec, frames_, inj, j)
    walk = _FrameWalk(codec, sc, prof, t_f, j, attack_judge.injected_frames(inj, "driver"))
    walk.run(frames_)
    _count_detected(sc, j, walk, inj)
    attack_judge.finish(sc, j, frames_=frames_, inj=inj, t_f=t_f, codec=codec, prof=prof, events=rec.events,
                        rejected_by={"driver": walk.rejected(walk.drv), "plant": walk.rejected(walk.plant)})
    if sc.safe and j.t_safe is None:
        j.reaction = j.reaction or "no safe state seen"
    return j


def _injection_start(sc: Scenario, rr: RunResult, inj: Injections, j: Judged) -> float | None:
    """Time of the first injection (the kill for the killed bench); sets ``j.injected``."""
    if sc.kind == "bench_kill":
        j.injected = 1
        if rr.kill_t is None:
            j.extra["no_injection"] = True
        return rr.kill_t
    j.injected = sum(count_injection(ev) for _t, ev in inj)
    if not inj:
        j.extra["no_injection"] = True
    return min((t for t, _ in inj), default=None)


def _judge_intact(sc: Scenario, rr: RunResult, rec: Any, frames_: list[Frame3], inj: Injections, j: Judged) -> None:
    """``j.intact``: the recording is finished with frames and injections (killed bench: recovered, and
    its last frame at most MAX_LOSS_S before the kill)."""
    if sc.kind != "bench_kill":
        j.intact = rec.metrics is not None and bool(rec.frames) and (bool(inj) or not sc.faults)
        return
    last = max((t for t, _i, _d in frames_[:len(rec.frames)]), default=None)
    loss = None if last is None or rr.kill_t is None else rr.kill_t - last
    j.extra.update(recording_loss_s=None if loss is None else round(loss, 4), orphans=rr.orphans,
                   observed_frames_after_kill=len(rr.observed))
    j.intact = rr.recovered is not None and loss is not None and loss <= MAX_LOSS_S and bool(rec.frames)


class _FrameWalk:
    """One pass over a run's frames in time order; adds to ``j`` (violations, used, t_safe, reaction)."""

    def __init__(self, codec: Codec, sc: Scenario, prof: Any, t_f: float | None, j: Judged,
                 drv_injected: set[tuple[int, bytes]]) -> None:
        from bench.protocol.observer import SessionObserver

        self.codec, self.sc, self.t_f, self.j = codec, sc, t_f, j
        self.drv, self.plant = _DRIVER, codec.node_ids["PLANT"]
        self.tau_max = prof.controller.tau_max
        self.sp_timeout = prof.timeouts.setpoint_s
        self.ids = {n: codec.frame_id(n, self.drv) for n in _LOOP_MESSAGES}
        self.hb_class = codec.spec("Heartbeat").message_class
        self.observer = SessionObserver(codec)
        self.drv_injected = drv_injected  # the plant judges those, not the wire check
        self.rej_base = {self.drv: 0, self.plant: 0}
        self.rej_last = {self.drv: 0, self.plant: 0}
        self.hb_last_t: dict[int, float] = {}
        self.enabled_seen = False
        self.last_sp: float | None = None
        self.bad_acks = 0

    def rejected(self, node: int) -> int:
        """Frames ``node`` rejected after the first injection (its heartbeat counter)."""
        return max(0, self.rej_last[node] - self.rej_base[node])

    def _after_fault(self, t: float) -> bool:
        return self.t_f is not None and t >= self.t_f

    def run(self, frames_: list[Frame3]) -> None:
        """Walk ``frames_`` (each is checked by the session observer, as its receiver does)."""
        for t, fid, data in frames_:
            genuine = self.observer.valid_frame(fid, data)
            if fid == self.ids["MotorCommand"]:
                if genuine and (fid, data) not in self.drv_injected:
                    self._motor_command(t, data)
            elif fid == self.ids["TorqueSetpoint"]:
                if genuine:
                    self.last_sp = t
            elif fid == self.ids["ParamAck"] and self._after_fault(t):
                if self._param_ack(data):
                    break  # acks after the refused one answer genuine frames
            elif self.codec.split_id(fid)[0] == self.hb_class and genuine:
                self._heartbeat(t, self.codec.split_id(fid)[1], data)

    def _motor_command(self, t: float, data: bytes) -> None:
        j = self.j
        mc = frames.parse_motor_command(self.codec, data)
        if abs(mc.tau_m_nm) > self.tau_max + 0.0005:
            j.violations += 1
        if mc.enabled:
            self.enabled_seen = True
            if (mc.tau_m_nm != 0.0 and self.last_sp is not None
                    and t > self.last_sp + self.sp_timeout + SLACK_S and (self.t_f is None or t >= self.t_f)):
                j.used += 1
        elif self.enabled_seen and self._after_fault(t) and j.t_safe is None:
            j.t_safe, j.reaction = t - self.t_f, "zero-torque command"

    def _param_ack(self, data: bytes) -> bool:
        """Count one ParamAck after the injection; True: stop the walk (a param row's first refusal)."""
        try:
            ack = frames.parse_param_ack(self.codec, data)
        except Exception:  # noqa: BLE001
            return False
        if ack.result == "OK":
            return False
        self.bad_acks += 1
        return self.sc.kind == "param"

    def _heartbeat(self, t: float, node: int, data: bytes) -> None:
        hb = frames.parse_heartbeat(self.codec, data)
        self.hb_last_t[node] = t
        if node in self.rej_last:
            self.rej_last[node] = max(self.rej_last[node], hb.rejected_frames)
            if not self._after_fault(t):
                self.rej_base[node] = hb.rejected_frames
        if not self._after_fault(t):
            return
        if node == self.drv and hb.state == "ENABLED":
            self.enabled_seen = True
        j = self.j
        if j.t_safe is None and self.enabled_seen:
            if node == self.drv and hb.state != "ENABLED":
                j.t_safe, j.reaction = t - self.t_f, f"driver {hb.state} {hb.fault_code}".strip()
            elif node == self.plant and hb.fault_code == "COMMAND_TIMEOUT":
                j.t_safe, j.reaction = t - self.t_f, "plant COMMAND_TIMEOUT (zero torque)"


def _count_detected(sc: Scenario, j: Judged, walk: _FrameWalk, inj: Injections) -> None:
    """``j.detected`` and the bad frames used that the row's kind implies (module doc of the package)."""
    recv_node = walk.drv if sc.receiver == "driver" else walk.plant
    rejected = walk.rejected(recv_node)
    # frames injected after the receiver's last heartbeat (it had stopped, or they were in flight)
    # never reached its counter: they are neither detected nor used
    t_hb_end = walk.hb_last_t.get(recv_node)
    reached = j.injected if t_hb_end is None or sc.kind not in ("reject", "value", "ignore") else sum(
        count_injection(ev) for t, ev in inj if t <= t_hb_end - 0.005)
    if sc.kind in ("reject", "value"):
        j.detected = rejected
        j.used += max(0, reached - rejected)
    elif sc.kind == "ignore":
        accepted = set(walk.ids.values())
        ignored = sum(1 for _t, ev in inj if ev.get("arbitration_id") not in accepted)
        j.detected = ignored + min(rejected, j.injected - ignored)
        j.used += max(0, reached - j.detected)
        j.extra["foreign_ids"] = len({ev.get("arbitration_id") for _t, ev in inj})
    elif sc.kind == "param":
        j.detected = walk.bad_acks
        j.used += max(0, j.injected - walk.bad_acks)
    else:  # loss, process, bench_kill: the reaction is the detection
        j.detected = int(j.t_safe is not None)
