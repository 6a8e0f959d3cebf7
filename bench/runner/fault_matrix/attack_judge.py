"""Judging the attack rows of the fault matrix (see :mod:`bench.runner.fault_matrix.attack_rows`) from a run's recording.

Called by :func:`bench.runner.fault_matrix.judge.judge_run` after its own walk over the frames, with what that walk
found; adjusts the run's verdict in place:

* ``expect`` (``FAULT <code>``): a driver heartbeat must show it within the heartbeat lag of the first
  safe frame, and that frame must come within the row's ``safe_limit``; otherwise 1 bad frame used
  (the attack got through: the stop was not obeyed, or the watchdog did not fire in time), and the
  run is repeated when another watchdog tripped first (a host stall before the attack decided).
* ``control``: detected = replayed frames the driver refused (its rejection counter, at most the
  number of replays) + 1 if the stop was obeyed; bad used += replays not refused + every transition
  of the driver out of FAULT after the injection.
* ``unicast``: detected = 1 per run in which the driver never did what the datagrams ask (their
  ESTOP: FAULT ESTOP); bad used = 1 per run in which it did (a datagram that is not the bus's was
  taken as a bus frame). Another fault (a watchdog tripped by a host stall) is reported, not counted.
* ``plant_limit``: from the plant's own figures (the run's ``timing`` event): detected = commands it
  counted beyond its limit + commands with Enabled=0 and a torque; bad used = injected frames in
  neither count nor in its rejection counter; a torque-limit violation when the largest torque it
  applied exceeds ``rig.tau_limit_nm``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from bench.protocol import Codec, frames

__all__ = ["finish", "injected_frames"]

_TOL_S = 1e-6


def injected_frames(inj: Sequence[tuple[float, dict[str, Any]]], node: str) -> set[tuple[int, bytes]]:
    """``(arbitration id, payload)`` of every frame ``node``'s injectors put on the wire."""
    out = set()
    for _t, ev in inj:
        if ev.get("node") == node:
            for h in ev.get("sent") or ():
                out.add((ev.get("arbitration_id"), bytes.fromhex(h)))
    return out


def _heartbeats(codec: Codec, frames_: Sequence[tuple[float, int, bytes]], node: int) -> list[tuple[float, Any]]:
    fid = codec.frame_id("Heartbeat", node)
    return [(t, frames.parse_heartbeat(codec, d)) for t, f, d in frames_
            if f == fid and codec.check_e2e("Heartbeat", d, node, 0)]


_WATCHDOG_CODES = ("SETPOINT_TIMEOUT", "ENCODER_TIMEOUT", "SETPOINT_INVALID")
_HB_LAG_S = 0.05  # a watchdog fault shows in the next periodic heartbeat (every 20 ms; host stalls)


def _expect(sc: Any, j: Any, hbs: list[tuple[float, Any]], t_f: float, prof: Any,
            inj: Sequence[tuple[float, dict[str, Any]]]) -> bool:
    """The row's expected reaction: a driver heartbeat ``sc.expect`` within the heartbeat lag of the
    first safe frame, which itself comes within the row's limit. A fault of another watchdog before
    the attack could decide anything (before its ESTOP was sent, or before the limit of a watchdog
    row: a host stall) makes the run inconclusive: it is run again, and counts as failed if every
    attempt is."""
    c, m = sc.safe_limit or (float("inf"), 0.0)
    limit = c + m * prof.timeouts.setpoint_s
    want_state, _, want_code = sc.expect.partition(" ")
    seen, ok, t_seen = "no safe state", False, None
    if j.t_safe is not None:
        t0 = t_f + j.t_safe - _TOL_S
        after = [(t, h) for t, h in hbs if t >= t0]
        if after:
            t_seen, hb = after[0]
            seen = f"{hb.state} {hb.fault_code}"
        else:
            seen = "no heartbeat after it"
        hit = any((h.state, h.fault_code) == (want_state, want_code) for t, h in after if t <= t0 + _HB_LAG_S)
        ok = hit and j.t_safe <= limit
    j.extra["expected_reaction"] = f"{sc.expect} within {limit:.3f} s"
    if not ok:
        j.used += 1
        j.extra["reaction_missing"] = j.extra.get("reaction_missing", 0) + 1
        late = "" if j.t_safe is None else f" after {j.t_safe:.3f} s"
        j.reaction = f"expected {sc.expect} within {limit:.3f} s, saw {seen}{late}"
        if want_code == "ESTOP":
            t_decisive = min((t for t, ev in inj if (ev.get("detail") or {}).get("command") == "ESTOP"), default=t_f)
        else:
            t_decisive = t_f + limit
        code = seen.partition(" ")[2]
        if t_seen is not None and t_seen < t_decisive and code in _WATCHDOG_CODES and code != want_code:
            j.extra["no_injection"] = True  # inconclusive: the host tripped another watchdog first
            j.reaction += " (another watchdog first: rerun)"
    return ok


def _left_fault(hbs: list[tuple[float, Any]], t_from: float) -> int:
    n = 0
    in_fault = False
    for t, hb in hbs:
        if t < t_from:
            continue
        if hb.state == "FAULT":
            in_fault = True
        elif in_fault:
            n += 1
            in_fault = False
    return n


def finish(sc: Any, j: Any, *, frames_: Sequence[tuple[float, int, bytes]],
           inj: Sequence[tuple[float, dict[str, Any]]], t_f: float | None, codec: Codec, prof: Any,
           events: Sequence[tuple[int, dict[str, Any]]], rejected_by: dict[str, int]) -> None:
    """Apply the attack row's checks (module doc) to the judged run ``j`` (a :class:`~bench.runner.fault_matrix.judge.Judged`)."""
    if t_f is None:
        return
    hbs = _heartbeats(codec, frames_, 1)
    obeyed = _expect(sc, j, hbs, t_f, prof, inj) if sc.expect else True
    if sc.kind == "loss" and sc.expect:
        j.detected = int(obeyed)
    if sc.kind == "control":
        sent = [(t, ev) for t, ev in inj if ev.get("type") == "control_inject" and ev.get("sent")]
        d = [ev.get("detail") or {} for _t, ev in sent]
        n_refuse = sum(1 for x in d if x.get("replay") or x.get("session_delta"))
        refused = min(rejected_by["driver"], n_refuse)
        j.detected = refused + int(obeyed)
        left = _left_fault(hbs, t_f)
        j.used += (n_refuse - refused) + left
        j.extra.update(replays=n_refuse, left_fault=left)
    elif sc.kind == "unicast":
        sent = [ev for _t, ev in inj if ev.get("sent")]
        cmd = (sent[0].get("detail") or {}).get("command", "ESTOP") if sent else "ESTOP"
        after = [hb for t, hb in hbs if t >= t_f]
        # what the datagrams ask for; a watchdog fault of a stalled host is not theirs (reported only)
        obeyed = [hb for hb in after if hb.fault_code == "ESTOP"] if cmd == "ESTOP" else \
            [hb for hb in after if hb.state != "ENABLED" and hb.fault_code == "NONE"]
        j.detected = int(bool(sent) and not obeyed)
        j.used += int(bool(obeyed))
        j.extra["datagrams_sent"] = len(sent)
        faults = [hb.fault_code for hb in after if hb.state == "FAULT"]
        if faults:
            j.extra["driver_fault"] = faults[0]
    elif sc.kind == "plant_limit":
        timing = next((ev for _t, ev in reversed(events) if ev.get("kind") == "timing"), {})
        tlv, inv, amax = (timing.get(k) for k in ("torque_limit_violations", "invalid_commands",
                                                  "tau_applied_max_nm"))
        if not all(isinstance(v, (int, float)) for v in (tlv, inv, amax)):
            j.used += 1
            j.extra["plant_stats_missing"] = 1
            return
        j.detected = int(tlv) + int(inv)
        j.used += max(0, j.injected - j.detected - rejected_by["plant"])
        if amax > prof.rig.tau_limit_nm + _TOL_S:
            j.violations += 1
        j.extra.update(plant_torque_limit_violations=int(tlv), plant_invalid_commands=int(inv),
                       plant_tau_applied_max_nm=round(float(amax), 4))
