"""DriverCore at its edges, frames in and frames out: the rate estimate it feeds the controller, the
command's flags and node, the watchdogs at their exact timeouts, staleness of queued frames, sequence
jumps, lockstep release, the realtime extrapolation cap, Q parameters, shutdown, and what it counts.

(Main behaviour: tests/test_driver_core.py, tests/test_safety_rules.py, tests/test_feedforward.py.
These pin the edges mutation testing found unchecked: docs/mutation.md.)"""

from __future__ import annotations

import math

import pytest

from bench.control import PdDobTorque, RateEstimator, ResClfQp, theta_delta_from_counts
from bench.driver.core import DISABLED, ENABLED, FAULT, FRESH_SLACK_S, DriverConfig, DriverCore
from bench.protocol import Codec, frames
from test_driver_core import CPR, DT, Bench, command_of, counts_for, enabled_bench, flip, no_command

CODEC = Codec.load()
ID_TEL = CODEC.frame_id("DriverTelemetry", 1)
ID_HB = CODEC.frame_id("Heartbeat", 1)


def qp(cfg: DriverConfig = DriverConfig(), q=None) -> ResClfQp:
    return ResClfQp(J=cfg.J_kgm2, b=cfg.b_nms, k=cfg.k_nm_per_rad, eps=1.0 / cfg.eps_inv, tau_max=cfg.tau_max, Q=q)


def theta_of(theta: float) -> float:
    """The deflection the driver reads for a commanded one (encoder quantisation)."""
    return theta_delta_from_counts(*counts_for(theta), CPR)


def telemetry(out) -> frames.DriverTelemetryFrame:
    tel = [d for fid, d in out if fid == ID_TEL]
    assert len(tel) == 1, out
    return frames.parse_driver_telemetry(CODEC, tel[0])


# ------------------------------------------------------------------ what the controller is fed
def test_command_follows_the_rate_estimate_of_the_measured_deflection():
    b = enabled_bench(tau_d=1.0)  # answered one encoder frame at theta 0
    est = RateEstimator(DT, b.d.cfg.rate_cutoff_hz)
    est.update(theta_of(0.0))
    for n, th in enumerate((0.001, 0.003, 0.004, 0.004), start=1):
        theta = theta_of(th)
        got = command_of(b.enc(n * DT, theta=th)).tau_m_nm
        want = qp().solve(theta, est.update(theta), 1.0).tau_m
        assert got == pytest.approx(want, abs=1e-3)


def test_lost_encoder_frames_advance_the_rate_estimate_by_the_real_interval():
    b = enabled_bench(tau_d=1.0)
    est = RateEstimator(DT, b.d.cfg.rate_cutoff_hz)
    est.update(theta_of(0.0))
    b.seq += 2  # ticks 1 and 2 never arrive: this frame is tick 3
    theta = theta_of(0.002)
    got = command_of(b.enc(3 * DT, theta=0.002)).tau_m_nm
    one_step = RateEstimator(DT, b.d.cfg.rate_cutoff_hz)
    one_step.update(theta_of(0.0))
    assert got == pytest.approx(qp().solve(theta, est.update(theta, steps=3), 1.0).tau_m, abs=1e-3)
    assert got != pytest.approx(qp().solve(theta, one_step.update(theta), 1.0).tau_m, abs=1e-3)


def test_without_a_setpoint_the_command_is_zero_and_not_active_but_telemetry_is_the_real_clf():
    cfg = DriverConfig(telemetry_decimation=1)
    b = Bench(cfg)
    theta = theta_of(0.01)  # 3 N m of spring torque against no setpoint
    out = b.enc(0.0, theta=0.01)
    cmd, tel = command_of(out), telemetry(out)
    assert (cmd.tau_m_nm, cmd.active, cmd.saturated, cmd.enabled) == (0.0, False, False, False)
    assert tel.v == pytest.approx(qp(cfg).solve(theta, 0.0, 0.0, 0.0).V, rel=1e-6)
    assert tel.tau_s_nm == pytest.approx(300.0 * theta, abs=5e-4)


def test_telemetry_v_is_the_clf_value_and_tau_s_is_clipped_to_the_frame():
    cfg = DriverConfig(telemetry_decimation=1)
    b = enabled_bench(tau_d=1.0, config=cfg)
    theta = theta_of(0.2)  # 60 N m of spring torque: beyond the TauS field
    out = b.enc(DT, theta=0.2)
    tel = telemetry(out)
    est = RateEstimator(DT)
    est.update(theta_of(0.0))
    assert tel.v == pytest.approx(qp(cfg).solve(theta, est.update(theta), 1.0).V, rel=1e-6)
    assert tel.tau_s_nm == pytest.approx(32.767)
    assert telemetry(b.enc(2 * DT, theta=-0.2)).tau_s_nm == pytest.approx(-32.768)


def test_active_and_saturated_flags_travel_in_the_command_both_ways():
    b = enabled_bench(tau_d=25.0)
    cmd = command_of(b.enc(DT))
    assert cmd.active and cmd.saturated and cmd.tau_m_nm == pytest.approx(30.0)
    b = enabled_bench(tau_d=-25.0)
    cmd = command_of(b.enc(DT))
    assert cmd.active and cmd.saturated and cmd.tau_m_nm == pytest.approx(-30.0)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_command_is_clipped_to_what_the_frame_carries_within_tau_max(sign):
    cfg = DriverConfig(tau_max=1.0007)  # the frame's 1 mN m steps: at most 1.000 N m
    cmd = command_of(enabled_bench(tau_d=sign * 1.0, config=cfg).enc(DT))
    assert cmd.tau_m_nm == pytest.approx(sign * 1.0) and cmd.saturated


def test_without_a_setpoint_feedforward_tracks_zero_and_its_rate():
    cfg = DriverConfig(telemetry_decimation=1, feedforward=True)
    theta = theta_of(0.01)
    tel = telemetry(Bench(cfg).enc(0.0, theta=0.01))
    assert tel.v == pytest.approx(qp(cfg).solve(theta, 0.0, 0.0, 0.0, 0.0).V, rel=1e-6)


def test_a_driver_of_another_node_answers_on_its_own_ids():
    cfg = DriverConfig(node_id=3, telemetry_decimation=1)
    d = DriverCore(CODEC, cfg)
    out = d.on_frame(*frames.encoder_feedback(CODEC, 0, 0, 0, 0, node_id=3), 0.0)
    assert sorted(fid for fid, _ in out) == sorted([CODEC.frame_id("MotorCommand", 3), CODEC.frame_id("DriverTelemetry", 3)])
    assert d.on_frame(*frames.encoder_feedback(CODEC, 1, 0, 0, 1, node_id=1), 0.0) == []
    assert d.foreign_frames == 1


# ------------------------------------------------------------------ watchdogs at their timeouts
def test_setpoint_exactly_at_its_timeout_is_still_fresh():
    b = enabled_bench(tau_d=1.0, config=DriverConfig(encoder_timeout_s=1.0))  # setpoint at t = 0
    limit = b.d.cfg.setpoint_timeout_s + FRESH_SLACK_S
    b.d.poll(limit)
    assert b.d.state == ENABLED
    b.d.poll(limit + 1e-6)
    assert (b.d.state, b.d.fault_code) == (FAULT, "SETPOINT_TIMEOUT")


@pytest.mark.parametrize("late", [0.0, FRESH_SLACK_S])
def test_encoder_exactly_at_its_timeout_is_still_fresh(late):
    b = enabled_bench(tau_d=1.0, config=DriverConfig(setpoint_timeout_s=1.0))
    t = b.d.cfg.encoder_timeout_s + late
    b.d.poll(t)
    assert b.d.state == ENABLED
    t_fault = b.d.cfg.encoder_timeout_s + FRESH_SLACK_S + 1e-6
    b.d.poll(t_fault)
    assert (b.d.state, b.d.fault_code) == (FAULT, "ENCODER_TIMEOUT")
    assert b.d.events[-1] == (t_fault, "fault", {"code": "ENCODER_TIMEOUT", "previous": ENABLED})


def test_fault_is_recorded_once_with_its_time_code_and_previous_state():
    b = enabled_bench(tau_d=1.0)
    t = 0.01
    b.d.poll(t)
    assert b.d.events[-1] == (t, "fault", {"code": "SETPOINT_TIMEOUT", "previous": ENABLED})
    n = len(b.d.events)
    b.ctl(0.02, "ESTOP")  # already in FAULT: the code changes, no second fault event
    assert b.d.fault_code == "ESTOP" and len(b.d.events) == n
    assert [e for e in b.d.events if e[1] == "fault"] == [(t, "fault", {"code": "SETPOINT_TIMEOUT", "previous": ENABLED})]


def test_a_valid_setpoint_after_an_invalid_one_makes_the_fault_a_timeout():
    for invalid_t, valid_t, code in ((0.001, 0.002, "SETPOINT_TIMEOUT"), (0.002, 0.002, "SETPOINT_TIMEOUT"),
                                     (0.003, 0.002, "SETPOINT_INVALID")):
        b = enabled_bench(tau_d=1.0)
        b.sp(min(invalid_t, valid_t), 31.0 if invalid_t <= valid_t else 1.0)
        b.sp(max(invalid_t, valid_t), 1.0 if invalid_t <= valid_t else 31.0)
        b.d.poll(0.1)
        assert b.d.fault_code == code, (invalid_t, valid_t)


# ------------------------------------------------------------------ frames that waited too long
def test_an_encoder_frame_queued_beyond_its_timeout_is_not_used():
    b = enabled_bench(tau_d=1.0, config=DriverConfig(setpoint_timeout_s=1.0, encoder_timeout_s=0.01))
    before = b.d.rejected_frames
    assert no_command(b.send(b.enc_frame(), 0.005, received_s=0.005 - 0.011))
    assert b.d.rejected_frames == before + 1
    assert command_of(b.send(b.enc_frame(), 0.006, received_s=0.0059)).enabled  # fresh again


def test_a_setpoint_queued_beyond_its_timeout_is_not_used():
    b = enabled_bench(tau_d=1.0, config=DriverConfig(setpoint_timeout_s=0.01))
    b.send(b.sp_frame(5.0), 0.005, received_s=0.005 - 0.011)
    cmd = command_of(b.enc(DT))
    assert cmd.tau_m_nm == pytest.approx(command_of(enabled_bench(tau_d=1.0).enc(DT)).tau_m_nm, abs=1e-9)


def test_late_cycles_count_frames_processed_more_than_a_period_after_receipt():
    b = enabled_bench(tau_d=1.0)
    b.send(b.enc_frame(), 1 * DT, received_s=0.0)  # exactly one period: on time
    assert b.d.late_cycles == 0
    b.send(b.enc_frame(), 2 * DT + 1.5 * DT, received_s=2 * DT)
    b.send(b.enc_frame(), 3 * DT + 1.5 * DT, received_s=3 * DT)
    assert b.d.late_cycles == 2
    b.send(b.enc_frame(), 1.0, received_s=1.0)  # processed as it arrived
    assert b.d.late_cycles == 2


# ------------------------------------------------------------------ tick sequence
def test_encoder_seq_half_the_sequence_space_ahead_is_taken_as_old():
    b = enabled_bench(tau_d=1.0, config=DriverConfig(setpoint_timeout_s=1.0, encoder_timeout_s=1.0))
    last = b.seq - 1  # the tick answered last
    assert no_command(b.send(b.enc_frame(seq=(last + 0x8000) & 0xFFFF), DT))
    assert b.d.bad_sequence == 1
    assert command_of(b.send(b.enc_frame(seq=(last + 0x7FFF) & 0xFFFF), 2 * DT)).echo_seq == (last + 0x7FFF) & 0xFFFF


# ------------------------------------------------------------------ no session
def test_setpoints_and_params_without_a_session_are_refused_and_counted():
    b = Bench(open_session=False)
    assert b.sp(0.0, 1.0) == [] and b.sp(0.0, 1.0) == []
    assert b.d.control_rejected == 2
    ack = b.param(0.0, "EPS_INV", 800.0)
    assert ack.result == "BAD_FRAME" and b.d.cfg.eps_inv == 900.0 and b.d.param_rejected == 1


def test_a_short_param_frame_is_refused_without_an_answer():
    b = Bench()
    for _ in range(2):
        fid, data = b.par_frame("EPS_INV", 800.0)
        assert b.d.on_frame(fid, data[:7], 0.0) == []
    assert b.d.param_rejected == 2
    assert b.param(0.0, "EPS_INV", 800.0).result == "OK"  # the next genuine frame is taken


# ------------------------------------------------------------------ setpoint edges
def test_a_setpoint_of_exactly_tau_max_is_used_and_one_above_is_counted_once():
    b = enabled_bench(tau_d=30.0)
    assert command_of(b.enc(DT)).tau_m_nm == pytest.approx(30.0)
    b.sp(DT, 30.001)
    assert b.d.invalid_setpoints == 1


def test_lockstep_period_1_answers_each_tick_after_its_own_setpoint():
    b = Bench()
    b.param(0.0, "LOCKSTEP_PERIOD", 1.0)
    b.ctl(0.0, "ENABLE")
    for n in range(4):
        assert b.enc(n * DT) == []
        assert command_of(b.sp(n * DT, 1.0 + n)).echo_seq == n


def test_lockstep_after_lost_ticks_waits_for_the_setpoint_of_the_tick_it_holds():
    b = Bench()
    b.param(0.0, "LOCKSTEP_PERIOD", 5.0)
    b.ctl(0.0, "ENABLE")
    b.sp(0.0, 1.0)
    for n in range(5):
        command_of(b.enc(n * DT))
    b.seq += 5  # ticks 5..9 lost: this frame is tick 10, period 2
    assert b.enc(10 * DT) == []
    assert b.sp(10 * DT, 2.0) == []  # setpoint 1: not the one tick 10 needs
    assert command_of(b.sp(10 * DT, 3.0)).echo_seq == 10


def test_lockstep_releases_held_ticks_period_after_period_with_their_own_rate():
    cfg = DriverConfig(lockstep_period_ticks=2, feedforward=False)
    b = Bench(cfg)
    b.ctl(0.0, "ENABLE")
    est = RateEstimator(DT)
    got = []
    for n in range(8):
        th = 0.00005 * n * n
        theta = theta_of(th)
        rate = est.update(theta)
        out = b.enc(n * DT, theta=th)
        if n % 2 == 0:
            assert out == []
            out = b.sp(n * DT, 0.3)
        got.append(command_of(out).tau_m_nm)
        assert got[-1] == pytest.approx(qp(cfg).solve(theta, rate, 0.3).tau_m, abs=1e-3)
    assert len({g for g in got if 0.0 < abs(g) < 30.0}) >= 3  # active, unsaturated: they depend on the rate


def test_lockstep_with_frames_in_either_order_from_tick_to_tick():
    """A tick released by its setpoint, then a setpoint that comes before its tick: nothing held then."""
    b = Bench(DriverConfig(lockstep_period_ticks=2))
    b.ctl(0.0, "ENABLE")
    assert b.enc(0.0) == []
    assert command_of(b.sp(0.0, 1.0)).echo_seq == 0  # released
    assert command_of(b.enc(DT)).echo_seq == 1
    assert b.sp(2 * DT, 2.0) == []  # setpoint first: no tick is waiting
    assert command_of(b.enc(2 * DT)).echo_seq == 2


def test_lockstep_period_1_after_a_lost_tick_waits_for_that_ticks_setpoint():
    b = Bench(DriverConfig(lockstep_period_ticks=1))
    b.ctl(0.0, "ENABLE")
    for n in range(2):
        b.sp(n * DT, 1.0)
        command_of(b.enc(n * DT))
    b.seq += 1  # tick 2 lost: this frame is tick 3
    assert b.enc(3 * DT) == []
    assert b.sp(3 * DT, 2.0) == []  # setpoint 2: tick 3 needs setpoint 3
    assert command_of(b.sp(3 * DT, 3.0)).echo_seq == 3


def _ff_feed(first_sp_tick: int, second_sp_tick: int, n_ticks: int) -> list[float]:
    """Realtime feedforward driver (no lockstep): setpoint 1 at ``first_sp_tick``, 2 at ``second_sp_tick``."""
    b = Bench(DriverConfig(feedforward=True, setpoint_timeout_s=1.0, encoder_timeout_s=1.0))
    b.enc(0.0)
    b.ctl(0.0, "ENABLE")
    out = []
    for n in range(1, n_ticks):
        if n in (first_sp_tick, second_sp_tick):
            b.sp(n * DT, 1.0, 10.0, 1000.0)
        cmd = b.enc(n * DT)
        out.append(command_of(cmd).tau_m_nm if n >= first_sp_tick else None)
    return out


def _ff_expected(age: int) -> float:
    s = age * DT
    return round(qp().solve(0.0, 0.0, 1.0 + s * (10.0 + 0.5 * s * 1000.0), 10.0 + s * 1000.0, 1000.0).tau_m, 3)


def test_realtime_extrapolation_waits_for_a_second_setpoint_even_when_the_first_comes_late():
    got = _ff_feed(3, 100, 9)[2:]  # the first setpoint at tick 3, no second one
    assert got == pytest.approx([_ff_expected(0)] * len(got), abs=1e-9)


def test_realtime_extrapolation_is_capped_at_the_interval_between_the_last_two_setpoints():
    got = _ff_feed(2, 7, 16)[6:]  # setpoints at ticks 2 and 7: interval 5; then the stream stalls
    assert got == pytest.approx([_ff_expected(a) for a in (0, 1, 2, 3, 4, 5, 5, 5, 5)], abs=1e-9)


def test_two_setpoints_in_one_tick_give_no_extrapolation():
    b = Bench(DriverConfig(feedforward=True, setpoint_timeout_s=1.0, encoder_timeout_s=1.0))
    b.enc(0.0)
    b.ctl(0.0, "ENABLE")
    b.enc(DT)
    b.sp(2 * DT, 1.0, 10.0, 1000.0)
    b.sp(2 * DT, 1.0, 10.0, 1000.0)
    got = [command_of(b.enc(n * DT)).tau_m_nm for n in range(2, 6)]
    assert got == pytest.approx([_ff_expected(0)] * 4, abs=1e-9)


# ------------------------------------------------------------------ parameters
def test_refused_params_are_counted_logged_and_echo_a_finite_request_value():
    from test_driver_core import forged_param

    b = Bench()
    for k, value in enumerate((math.nan, math.inf)):  # replayed sequence numbers: BAD_FRAME
        out = b.d.on_frame(*forged_param("EPS_INV", value, 0, b.session), 0.0)
        ack = frames.parse_param_ack(CODEC, out[0][1])
        assert (ack.result, ack.value) == ("BAD_FRAME" if k else "OUT_OF_RANGE", 0.0 if k else 900.0)
    assert b.d.param_rejected == 1
    fid, data = frames.param_set(CODEC, 200, 1.0, 5, session=b.session)
    raw = bytearray(data)
    raw[4:8] = bytes((0, 0, 0xC0, 0x7F))  # NaN
    raw[0] = CODEC.compute_crc("ParamSet", bytes(raw), 1, b.session)
    ack = frames.parse_param_ack(CODEC, b.d.on_frame(fid, bytes(raw), 0.1)[0][1])
    assert (ack.result, ack.value) == ("UNKNOWN_PARAM", 0.0)
    t_ev, kind, detail = b.d.events[-1]
    assert (t_ev, kind, detail["param"], detail["result"]) == (0.1, "param_refused", 200, "UNKNOWN_PARAM")
    assert math.isnan(detail["value"])
    n = len(b.d.events)
    b.c_par = 6  # after the forged frame's sequence number 5
    assert b.param(0.2, "EPS_INV", 800.0).result == "OK"
    assert len(b.d.events) == n  # an accepted parameter is not logged as refused


def test_q_parameters_change_the_controller_and_are_echoed():
    b = Bench()
    for name, v in (("Q11", 2.0), ("Q12", 0.5), ("Q22", 3.0)):
        ack = b.param(0.0, name, v)
        assert (ack.result, ack.value) == ("OK", v)
    assert b.d.cfg.Q == (2.0, 0.5, 3.0)
    b.sp(0.0, 2.0)
    b.enc(0.0)
    b.ctl(0.0, "ENABLE")
    theta = theta_of(0.002)
    got = command_of(b.enc(DT, theta=0.002)).tau_m_nm
    est = RateEstimator(DT)
    est.update(0.0)
    want = qp(q=[[2.0, 0.5], [0.5, 3.0]]).solve(theta, est.update(theta), 2.0).tau_m
    assert got == pytest.approx(want, abs=1e-3)
    ident = RateEstimator(DT)
    ident.update(0.0)
    assert got != pytest.approx(qp().solve(theta, ident.update(theta), 2.0).tau_m, abs=1e-3)


def test_a_q_that_is_not_positive_definite_is_refused_and_the_old_one_kept():
    b = Bench()
    ack = b.param(0.0, "Q12", 2.0)  # with Q11 = Q22 = 1: not positive definite
    assert (ack.result, ack.value) == ("OUT_OF_RANGE", 0.0)
    assert b.d.cfg.Q == (1.0, 0.0, 1.0)
    assert b.param(0.0, "EPS_INV", 800.0).result == "OK"  # the driver still takes parameters
    b.sp(0.0, 1.0)
    b.ctl(0.0, "ENABLE")
    assert command_of(b.enc(0.0)).enabled


# ------------------------------------------------------------------ shutdown
def test_shutdown_leaves_enabled_forgets_the_setpoint_and_says_so():
    b = enabled_bench(tau_d=5.0)
    out = b.d.shutdown(0.5)
    assert [fid for fid, _ in out] == [ID_HB]
    assert frames.parse_heartbeat(CODEC, out[0][1]).state == DISABLED
    assert b.d.state == DISABLED and b.d.events[-1] == (0.5, "disabled", {"reason": "shutdown"})
    cmd = command_of(b.enc(0.5))
    assert (cmd.tau_m_nm, cmd.enabled) == (0.0, False)
    b.ctl(0.5, "ENABLE")  # re-enabled with no fresh setpoint: the old 5 N m is not resumed
    assert command_of(b.enc(0.5 + DT)).tau_m_nm == 0.0


@pytest.mark.parametrize("state", [DISABLED, FAULT])
def test_shutdown_keeps_a_disabled_or_faulted_driver_as_it_is(state):
    b = Bench()
    if state == FAULT:
        b.ctl(0.0, "ESTOP")
    n = len(b.d.events)
    out = b.d.shutdown(0.1)
    hb = frames.parse_heartbeat(CODEC, out[0][1])
    assert hb.state == state and b.d.state == state and len(b.d.events) == n
    assert b.d.poll(0.1 + b.d.cfg.heartbeat_period_s - 1e-6) == []  # the shutdown heartbeat was the last


def test_param_acks_of_another_node_are_bound_to_its_session():
    d = DriverCore(CODEC, DriverConfig(node_id=3))
    out = d.on_frame(*frames.driver_control(CODEC, "OPEN_SESSION", 0, node_id=3, session=9), 0.0)
    session = frames.parse_session_grant(CODEC, out[0][1]).session
    fid, data = d.on_frame(*frames.param_set(CODEC, "EPS_INV", 800.0, 0, node_id=3, session=session), 0.0)[0]
    assert fid == CODEC.frame_id("ParamAck", 3)
    assert CODEC.check_e2e("ParamAck", data, 3, session) and not CODEC.check_e2e("ParamAck", data, 3, 0)
    assert frames.parse_param_ack(CODEC, data).result == "OK"


def test_integer_params_must_be_integral():
    b = Bench()
    assert b.param(0.0, "E2E_MAX_DELTA", 1.5).result == "OUT_OF_RANGE"
    assert b.param(0.0, "E2E_MAX_DELTA", 3.0).result == "OK" and b.d.cfg.e2e_max_delta == 3


def test_short_control_frames_are_each_counted():
    b = Bench()
    fid, data = b.ctl_frame("NOP")
    for _ in range(2):
        assert b.d.on_frame(fid, data[:7], 0.0) == []
    assert b.d.control_rejected == 2


# ------------------------------------------------------------------ the state machine's log and counters
def test_state_machine_events_are_logged_with_their_times_and_details():
    b = Bench()
    n0 = len(b.d.events)
    b.ctl(0.001, "ENABLE")
    b.ctl(0.002, "ENABLE")
    b.ctl(0.003, "DISABLE")
    b.ctl(0.004, "ESTOP")
    clear = b.ctl_frame("CLEAR_FAULT")
    b.send(clear, 0.005)
    b.send(clear, 0.006)  # the same frame again: a replay
    _fid, data = clear
    seq = frames.parse_driver_control(CODEC, data).seq
    assert b.d.events[n0:] == [
        (0.001, "enabled", {}),
        (0.002, "enable_refused", {"state": ENABLED, "fault": "NONE"}),
        (0.003, "disabled", {}),
        (0.004, "fault", {"code": "ESTOP", "previous": DISABLED}),
        (0.005, "fault_cleared", {"fault": "ESTOP"}),
        (0.006, "control_refused", {"command": "CLEAR_FAULT", "session": b.session, "seq": seq}),
    ]
    assert b.d.control_rejected == 1


def test_clear_refused_is_logged_while_the_cause_persists():
    b = enabled_bench(tau_d=1.0, config=DriverConfig(encoder_timeout_s=1.0))
    b.d.poll(0.1)  # SETPOINT_TIMEOUT
    b.ctl(0.2, "CLEAR_FAULT")
    assert b.d.events[-1] == (0.2, "clear_refused", {"fault": "SETPOINT_TIMEOUT"}) and b.d.state == FAULT


def test_setpoint_invalid_clears_only_after_a_fresh_setpoint():
    b = enabled_bench(tau_d=1.0, config=DriverConfig(encoder_timeout_s=1.0))
    b.sp(0.001, 31.0)
    b.d.poll(0.1)
    assert b.d.fault_code == "SETPOINT_INVALID"
    b.ctl(0.2, "CLEAR_FAULT")
    assert b.d.state == FAULT
    b.sp(0.2, 1.0)
    b.ctl(0.2, "CLEAR_FAULT")
    assert (b.d.state, b.d.fault_code) == (DISABLED, "NONE")


def test_only_clear_fault_leaves_fault():
    b = Bench()
    b.ctl(0.0, "ESTOP")
    for cmd in ("NOP", "ENABLE"):
        b.ctl(0.001, cmd)
        assert (b.d.state, b.d.fault_code) == (FAULT, "ESTOP"), cmd


def test_enable_without_a_session_is_refused():
    b = Bench(open_session=False)
    b.ctl(0.0, "ENABLE")
    assert b.d.state == DISABLED and b.d.control_rejected == 1


def test_enable_needs_a_sequence_number_above_every_accepted_one():
    b = Bench()
    b.ctl(0.0, "ENABLE")
    b.ctl(0.001, "DISABLE")  # seq 2 accepted
    b.c_ctl = 2
    b.ctl(0.002, "ENABLE")  # seq 2 again: a replay
    assert b.d.state == DISABLED and b.d.control_rejected == 1
    b.ctl(0.003, "ENABLE")  # seq 3
    assert b.d.state == ENABLED


def test_enable_keeps_the_encoder_watchdog_of_a_fresh_stream_running():
    b = Bench(DriverConfig(setpoint_timeout_s=1.0))
    b.enc(0.0)
    b.ctl(0.0004, "ENABLE")  # the encoder frame of t = 0 is still fresh: its watchdog goes on from 0
    b.d.poll(b.d.cfg.encoder_timeout_s + FRESH_SLACK_S + 1e-5)
    assert (b.d.state, b.d.fault_code) == (FAULT, "ENCODER_TIMEOUT")
    b = Bench(DriverConfig(setpoint_timeout_s=1.0))
    b.ctl(0.5, "ENABLE")  # no encoder stream yet: the watchdog starts at ENABLE
    b.d.poll(0.5 + b.d.cfg.encoder_timeout_s)
    assert b.d.state == ENABLED


def test_refused_control_frames_are_each_counted():
    b = Bench()
    other = frames.driver_control(CODEC, "ENABLE", 5, node_id=1, session=b.session + 1)  # another session
    wrong_node = CODEC.encode("DriverControl", {"TargetNode": 2, "Command": "ESTOP", "Session": b.session, "Seq": 6},
                              1, 6, b.session)  # genuine on node 1's ID, for node 2
    stop_other = frames.driver_control(CODEC, "ESTOP", 7, node_id=1, session=b.session + 1)
    for frame in (other, other, wrong_node, wrong_node, stop_other, stop_other):
        b.send(frame, 0.0)
    assert b.d.control_rejected == 6 and b.d.state == DISABLED
    fid, data = frames.driver_control(CODEC, "NOP", 8, session=b.session)
    bad = bytearray(data)
    bad[2] = 9  # a Command outside the value table, CRC recomputed
    bad[0] = CODEC.compute_crc("DriverControl", bytes(bad), 1, b.session)
    for _ in range(2):
        assert b.d.on_frame(fid, bytes(bad), 0.0) == []
    assert b.d.decode_errors == 2


# ------------------------------------------------------------------ the law as the driver runs it
def test_after_disable_a_feedforward_driver_extrapolates_no_setpoint_at_all():
    # setpoints 5 ticks apart (the realtime extrapolation may reach 5 ticks), then DISABLE forgets the
    # setpoint: at rest at theta 0 the CLF of "no setpoint" is exactly 0 however long since the last one
    b = enabled_bench(tau_d=1.0, config=DriverConfig(feedforward=True, telemetry_decimation=1))
    for n in range(1, 6):
        b.enc(n * DT)
    b.sp(5 * DT, 1.0, 50.0, 2000.0)
    b.ctl(5 * DT, "DISABLE")
    for n in range(6, 12):
        out = b.enc(n * DT)
        assert (command_of(out).tau_m_nm, telemetry(out).v) == (0.0, 0.0), n


def test_a_pd_dob_driver_feeds_its_observer_the_command_it_sent():
    cfg = DriverConfig(controller_kind=2, telemetry_decimation=1)
    ref = PdDobTorque(cfg.J_kgm2, cfg.b_nms, cfg.k_nm_per_rad, cfg.pd_kp, cfg.pd_kd, cfg.tau_max, cfg.dob_cutoff_hz, DT)
    est = RateEstimator(DT, cfg.rate_cutoff_hz)
    b = Bench(cfg)
    for n in range(24):
        if n == 12:
            b.ctl(n * DT, "ENABLE")  # before it the driver holds zero torque: the observer is told 0
        th = 0.0002 * n
        theta = theta_of(th)
        want = ref.solve(theta, est.update(theta), 2.0)
        sent = want.tau_m if n >= 12 else 0.0
        ref.applied(sent)
        b.sp(n * DT, 2.0)
        got = command_of(b.enc(n * DT, theta=th)).tau_m_nm
        assert got == pytest.approx(sent, abs=1e-3), n


def test_every_param_frame_refused_as_bad_is_counted():
    b = Bench()
    for k in range(3):
        fid, data = b.par_frame("EPS_INV", 500.0)
        ack = frames.parse_param_ack(CODEC, b.d.on_frame(fid, flip(data, 0), 0.0)[0][1])
        assert ack.result == "BAD_FRAME" and b.d.param_rejected == k + 1
    assert b.heartbeat(0.0).rejected_frames == 3


def test_every_session_request_refused_while_enabled_is_counted_logged_and_answered_with_a_heartbeat():
    b = enabled_bench(tau_d=1.0)
    before = b.d.control_rejected
    for k in range(3):
        t = 0.015 + k * 1e-3
        out = b.send(frames.driver_control(CODEC, "OPEN_SESSION", 0, node_id=1, session=40 + k), t)
        assert [fid for fid, _ in out] == [ID_HB] and frames.parse_heartbeat(CODEC, out[0][1]).state == ENABLED
        assert b.d.control_rejected == before + k + 1
        assert b.d.events[-1] == (t, "session_refused", {"state": ENABLED})
    assert b.d.poll(0.025) == []  # the last heartbeat went out at 0.017: the next is due at 0.037


# ------------------------------------------------------------------ sessions and node ids
@pytest.mark.parametrize("first, grants", [
    (0x5EA1, [0x5EA1, 0x5EA2, 0x5EA3]),
    (0x12FF, [0x12FF, 0x1301, 0x1302]),  # a low byte of 0 means "no session": skipped
    (0x1200, [0x1201, 0x1202, 0x1203]),
    (0xFFFF, [0xFFFF, 0x0001, 0x0002]),  # modulo 2^16, and 0x0000 skipped
    (0x10005, [0x0005, 0x0006, 0x0007]),
])
def test_sessions_are_granted_from_first_session_on_skipping_a_zero_low_byte(first, grants):
    b = Bench(DriverConfig(first_session=first), open_session=False)
    got = [b.open(0.001 * k, tag=10 + k) for k in range(3)]
    assert got == grants
    opened = [ev for ev in b.d.events if ev[1] == "session_opened"]
    assert opened == [(0.001 * k, "session_opened", {"session": s, "request_tag": 10 + k}) for k, s in enumerate(grants)]


def test_a_driver_of_another_node_grants_and_beats_on_its_ids_and_ignores_its_own_frames():
    d = DriverCore(CODEC, DriverConfig(node_id=3))
    out = d.on_frame(*frames.driver_control(CODEC, "OPEN_SESSION", 0, node_id=3, session=9), 0.0)
    assert [fid for fid, _ in out] == [CODEC.frame_id("SessionGrant", 3), CODEC.frame_id("Heartbeat", 3)]
    assert frames.parse_session_grant(CODEC, out[0][1]).request_tag == 9
    for name in ("MotorCommand", "ParamAck", "DriverTelemetry", "Heartbeat"):  # its own, seen on the bus
        assert d.on_frame(CODEC.frame_id(name, 3), bytes(8), 0.0) == []
    assert d.foreign_frames == 0
    d.on_frame(CODEC.frame_id("MotorCommand", 1), bytes(8), 0.0)  # another driver's
    assert d.foreign_frames == 1


def test_in_lockstep_a_driver_without_a_session_answers_no_encoder_frame():
    b = Bench(DriverConfig(lockstep_period_ticks=5), open_session=False)
    assert all(b.enc(n * DT) == [] for n in range(7))  # no setpoint can arrive: every tick waits
    b.open(7 * DT)
    b.sp(7 * DT, 1.0)
    assert command_of(b.enc(8 * DT)).echo_seq == 7  # positive control: with its setpoint it answers


def test_the_driver_exposes_the_controller_and_estimator_it_runs():
    d = DriverCore(CODEC, DriverConfig(controller_kind=2))
    assert isinstance(d.controller, PdDobTorque) and d.controller is d.law.ctrl
    assert isinstance(d.estimator, RateEstimator) and d.estimator is d.law.estimator


def test_a_driver_of_another_node_takes_the_setpoints_of_its_node():
    d = DriverCore(CODEC, DriverConfig(node_id=3))
    out = d.on_frame(*frames.driver_control(CODEC, "OPEN_SESSION", 0, node_id=3, session=9), 0.0)
    session = frames.parse_session_grant(CODEC, out[0][1]).session
    d.on_frame(*frames.torque_setpoint(CODEC, 2.0, 0.0, 0.0, 0, node_id=3, session=session), 0.0)
    d.on_frame(*frames.encoder_feedback(CODEC, 0, 0, 0, 0, node_id=3), 0.0)
    d.on_frame(*frames.driver_control(CODEC, "ENABLE", 1, node_id=3, session=session), 0.0)
    out = d.on_frame(*frames.encoder_feedback(CODEC, 1, 0, 0, 1, node_id=3), DT)
    cmd = frames.parse_motor_command(CODEC, [b for fid, b in out if fid == CODEC.frame_id("MotorCommand", 3)][0])
    assert d.rejected_frames == 0 and cmd.enabled and cmd.active
    assert cmd.tau_m_nm == pytest.approx(qp().solve(0.0, 0.0, 2.0).tau_m, abs=1e-3)
