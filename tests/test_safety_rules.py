"""The safety rules of docs/architecture.md, each reproduced as the attack that broke it (issue 12).

Every test drives the real DriverCore / PlantCore with frames built by the real codec, the way a
stray, late, replayed or foreign frame would reach them, and asserts the rule holds; each attack
was seen to succeed on the protocol before sessions and context-bound CRCs (noted per test).
"""

from __future__ import annotations

import math

import pytest

from bench.driver.core import DISABLED, ENABLED, FAULT, PARAMS, DriverConfig, DriverCore, check_param
from bench.errors import ConfigError
from bench.profiles import load_profile
from bench.protocol import Codec, frames
from plant_emulator.core import PlantConfig, PlantCore
from test_driver_core import DT, Bench, command_of, enabled_bench

CODEC = Codec.load()
ID_SP = CODEC.frame_id("TorqueSetpoint", 1)
ID_PAR = CODEC.frame_id("ParamSet", 1)


def enabled(tau_d: float = 5.0, t: float = 0.0, config: DriverConfig | None = None) -> Bench:
    return enabled_bench(t, tau_d, config)


# ------------------------------------------------------------------ 1. a stray frame must not drop an ESTOP
def test_estop_after_a_stray_genuine_frame_with_another_counter_is_honoured():
    """Before: a genuine NOP with counter 8 moved the receiver, so the bench's ESTOP (counter 1) was
    refused as out of sequence and the driver kept commanding 30 N m."""
    b = enabled(tau_d=30.0)
    stray = frames.driver_control(CODEC, "NOP", 8, node_id=1, session=b.session)
    b.send(stray, 0.001)
    estop = frames.driver_control(CODEC, "ESTOP", 1, node_id=1, session=b.session)  # an old Seq too
    b.send(estop, 0.002)
    assert (b.d.state, b.d.fault_code) == (FAULT, "ESTOP")
    assert command_of(b.enc(0.002 + DT, theta=0.01)).tau_m_nm == 0.0


@pytest.mark.parametrize("cmd", ["ESTOP", "DISABLE"])
def test_stop_without_a_session_is_honoured_but_not_from_another_session(cmd):
    b = enabled()
    b.send(frames.driver_control(CODEC, cmd, 0, node_id=1, session=b.session ^ 0x0100), 0.001)
    assert b.d.state == ENABLED  # genuine for another session: not for this driver's
    b.send(frames.driver_control(CODEC, cmd, 0, node_id=1, session=0), 0.002)  # no session: an emergency stop
    assert b.d.state == (FAULT if cmd == "ESTOP" else DISABLED)


# ------------------------------------------------------------------ 2. replays never raise the energy
def test_replayed_frames_of_an_earlier_session_do_not_undo_an_estop():
    """Before: after ESTOP, three recorded frames of an earlier session (NOP, CLEAR_FAULT, ENABLE,
    counters 0-2) brought the driver back to ENABLED."""
    b = Bench()
    old = [b.ctl_frame(c) for c in ("NOP", "CLEAR_FAULT", "ENABLE")]
    for f in old:
        b.send(f, 0.0)  # the first session's genuine frames, recorded
    b.ctl(0.01, "DISABLE")
    b.open(0.02, tag=8)  # a new bench session
    b.sp(0.02, 5.0)
    b.enc(0.02)
    b.ctl(0.02, "ESTOP")
    for f in old:
        assert b.send(f, 0.03) == []
    assert (b.d.state, b.d.fault_code) == (FAULT, "ESTOP")
    b.ctl(0.04, "CLEAR_FAULT")  # positive control: a fresh CLEAR_FAULT of this session works
    assert b.d.state == DISABLED


def test_a_replayed_enable_or_clear_fault_of_this_session_is_refused():
    b = Bench()
    b.sp(0.0, 1.0)
    b.enc(0.0)
    enable = b.ctl_frame("ENABLE")
    b.send(enable, 0.0)
    b.ctl(0.001, "ESTOP")
    clear = b.ctl_frame("CLEAR_FAULT")
    b.sp(0.002, 1.0)
    b.enc(0.002)
    b.send(clear, 0.002)
    assert b.d.state == DISABLED
    assert b.send(enable, 0.003) == [] and b.d.state == DISABLED  # the same ENABLE again: a replay
    b.ctl(0.004, "ESTOP")
    assert b.send(clear, 0.005) == [] and b.d.state == FAULT


def test_replaying_an_old_open_session_cannot_revive_an_old_session():
    b = Bench()
    open_old = frames.driver_control(CODEC, "OPEN_SESSION", 0, node_id=1, session=7)
    old_enable = b.ctl_frame("ENABLE")
    old_sp = b.sp_frame(3.0)
    first = b.session
    out = b.send(open_old, 0.1)  # replayed: the driver grants a new session, never the old one
    grant = frames.parse_session_grant(CODEC, [d for fid, d in out if fid == CODEC.frame_id("SessionGrant", 1)][0])
    assert grant.session != first
    b.send(old_sp, 0.1)
    b.enc(0.1)
    assert b.send(old_enable, 0.1) == [] and b.d.state == DISABLED


def test_open_session_refused_while_enabled():
    b = enabled()
    out = b.send(frames.driver_control(CODEC, "OPEN_SESSION", 0, node_id=1, session=99), 0.001)
    assert all(fid != CODEC.frame_id("SessionGrant", 1) for fid, _ in out)
    assert b.d.state == ENABLED


# ------------------------------------------------------------------ 3. replayed setpoints
@pytest.mark.parametrize("age", [1, 2, 3, 14, 15, 16, 17, 100, 1000, 4000])
def test_replayed_setpoint_is_never_used(age):
    """Before: a setpoint replayed 14 or 15 frames later was accepted (tau_d jumped back to 12.0)."""
    b = enabled(tau_d=0.0)
    sent = []
    for k in range(age + 5):
        f = b.sp_frame(0.01 * (k % 100))
        sent.append(f)
        b.send(f, 0.001 * k)
    last = b.d._tau_d
    assert last[0] == pytest.approx(0.01 * ((age + 4) % 100))  # the stream itself is taken
    b.send(sent[-age], 0.001 * (age + 5))
    assert b.d._tau_d == last
    b.sp(0.001 * (age + 6), 7.0)  # positive control: the next genuine setpoint is taken
    assert b.d._tau_d[0] == pytest.approx(7.0)


# ------------------------------------------------------------------ 6. ENABLE never resumes an old setpoint
def test_enable_long_after_the_last_setpoint_commands_zero_then_faults():
    """Before: a setpoint at t=0 and ENABLE at t=100 s: 250 commands tracked the 100 s old tau_d."""
    b = Bench()
    b.sp(0.0, 10.0)
    b.enc(0.0)
    t = 100.0
    b.ctl(t, "ENABLE")
    assert b.d.state == ENABLED
    cmds = []
    while b.d.state == ENABLED and t < 101.0:
        t += DT
        cmds.append(command_of(b.enc(t, theta=0.001)).tau_m_nm)
    assert cmds and all(c == 0.0 for c in cmds)
    assert (b.d.state, b.d.fault_code) == (FAULT, "SETPOINT_TIMEOUT")


def test_disable_enable_cycling_never_resumes_the_old_setpoint():
    """Before: DISABLE/ENABLE cycling with one setpoint at t=0 gave 8,950 of 10,000 commands non-zero."""
    b = Bench()
    b.sp(0.0, 10.0)
    t = 0.0
    nonzero = 0
    for _cycle in range(20):
        b.ctl(t, "ENABLE")
        for _ in range(10):
            t += DT
            nonzero += command_of(b.enc(t, theta=0.001)).tau_m_nm != 0.0
        b.ctl(t, "DISABLE")
    assert nonzero <= 10  # only the first cycle, within the setpoint's freshness, may use it
    assert (b.d.state, b.d.fault_code) == (FAULT, "SETPOINT_TIMEOUT")  # no setpoint came: it faulted
    b.sp(t, 10.0)  # positive control: with a fresh setpoint it clears, enables and uses it
    b.ctl(t, "CLEAR_FAULT")
    b.ctl(t, "ENABLE")
    assert command_of(b.enc(t + DT, theta=0.001)).tau_m_nm != 0.0


def test_enable_right_after_a_fresh_setpoint_uses_it():
    b = enabled(tau_d=5.0)
    assert command_of(b.enc(DT)).tau_m_nm > 0.0


# ------------------------------------------------------------------ 7. frames are bound to their node
def test_another_nodes_setpoint_and_paramset_are_refused_even_in_an_equal_session():
    """Before: node 2's TorqueSetpoint and ParamSet payloads re-sent on node 1's IDs were accepted
    (tau_d 25.0, tau_max 32.0). Here both drivers even grant the same session value."""
    b = enabled(tau_d=1.0)
    d2 = DriverCore(CODEC, DriverConfig(node_id=2))
    out = d2.on_frame(*frames.driver_control(CODEC, "OPEN_SESSION", 0, node_id=2, session=5), 0.0)
    s2 = frames.parse_session_grant(CODEC, out[0][1]).session
    assert s2 == b.session
    _, sp2 = frames.torque_setpoint(CODEC, 25.0, 0.0, 0.0, b.c_sp, node_id=2, session=s2)
    b.send((ID_SP, sp2), 0.001)
    assert b.d._tau_d[0] == pytest.approx(1.0)
    b.ctl(0.002, "DISABLE")
    _, par2 = frames.param_set(CODEC, "TAU_MAX", 32.0, b.c_par, node_id=2, session=s2)
    ack = frames.parse_param_ack(CODEC, b.send((ID_PAR, par2), 0.003)[0][1])
    assert ack.result == "BAD_FRAME" and b.d.cfg.tau_max == 30.0
    assert b.param(0.004, "TAU_MAX", 32.0).result == "OK"  # positive control: its own frame


# ------------------------------------------------------------------ 8. the plant's own torque limit
def _plant(**kw) -> PlantCore:
    return PlantCore(CODEC, PlantConfig.from_profile(load_profile("step", ["duration_s=0.01", *kw.get("sets", [])])))


def test_plant_applies_no_torque_from_a_disabled_command_and_counts_it():
    """Before: the plant applied ``Enabled=0, TauM=32.767`` (above the driver's largest tau_max) and counted nothing."""
    p = _plant()
    fid, data = frames.motor_command(CODEC, 32.767, 0, 0, enabled=False)
    p.on_frame(fid, data, 0.0)
    assert p.tau_m == 0.0 and p.invalid_commands == 1


def test_plant_clamps_to_the_actuator_limit_and_counts_every_violation():
    p = _plant(sets=["rig.tau_limit_nm=31.0", "controller.tau_max=30.0"])
    for n, tau in enumerate((32.767, -32.0, 30.5)):
        p.tick = n
        p.on_frame(*frames.motor_command(CODEC, tau, n, n % 16, enabled=True), 0.0)
        p._effective_tau(0.0)
        assert abs(p.tau_m) <= 31.0
    assert p.torque_limit_violations == 2 and p.tau_m == pytest.approx(30.5)


def test_a_profile_whose_controller_may_exceed_the_actuator_is_refused():
    with pytest.raises(ConfigError, match=r"controller\.tau_max.*rig\.tau_limit_nm"):
        load_profile("step", ["rig.tau_limit_nm=20.0"])


# ------------------------------------------------------------------ 9. parameters keep the protections on
@pytest.mark.parametrize("name, value", [
    ("E2E_MAX_DELTA", 15.0), ("E2E_MAX_DELTA", 4.0), ("SETPOINT_TIMEOUT", 10.0), ("ENCODER_TIMEOUT", 10.0),
    ("SETPOINT_TIMEOUT", 2.5), ("COUNTS_PER_REV", 257.0), ("COUNTS_PER_REV", 3000.0), ("COUNTS_PER_REV", 512.0),
])
def test_parameters_that_switch_a_protection_off_are_refused(name, value):
    """Before: E2E_MAX_DELTA=15, timeouts up to 10 s and COUNTS_PER_REV=257 were all acknowledged OK."""
    assert check_param(name, value) is None
    b = Bench()
    assert b.param(0.0, name, value).result == "OUT_OF_RANGE"


@pytest.mark.parametrize("name, value", [("E2E_MAX_DELTA", 3.0), ("SETPOINT_TIMEOUT", 2.0),
                                         ("COUNTS_PER_REV", 2.0**14), ("COUNTS_PER_REV", 1024.0)])
def test_the_documented_maxima_are_accepted(name, value):
    assert Bench().param(0.0, name, value).result == "OK"


@pytest.mark.parametrize("setting, field", [
    ("timeouts.setpoint_s=10", "timeouts.setpoint_s"), ("timeouts.encoder_s=3", "timeouts.encoder_s"),
    ("rig.encoders.counts_per_rev=257", "rig.encoders.counts_per_rev"),
    ("rig.encoders.counts_per_rev=3000", "rig.encoders.counts_per_rev"),
])
def test_profiles_cannot_ask_for_what_the_driver_refuses(setting, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        load_profile("step", [setting])


def test_every_max_timeout_param_is_bounded():
    for name in ("SETPOINT_TIMEOUT", "ENCODER_TIMEOUT"):
        assert PARAMS[name].hi <= 2.0
    assert PARAMS["E2E_MAX_DELTA"].hi <= 3
    assert not math.isinf(PARAMS["SETPOINT_TIMEOUT"].hi)


# ------------------------------------------------------------------ 10. a new bench takes over
def test_a_second_bench_session_takes_over_a_disabled_driver():
    """Before: a second ``bench run --attach`` restarted its counters at 0 and its ENABLE was refused
    as out of sequence, so repeat runs against a real driver failed."""
    b = enabled(tau_d=1.0)
    for k in range(7):
        b.ctl(0.001 * k, "NOP")  # the first bench's sequence moves on
    b.ctl(0.01, "DISABLE")
    first = b.session
    second = b.open(0.02, tag=4242)  # a new bench: its sequences start again
    assert second != first
    b.sp(0.02, 2.0)
    b.enc(0.02)
    b.ctl(0.02, "ENABLE")
    assert b.d.state == ENABLED
    assert command_of(b.enc(0.02 + DT)).tau_m_nm > 0.0


def test_a_new_session_clears_a_latched_fault_only_with_its_own_clear_fault():
    b = enabled()
    b.ctl(0.001, "ESTOP")
    b.open(0.01, tag=77)  # allowed in FAULT: a bench that died left it so
    assert b.d.state == FAULT
    b.ctl(0.02, "CLEAR_FAULT")
    assert b.d.state == DISABLED
