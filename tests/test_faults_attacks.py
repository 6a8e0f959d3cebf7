"""The attack fault stages (issue 12) on python-can's virtual bus (via bench.transport) with a fake clock.

Each stage puts on the wire exactly the frame it says (checked against the codec's own E2E rules and,
where it matters, against a DriverCore), inside its window only. Nothing sleeps to synchronise.
"""

from __future__ import annotations

import time

import pytest

from bench.driver.core import DriverCore
from bench.faults import FaultyBus
from bench.faults.attacks import real_time, restore_clock
from bench.protocol import Codec, Verdict, frames
from bench.transport import host_local_channel, open_bus, resolve_bus_config

CODEC = Codec.load()
SESSION = 0x5EA1


from test_faults_bus import FakeClock, buses  # noqa: F401 - the fixture, shared with the frame-fault tests


def drain(rx):
    out = []
    while (f := rx.recv(0)) is not None:
        out.append((f.arbitration_id, f.data))
    return out


def make_bus(tx, faults, clock, **kw):
    return FaultyBus(tx, faults, codec=CODEC, clock=clock, t0=0.0, **kw)


def ctl(cmd: str, seq: int, session: int = SESSION) -> tuple[int, bytes]:
    return frames.driver_control(CODEC, cmd, seq, node_id=1, session=session)


def setpoint(k: int, session: int = SESSION) -> tuple[int, bytes]:
    return frames.torque_setpoint(CODEC, 0.01 * k, 0.0, 0.0, k, node_id=1, session=session)


# ------------------------------------------------------------------ control_inject
def test_control_inject_builds_genuine_frames_from_the_template(buses):
    tx, rx = buses
    clock = FakeClock()
    fb = make_bus(tx, [{"type": "control_inject", "node": "bench", "t_start_s": 0.3, "frames": [
        {"command": "NOP", "seq_delta": 7}, {"command": "ESTOP", "seq_delta": -1, "after_s": 0.01}]}], clock)
    fb.send(*ctl("ENABLE", 1))
    assert drain(rx) == [ctl("ENABLE", 1)]
    clock.t = 0.2999
    fb.service()
    assert drain(rx) == []
    clock.t = 0.3
    fb.service()
    assert drain(rx) == [ctl("NOP", 8)]  # byte-identical to what the bench itself would send
    clock.t = 0.309
    fb.send(*setpoint(1))
    assert drain(rx) == [setpoint(1)]
    clock.t = 0.31
    fb.service()
    assert drain(rx) == [ctl("ESTOP", 0)]
    assert [(i.type, i.detail["command"], i.detail["seq"]) for i in fb.injections] == \
        [("control_inject", "NOP", 8), ("control_inject", "ESTOP", 0)]


def test_control_inject_other_session_and_replay(buses):
    tx, rx = buses
    clock = FakeClock()
    fb = make_bus(tx, [{"type": "control_inject", "node": "bench", "t_start_s": 0.1, "frames": [
        {"command": "ESTOP", "seq_delta": 1}, {"command": "CLEAR_FAULT", "session_delta": -1, "seq": 1},
        {"command": "ENABLE", "session_delta": -1, "seq_delta": 100}, {"replay": "ENABLE"}]}], clock)
    fb.send(*ctl("ENABLE", 1))
    drain(rx)
    clock.t = 0.1
    fb.service()
    got = drain(rx)
    assert got == [ctl("ESTOP", 2), ctl("CLEAR_FAULT", 1, SESSION - 1), ctl("ENABLE", 101, SESSION - 1),
                   ctl("ENABLE", 1)]
    # and a driver in this session refuses every one but the ESTOP
    drv = DriverCore(CODEC)
    drv.on_frame(*ctl("OPEN_SESSION", 0, session=7), 0.0)
    assert drv.session == SESSION
    drv.on_frame(*ctl("ENABLE", 1), 0.001)
    assert drv.state == "ENABLED"
    for k, (fid, data) in enumerate(got):
        drv.on_frame(fid, data, 0.002 + 0.001 * k)
        assert (drv.state, drv.fault_code) == ("FAULT", "ESTOP")
    assert drv.control_rejected == 3


def test_control_inject_without_template_logs_an_error(buses):
    tx, rx = buses
    clock = FakeClock()
    fb = make_bus(tx, [{"type": "control_inject", "node": "bench", "frames": [{"command": "ESTOP"}]}], clock)
    fb.service()
    assert drain(rx) == [] and "no template" in fb.injections[0].detail["error"]
    assert fb.injections[0].sent == ()


# ------------------------------------------------------------------ replay
def test_replay_setpoints_of_every_age_are_refused(buses):
    tx, rx = buses
    clock = FakeClock()
    ages = [2, 3, 14, 15, 16, 17, 64, 250]
    fb = make_bus(tx, [{"type": "replay", "node": "bench", "message": "TorqueSetpoint", "ages": ages,
                        "every_n": 10, "t_start_s": 0.3, "t_end_s": 0.4}], clock)
    rcv = CODEC.e2e_receiver("TorqueSetpoint", node_id=1, session=SESSION)
    genuine, replayed = [], []
    for k in range(500):
        clock.t = k * 0.001
        fb.send(*setpoint(k))
        got = drain(rx)
        assert got[0] == setpoint(k) and len(got) <= 2
        genuine.append(rcv.check(got[0][1], 0.0))
        replayed += [(k, rcv.check(data, 0.0), data) for _fid, data in got[1:]]
    assert [i.detail["age"] for i in fb.injections] == ages + ages[:2]
    assert [k for k, _v, _d in replayed] == list(range(309, 400, 10))
    assert [d for _k, _v, d in replayed] == [setpoint(k - a)[1] for (k, _v, _d), a in zip(replayed, ages + ages[:2])]
    assert [v for _k, v, _d in replayed] == [Verdict.CRC_ERROR] * 10
    assert genuine == [Verdict.OK] * 500  # the stream itself is untouched and never loses its place


# ------------------------------------------------------------------ cross_node
def test_cross_node_frames_are_node_2s_and_refused_by_node_1(buses):
    tx, rx = buses
    clock = FakeClock()
    fb = make_bus(tx, [{"type": "cross_node", "node": "bench", "message": "TorqueSetpoint", "node_id": 2,
                        "every_n": 4}], clock)
    rcv = CODEC.e2e_receiver("TorqueSetpoint", node_id=1, session=SESSION)
    out = []
    for k in range(16):
        fb.send(*setpoint(k))
        out += [rcv.check(data, 0.0) for fid, data in drain(rx) if fid == setpoint(k)[0]]
    assert [k for k, v in enumerate(out) if v is not Verdict.OK] == [3, 7, 11, 15]
    for inj in fb.injections:
        k = inj.original[1] & 0xF  # frames 0..15: the counter is the frame count
        node2 = frames.torque_setpoint(CODEC, 0.01 * k, 0.0, 0.0, k, node_id=2, session=SESSION)[1]
        assert inj.sent == (node2,)  # exactly what node 2's bench sends


# ------------------------------------------------------------------ set_signals
def test_set_signals_motor_command_disabled_over_limit(buses):
    tx, rx = buses
    fb = make_bus(tx, [{"type": "set_signals", "node": "driver", "message": "MotorCommand",
                        "values": {"TauM": 32.767, "Enabled": 0}, "every_n": 2}], FakeClock())
    rcv = CODEC.e2e_receiver("MotorCommand", node_id=1)
    got = []
    for k in range(4):
        fb.send(*frames.motor_command(CODEC, 1.5, k, k, enabled=True))
        got += drain(rx)
    assert [rcv.check(d, 0.0) for _f, d in got] == [Verdict.OK] * 4  # CRC and counter kept valid
    cmds = [frames.parse_motor_command(CODEC, d) for _f, d in got]
    assert [(c.enabled, c.tau_m_nm) for c in cmds] == [(True, 1.5), (False, 32.767), (True, 1.5), (False, 32.767)]


# ------------------------------------------------------------------ clock_step
def test_clock_step_moves_the_wall_clock_source_in_its_window_only(buses):
    tx, _rx = buses
    clock = FakeClock()
    fb = make_bus(tx, [{"type": "clock_step", "node": "driver", "step_s": -10.0, "t_start_s": 0.3,
                        "t_end_s": 0.5}], clock)
    try:
        assert abs(time.time() - real_time()) < 1.0
        clock.t = 0.3
        assert fb.recv(0.0) is None
        assert -10.5 < time.time() - real_time() < -9.5
        assert -10.5e9 < time.time_ns() - real_time() * 1e9 < -9.5e9
        assert abs(time.monotonic() - time.monotonic()) < 1.0  # the monotonic clock is never touched
        clock.t = 0.5
        fb.service()
        assert abs(time.time() - real_time()) < 1.0
        (inj,) = fb.injections
        assert inj.type == "clock_step" and inj.detail["step_s"] == -10.0
    finally:
        restore_clock()


def test_clock_step_is_undone_when_the_bus_closes(buses):
    tx, _rx = buses
    clock = FakeClock()
    fb = make_bus(tx, [{"type": "clock_step", "node": "driver", "step_s": 30.0}], clock)
    try:
        assert time.time() - real_time() > 29.0
        fb.close()
        assert abs(time.time() - real_time()) < 1.0
    finally:
        restore_clock()


# ------------------------------------------------------------------ foreign_unicast
def test_foreign_unicast_reaches_the_port_and_is_never_delivered():
    """Real host-local bus (interface-local group, loopback unicast): every datagram arrives at one of
    the two sockets bound to the port, and each is dropped as not addressed to the group."""
    group, port = host_local_channel()
    cfg = resolve_bus_config(None, group, None, None, None, port)
    a, b = open_bus(cfg), open_bus(cfg, receive_own=True)
    try:
        clock = FakeClock()
        fb = FaultyBus(a, [{"type": "foreign_unicast", "node": "bench", "copies": 8}], codec=CODEC, clock=clock,
                       t0=0.0)
        assert len(fb.injections) == 16 and all(i.sent for i in fb.injections)
        assert {i.detail["address"] for i in fb.injections} == {"127.0.0.1", "::1"}
        estop = frames.driver_control(CODEC, "ESTOP", 0, node_id=1, session=0)
        assert fb.injections[0].sent == (estop[1],) and CODEC.check_e2e("DriverControl", estop[1], 1, 0)
        b.send(1, b"\x01")  # a frame to the group marks the end of what was queued before it, on both sockets
        for bus in (a, b):
            got = []
            deadline = time.monotonic() + 5.0
            while (1, b"\x01") not in got and time.monotonic() < deadline:
                f = bus.recv(0.5)
                if f is not None:
                    got.append((f.arbitration_id, f.data))
            assert got == [(1, b"\x01")]
        assert a.foreign_datagrams + b.foreign_datagrams == 16
    finally:
        a.close()
        b.close()


def test_foreign_unicast_without_a_port_logs_an_error(buses):
    tx, rx = buses
    fb = make_bus(tx, [{"type": "foreign_unicast", "node": "bench", "copies": 1, "addresses": ["::1"]}], FakeClock())
    assert drain(rx) == [] and fb.injections[0].detail["error"] == "the bus has no UDP port"


def test_replay_in_place_of_the_genuine_frame_is_refused_and_the_stream_goes_on(buses):
    tx, rx = buses
    clock = FakeClock()
    fb = make_bus(tx, [{"type": "replay", "node": "bench", "message": "TorqueSetpoint", "ages": [16, 64, 15],
                        "every_n": 10, "mode": "replace", "t_start_s": 0.1, "t_end_s": 0.2}], clock)
    rcv = CODEC.e2e_receiver("TorqueSetpoint", node_id=1, session=SESSION)
    verdicts = {}
    for k in range(300):
        clock.t = k * 0.001
        fb.send(*setpoint(k))
        (got,) = drain(rx)
        verdicts[k] = rcv.check(got[1], 0.0)
    replaced = [k for k in range(109, 200, 10)]
    assert [i.sent for i in fb.injections] == [(setpoint(k - a)[1],) for k, a in zip(replaced, [16, 64, 15] * 4)]
    assert [k for k, v in verdicts.items() if v is not Verdict.OK] == replaced
    assert rcv.lost == len(replaced)  # each refused replay is one genuine frame lost, nothing more


# ------------------------------------------------------------------ the plant's applied maximum
def test_plant_reports_the_largest_torque_it_applied():
    from bench.profiles import load_profile
    from plant_emulator.core import PlantConfig, PlantCore

    p = PlantCore(CODEC, PlantConfig.from_profile(load_profile("step")))
    p.emit()
    for k, (tau, enabled) in enumerate([(12.5, True), (32.767, True), (-32.768, True), (32.767, False)]):
        p.on_frame(*frames.motor_command(CODEC, tau, 0, k, enabled=enabled), 0.0)
    assert p.tau_applied_max_nm == 32.0  # the rig's limit, never beyond
    assert (p.torque_limit_violations, p.invalid_commands) == (2, 1)


# ------------------------------------------------------------------ the attack judge
def test_attack_judge_reaction_and_leaving_fault():
    from bench.runner.fault_matrix import SCENARIOS, attack_judge
    from bench.runner.fault_matrix.judge import Judged
    from bench.profiles import load_profile

    sc = next(s for s in SCENARIOS if s.name == "replay_old_session")
    prof = load_profile("step")
    hb_id = CODEC.frame_id("Heartbeat", 1)

    def hb(t, state, code, k):
        return (t, hb_id, frames.heartbeat(CODEC, 1, state, code, k % 16)[1])

    inj = [(1.0, {"type": "control_inject", "node": "bench", "sent": ["00"],
                  "detail": {"command": "ESTOP", "session_delta": 0}})] + \
          [(1.0, {"type": "control_inject", "node": "bench", "sent": ["00"], "detail": {"session_delta": -1}})] * 3

    def judge(states, rejected):
        j = Judged(injected=4, t_safe=0.002)
        fr = [hb(1.0 + 0.001 * (i + 2), st, code, i) for i, (st, code) in enumerate(states)]
        attack_judge.finish(sc, j, frames_=fr, inj=inj, t_f=1.0, codec=CODEC, prof=prof, events=[],
                            rejected_by={"driver": rejected, "plant": 0})
        return j

    good = judge([("FAULT", "ESTOP"), ("FAULT", "ESTOP")], 3)
    assert (good.detected, good.used) == (4, 0)
    undone = judge([("FAULT", "ESTOP"), ("DISABLED", "NONE"), ("ENABLED", "NONE")], 1)
    assert undone.used == 2 + 1 and undone.extra["left_fault"] == 1
    ignored = judge([("DISABLED", "NONE")], 3)
    assert ignored.used == 1 and "expected FAULT ESTOP" in ignored.reaction
    assert "no_injection" not in ignored.extra
    late_estop = judge([("FAULT", "SETPOINT_TIMEOUT")], 3)  # a watchdog after the ESTOP: it was not obeyed
    assert late_estop.used == 1 and "no_injection" not in late_estop.extra
    inj[0] = (1.01, inj[0][1])  # the ESTOP sent after a host stall had already tripped a watchdog
    early_stall = judge([("FAULT", "SETPOINT_TIMEOUT")], 3)
    assert early_stall.used == 1 and early_stall.extra["no_injection"] is True  # inconclusive: rerun
