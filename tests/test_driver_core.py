"""DriverCore: state machine, E2E checks, watchdogs, ParamSet/Ack, RES-CLF QP, heartbeat, telemetry.

Every frame is built with the real DBC codec (``bench.protocol.frames``); faults are injected by
editing bytes of a real frame (and re-computing the CRC with the codec where a *valid* frame with a
bad payload is wanted).
"""

from __future__ import annotations

import dataclasses
import math
import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bench.driver.core import DISABLED, ENABLED, FAULT, PARAMS, DriverConfig, DriverCore
from bench.protocol import Codec, frames

CODEC = Codec.load()
NODE = 1
DT = 1.0 / 5000.0
CPR = 2**18
ID_ENC = CODEC.frame_id("EncoderFeedback", NODE)
ID_CMD = CODEC.frame_id("MotorCommand", NODE)
ID_TEL = CODEC.frame_id("DriverTelemetry", NODE)
ID_HB = CODEC.frame_id("Heartbeat", NODE)
ID_ACK = CODEC.frame_id("ParamAck", NODE)
ID_CTL = CODEC.frame_id("DriverControl", NODE)


def counts_for(theta_delta: float) -> tuple[int, int]:
    """(motor, joint) counts of a spring deflection (joint at 0)."""
    return round(theta_delta * CPR / (2 * math.pi)) % CPR, 0


def flip(data: bytes, bit: int) -> bytes:
    b = bytearray(data)
    b[bit // 8] ^= 1 << (bit % 8)
    return bytes(b)


def recrc(name: str, data: bytes, session: int = 0, freshness: int = 0) -> bytes:
    """A frame with a valid CRC over (possibly edited) bytes 1..7 (node 1, in ``session``)."""
    b = bytearray(data)
    b[0] = CODEC.compute_crc(name, bytes(b), NODE, session, freshness)
    return bytes(b)


class Bench:
    """Drives one DriverCore with correctly sequenced frames (alive counters and tick seq), in a session
    opened at construction (``open_session=False``: none)."""

    def __init__(self, config: DriverConfig | None = None, open_session: bool = True) -> None:
        self.d = DriverCore(CODEC, config)
        self.seq = 0
        self.c_enc = self.c_sp = self.c_par = 0
        self.c_ctl = 1
        self.session = 0
        if open_session:
            self.open(0.0)

    def open(self, t: float, tag: int = 7) -> int:
        """Ask for a session; bind the later frames to the granted one; returns it."""
        out = self.send(frames.driver_control(CODEC, "OPEN_SESSION", 0, node_id=NODE, session=tag), t)
        grants = [frames.parse_session_grant(CODEC, d) for fid, d in out
                  if fid == CODEC.frame_id("SessionGrant", NODE)]
        assert len(grants) == 1 and grants[0].request_tag == tag
        self.session = grants[0].session
        self.c_sp = self.c_par = 0
        self.c_ctl = 1
        return self.session

    # frame builders (advance the counters)
    def enc_frame(self, theta: float = 0.0, seq: int | None = None) -> tuple[int, bytes]:
        m, j = counts_for(theta)
        fid, b = frames.encoder_feedback(CODEC, self.seq if seq is None else seq, m, j, self.c_enc % 16,
                                         node_id=NODE)
        self.c_enc += 1
        if seq is None:
            self.seq += 1
        return fid, b

    def sp_frame(self, tau: float, dot: float = 0.0, ddot: float = 0.0) -> tuple[int, bytes]:
        f = frames.torque_setpoint(CODEC, tau, dot, ddot, self.c_sp, node_id=NODE, session=self.session)
        self.c_sp += 1
        return f

    def ctl_frame(self, cmd: str) -> tuple[int, bytes]:
        f = frames.driver_control(CODEC, cmd, self.c_ctl, node_id=NODE, session=self.session)
        self.c_ctl += 1
        return f

    def par_frame(self, name, value: float) -> tuple[int, bytes]:
        f = frames.param_set(CODEC, name, value, self.c_par, node_id=NODE, session=self.session)
        self.c_par += 1
        return f

    # actions
    def send(self, frame, t: float, received_s: float | None = None):
        return self.d.on_frame(frame[0], frame[1], t, received_s)

    def enc(self, t: float, theta: float = 0.0):
        return self.send(self.enc_frame(theta), t)

    def sp(self, t: float, tau: float, dot: float = 0.0, ddot: float = 0.0):
        return self.send(self.sp_frame(tau, dot, ddot), t)

    def ctl(self, t: float, cmd: str):
        return self.send(self.ctl_frame(cmd), t)

    def param(self, t: float, name, value: float):
        out = self.send(self.par_frame(name, value), t)
        assert [fid for fid, _ in out] == [ID_ACK]
        return frames.parse_param_ack(CODEC, out[0][1])

    def heartbeat(self, t: float):
        """The driver's heartbeat now (a NOP DriverControl is answered with one)."""
        out = self.ctl(t, "NOP")
        assert [fid for fid, _ in out] == [ID_HB]
        return frames.parse_heartbeat(CODEC, out[0][1])


def command_of(out) -> frames.MotorCommandFrame:
    cmds = [data for fid, data in out if fid == ID_CMD]
    assert len(cmds) == 1, out
    return frames.parse_motor_command(CODEC, cmds[0])


def no_command(out) -> bool:
    return not any(fid == ID_CMD for fid, _ in out)


def enabled_bench(t: float = 0.0, tau_d: float = 5.0, config: DriverConfig | None = None) -> Bench:
    b = Bench(config)
    b.sp(t, tau_d)
    b.enc(t)
    b.ctl(t, "ENABLE")
    assert b.d.state == ENABLED
    return b


# ------------------------------------------------------------------ state machine basics
def test_starts_disabled_and_answers_every_encoder_frame_with_zero_torque():
    b = Bench()
    assert b.d.state == DISABLED and b.d.fault_code == "NONE"
    b.sp(0.0, 5.0)
    for n in range(12):
        out = b.enc(n * DT, theta=0.004 * (n - 6))
        cmd = command_of(out)
        assert cmd.tau_m_nm == 0.0
        assert cmd.enabled is False and cmd.active is False and cmd.saturated is False
        assert cmd.echo_seq == n
    hb = b.heartbeat(12 * DT)
    assert (hb.state, hb.fault_code) == ("DISABLED", "NONE")


def test_enable_then_torque_toward_tau_d():
    b = Bench()
    b.sp(0.0, 5.0)
    b.enc(0.0)
    out = b.ctl(0.0, "ENABLE")
    assert b.d.state == ENABLED
    hb = frames.parse_heartbeat(CODEC, [d for fid, d in out if fid == ID_HB][0])
    assert hb.state == "ENABLED"
    cmd = command_of(b.enc(DT, theta=0.0))
    assert cmd.enabled is True
    assert cmd.tau_m_nm > 0.1  # tau_s = 0 < tau_d = 5: push the spring up
    b.sp(2 * DT, -5.0)
    cmd = command_of(b.enc(2 * DT, theta=0.0))
    assert cmd.tau_m_nm < -0.1
    # at tau_s == tau_d and rest the CLF is satisfied: no effort needed
    b.sp(3 * DT, 0.0)
    for n in range(3, 10):
        cmd = command_of(b.enc(n * DT, theta=0.0))
    assert abs(cmd.tau_m_nm) < 1e-3


def test_disable_returns_to_zero_torque():
    b = enabled_bench()
    assert command_of(b.enc(DT)).tau_m_nm != 0.0
    b.ctl(2 * DT, "DISABLE")
    assert b.d.state == DISABLED
    cmd = command_of(b.enc(2 * DT))
    assert cmd.tau_m_nm == 0.0 and not cmd.enabled


def _f32(v: float) -> float:
    return struct.unpack("<f", struct.pack("<f", v))[0]


def in_range32(lo: float, hi: float):
    """Values in [lo, hi] that stay in range once rounded to the frame's float32."""
    return st.floats(lo, hi).map(_f32).filter(lambda v: lo <= v <= hi)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    tau_max=in_range32(1e-3, 32.0),
    eps_inv=in_range32(1.0, 1e5),
    J=in_range32(1e-6, 10.0),
    bb=in_range32(1e-6, 1e3),
    k=in_range32(1e-3, 1e6),
    ff=st.booleans(),
    steps=st.lists(st.tuples(st.integers(0, CPR - 1), st.integers(0, CPR - 1),
                             st.floats(-32.768, 32.767), st.floats(-1310.72, 1310.71),
                             st.floats(-131072, 131071), st.sampled_from(["", "", "", "ENABLE", "DISABLE"])),
                   min_size=1, max_size=25),
)
def test_tau_m_never_exceeds_tau_max(tau_max, eps_inv, J, bb, k, ff, steps):
    b = Bench()
    for name, v in (("TAU_MAX", tau_max), ("EPS_INV", eps_inv), ("MODEL_J", J), ("MODEL_B", bb),
                    ("MODEL_K", k), ("FEEDFORWARD", 1.0 if ff else 0.0)):
        assert b.param(0.0, name, v).result == "OK"
    limit = b.d.cfg.tau_max
    assert limit == pytest.approx(tau_max)
    b.ctl(0.0, "ENABLE")
    for n, (m, j, tau, dot, ddot, ctl) in enumerate(steps):
        t = n * DT
        if ctl:
            b.ctl(t, ctl)
        b.sp(t, tau, dot, ddot)
        fid, data = frames.encoder_feedback(CODEC, b.seq, m, j, b.c_enc % 16, node_id=NODE)
        b.seq += 1
        b.c_enc += 1
        cmd = command_of(b.d.on_frame(fid, data, t))
        assert math.isfinite(cmd.tau_m_nm)
        assert abs(cmd.tau_m_nm) <= limit + 1e-9  # never above the limit, even after the 1e-3 rounding
        if b.d.state != ENABLED:
            assert cmd.tau_m_nm == 0.0 and not cmd.enabled
        if cmd.saturated:  # at the limit: the largest 1 mN m step that does not exceed it
            assert limit - 0.001 - 1e-9 <= abs(cmd.tau_m_nm) <= limit + 1e-9


# ------------------------------------------------------------------ ParamSet / ParamAck
@pytest.mark.parametrize("name, value", [
    ("EPS_INV", 1100.0), ("TAU_MAX", 12.5), ("MODEL_J", 0.05), ("MODEL_B", 2.0), ("MODEL_K", 250.0),
    ("SETPOINT_TIMEOUT", 0.01), ("ENCODER_TIMEOUT", 0.002), ("FEEDFORWARD", 1.0),
    ("RATE_CUTOFF", 500.0), ("COUNTS_PER_REV", 4096.0), ("E2E_MAX_DELTA", 3.0),
    ("TELEMETRY_DECIMATION", 7.0),
])
def test_param_accepted_while_disabled_and_echoed(name, value):
    b = Bench()
    ack = b.param(0.0, name, value)
    assert (ack.result, ack.param_name) == ("OK", name)
    assert ack.value == pytest.approx(value, rel=1e-6)
    field = PARAMS[name].field
    assert float(getattr(b.d.cfg, field)) == pytest.approx(value, rel=1e-6)


@pytest.mark.parametrize("state", [ENABLED, FAULT])
def test_param_refused_not_disabled(state):
    b = enabled_bench()
    if state == FAULT:
        b.ctl(DT, "ESTOP")
    assert b.d.state == state
    ack = b.param(DT, "EPS_INV", 100.0)
    assert ack.result == "NOT_DISABLED"
    assert ack.value == pytest.approx(900.0)  # the value still in effect
    assert b.d.cfg.eps_inv == 900.0


@pytest.mark.parametrize("name, value", [
    ("EPS_INV", 0.5), ("EPS_INV", 2e5), ("TAU_MAX", 32.5), ("TAU_MAX", 0.0), ("MODEL_J", -1.0),
    ("COUNTS_PER_REV", 1000.5), ("COUNTS_PER_REV", 2.0**19), ("FEEDFORWARD", 0.5), ("E2E_MAX_DELTA", 16.0),
    ("TELEMETRY_DECIMATION", 0.0), ("SETPOINT_TIMEOUT", 20.0),
])
def test_param_out_of_range(name, value):
    b = Bench()
    before = b.d.cfg
    ack = b.param(0.0, name, value)
    assert ack.result == "OUT_OF_RANGE"
    assert b.d.cfg == before
    assert ack.value == pytest.approx(float(getattr(before, PARAMS[name].field)))


def forged_param(name: str, value: float, counter: int, session: int) -> tuple[int, bytes]:
    """A valid ParamSet frame whose float32 Value is ``value`` (NaN/inf cannot be encoded)."""
    fid, data = frames.param_set(CODEC, name, 1.0, counter, node_id=NODE, session=session)
    b = bytearray(data)
    b[4:8] = struct.pack("<f", value)
    return fid, recrc("ParamSet", bytes(b), session)


def test_param_nan_out_of_range():
    b = Bench()
    out = b.d.on_frame(*forged_param("EPS_INV", math.nan, 0, b.session), 0.0)
    ack = frames.parse_param_ack(CODEC, out[0][1])
    assert ack.result == "OUT_OF_RANGE"
    assert ack.value == pytest.approx(900.0)
    assert b.d.cfg.eps_inv == 900.0


def test_param_rate_cutoff_infinity_is_answered():
    b = Bench()
    out = b.d.on_frame(*forged_param("RATE_CUTOFF", math.inf, 0, b.session), 0.0)
    ack = frames.parse_param_ack(CODEC, out[0][1])
    assert ack.result == "OUT_OF_RANGE"
    assert b.d.cfg.rate_cutoff_hz == 1000.0


@pytest.mark.parametrize("pid", [0, 21, 200, 255])
def test_param_unknown_id(pid):
    b = Bench()
    before = b.d.cfg
    ack = b.param(0.0, pid, 42.5)
    assert (ack.result, ack.param_id, ack.param_name) == ("UNKNOWN_PARAM", pid, None)
    assert ack.value == 42.5
    assert b.d.cfg == before


def test_param_bad_crc_is_bad_frame_and_not_applied():
    b = Bench()
    fid, data = b.par_frame("EPS_INV", 500.0)
    out = b.d.on_frame(fid, flip(data, 0), 0.0)
    ack = frames.parse_param_ack(CODEC, out[0][1])
    assert ack.result == "BAD_FRAME"
    assert b.d.cfg.eps_inv == 900.0
    # a correct frame after it is accepted
    assert b.param(0.0, "EPS_INV", 500.0).result == "OK"


def test_param_bad_frame_echoes_request_value():
    b = Bench()
    fid, data = b.par_frame("EPS_INV", 500.0)
    ack = frames.parse_param_ack(CODEC, b.d.on_frame(fid, flip(data, 3), 0.0)[0][1])  # CRC byte only
    assert ack.result == "BAD_FRAME"
    assert ack.value == 500.0


def test_every_param_set_gets_an_ack_with_advancing_counter():
    b = Bench()
    counters = [b.param(0.0, n, v).counter for n, v in
                [("EPS_INV", 1000.0), ("TAU_MAX", 99.0), (77, 1.0), ("MODEL_K", 310.0)]]
    assert counters == [0, 1, 2, 3]


def _taus(config: DriverConfig | None = None, setup=None) -> list[float]:
    b = Bench(config)
    if setup:
        setup(b)
    b.sp(0.0, 4.0)
    b.enc(0.0)
    b.ctl(0.0, "ENABLE")
    return [command_of(b.enc(n * DT, theta=0.002 * n)).tau_m_nm for n in range(1, 8)]


@pytest.mark.parametrize("name, value, field", [("EPS_INV", 300.0, "eps_inv"), ("MODEL_K", 150.0, "k_nm_per_rad"),
                                                ("MODEL_J", 0.1, "J_kgm2")])
def test_qp_rebuilt_after_param_change(name, value, field):
    default = _taus()
    changed = _taus(setup=lambda b: b.param(0.0, name, value))
    fresh = _taus(dataclasses.replace(DriverConfig(), **{field: _f32(value)}))
    assert changed != default
    assert changed == fresh


def test_tau_max_param_limits_the_command():
    b = Bench()
    b.param(0.0, "TAU_MAX", 1.0)
    b.sp(0.0, 0.9)  # within tau_max (larger setpoints are refused), but the QP asks far more than 1 N m
    b.enc(0.0)
    b.ctl(0.0, "ENABLE")
    cmd = command_of(b.enc(DT))
    assert cmd.tau_m_nm == pytest.approx(1.0, abs=5e-4)
    assert cmd.saturated


# ------------------------------------------------------------------ watchdogs
def test_setpoint_timeout_faults_via_on_frame():
    b = enabled_bench(tau_d=5.0)
    last_sp = 0.0
    taus = []
    n = 1
    while b.d.state == ENABLED:
        t = n * DT
        taus.append(command_of(b.enc(t)))
        n += 1
        assert t < 0.01
    t_fault = (n - 1) * DT
    assert b.d.fault_code == "SETPOINT_TIMEOUT"
    assert t_fault - last_sp > b.d.cfg.setpoint_timeout_s
    assert t_fault - last_sp <= b.d.cfg.setpoint_timeout_s + DT + 1e-12
    assert all(c.tau_m_nm != 0.0 and c.enabled for c in taus[:-1])
    assert taus[-1].tau_m_nm == 0.0 and not taus[-1].enabled
    hb = b.heartbeat(t_fault)
    assert (hb.state, hb.fault_code) == ("FAULT", "SETPOINT_TIMEOUT")


def test_setpoint_timeout_faults_via_poll():
    b = enabled_bench()
    for n in range(1, 25):  # encoder frames up to 4.8 ms, no new setpoint
        b.enc(n * DT)
    b.d.poll(0.0049)
    assert b.d.state == ENABLED
    b.d.poll(0.00505)  # encoder 0.25 ms old (fresh), setpoint 5.05 ms old
    assert (b.d.state, b.d.fault_code) == (FAULT, "SETPOINT_TIMEOUT")
    assert command_of(b.enc(0.0051)).tau_m_nm == 0.0


def test_regular_setpoints_keep_the_driver_enabled():
    b = enabled_bench()
    for n in range(1, 100):  # 20 ms, 4x the setpoint timeout
        if n % 5 == 0:
            b.sp(n * DT, 5.0)
        assert command_of(b.enc(n * DT)).enabled
    assert b.d.state == ENABLED


def test_encoder_gap_faults_via_on_frame():
    b = enabled_bench()
    for n in range(1, 4):
        assert command_of(b.enc(n * DT)).enabled
    gap_t = 3 * DT + 0.0007  # > encoder_timeout_s = 0.6 ms
    b.sp(gap_t, 5.0)
    assert b.d.state == ENABLED  # a setpoint does not run the encoder watchdog
    cmd = command_of(b.enc(gap_t))
    assert (b.d.state, b.d.fault_code) == (FAULT, "ENCODER_TIMEOUT")
    assert cmd.tau_m_nm == 0.0 and not cmd.enabled


def test_encoder_gap_faults_via_poll():
    b = enabled_bench()
    b.enc(DT)
    b.sp(DT, 5.0)
    b.d.poll(DT + 0.0005)
    assert b.d.state == ENABLED
    b.d.poll(DT + 0.0007)
    assert (b.d.state, b.d.fault_code) == (FAULT, "ENCODER_TIMEOUT")


def test_fault_latches_and_clear_refused_while_cause_persists():
    b = enabled_bench()
    b.d.poll(0.001)  # encoder stopped
    assert b.d.fault_code == "ENCODER_TIMEOUT"
    # still faulted, zero torque, on fresh frames; ENABLE and DISABLE do not leave FAULT
    b.sp(0.0012, 5.0)
    b.ctl(0.0012, "ENABLE")
    assert b.d.state == FAULT
    b.ctl(0.0012, "DISABLE")
    assert b.d.state == FAULT
    # CLEAR_FAULT while no encoder frame arrives: refused
    b.ctl(0.0013, "CLEAR_FAULT")
    assert (b.d.state, b.d.fault_code) == (FAULT, "ENCODER_TIMEOUT")
    cmd = command_of(b.enc(0.0014))
    assert cmd.tau_m_nm == 0.0 and not cmd.enabled
    assert b.d.state == FAULT
    b.ctl(0.0015, "CLEAR_FAULT")
    assert (b.d.state, b.d.fault_code) == (DISABLED, "NONE")
    b.ctl(0.0015, "ENABLE")
    assert b.d.state == ENABLED


def test_setpoint_fault_clear_needs_fresh_setpoint():
    b = enabled_bench()
    for n in range(1, 40):
        b.enc(n * DT)
    assert b.d.fault_code == "SETPOINT_TIMEOUT"
    t = 40 * DT
    b.enc(t)
    b.ctl(t, "CLEAR_FAULT")
    assert b.d.state == FAULT
    b.sp(t, 1.0)
    b.ctl(t, "CLEAR_FAULT")
    assert b.d.state == DISABLED


@pytest.mark.parametrize("start", [DISABLED, ENABLED])
def test_estop(start):
    b = enabled_bench() if start == ENABLED else Bench()
    b.ctl(DT, "ESTOP")
    assert (b.d.state, b.d.fault_code) == (FAULT, "ESTOP")
    b.sp(DT, 5.0)
    cmd = command_of(b.enc(2 * DT))
    assert cmd.tau_m_nm == 0.0 and not cmd.enabled
    b.ctl(2 * DT, "CLEAR_FAULT")
    assert b.d.state == DISABLED


# ------------------------------------------------------------------ invalid encoder frames
def _bad_stream(kind: str, b: Bench, last):
    """Frames of the given defect, endlessly (``last``: the last valid frame)."""
    while True:
        if kind == "valid":
            yield b.enc_frame()
        elif kind == "bitflip":
            fid, data = b.enc_frame()
            yield fid, flip(data, 20)
        elif kind == "repeated":
            yield last
        elif kind == "counter_jump":
            b.c_enc += 4  # 5 ahead of the last accepted (max_delta 2)
            yield b.enc_frame()
        elif kind == "seq_stuck":
            yield b.enc_frame(seq=b.seq - 1)
        elif kind == "seq_backwards":
            yield b.enc_frame(seq=(b.seq - 3) % 65536)


KINDS = ["bitflip", "repeated", "counter_jump", "seq_stuck", "seq_backwards"]


@pytest.mark.parametrize("kind", KINDS + ["valid"])
def test_invalid_encoder_frames_never_used_and_do_not_feed_watchdog(kind):
    b = enabled_bench()
    last = b.enc_frame()
    assert command_of(b.send(last, DT)).enabled
    rejected0 = b.d.rejected_frames
    stream = _bad_stream(kind, b, last)
    outs = []
    for n in range(2, 7):  # 1 ms of frames: beyond the 0.6 ms encoder timeout
        t = n * DT
        b.sp(t, 5.0)
        outs.append(b.send(next(stream), t))
    if kind == "valid":
        assert all(command_of(o).enabled for o in outs)
        assert b.d.state == ENABLED and b.d.rejected_frames == rejected0
        return
    assert all(no_command(o) for o in outs)
    assert b.d.rejected_frames == rejected0 + 5
    assert (b.d.state, b.d.fault_code) == (FAULT, "ENCODER_TIMEOUT")
    hb = b.heartbeat(7 * DT)
    assert hb.rejected_frames == rejected0 + 5


@settings(max_examples=64, deadline=None)
@given(bit=st.integers(0, 63))
def test_any_single_bit_flip_is_rejected(bit):
    b = Bench()
    b.enc(0.0)
    fid, data = b.enc_frame()
    assert no_command(b.d.on_frame(fid, flip(data, bit), DT))
    assert b.d.rejected_frames == 1


def test_resync_after_out_of_sequence_frame():
    """A counter jump is rejected, the next frame in sequence after it is used again."""
    b = Bench()
    b.enc(0.0)
    b.c_enc += 5
    assert no_command(b.enc(DT))
    assert command_of(b.enc(2 * DT)).echo_seq == 2


# ------------------------------------------------------------------ DriverControl addressing
@pytest.mark.parametrize("cmd", ["ENABLE", "ESTOP"])
def test_driver_control_wrong_target_node_ignored(cmd):
    b = Bench()
    b.sp(0.0, 1.0)
    b.enc(0.0)
    fid, data = CODEC.encode("DriverControl", {"TargetNode": 2, "Command": cmd, "Session": b.session, "Seq": 1},
                             NODE, counter=1, session=b.session)
    assert fid == ID_CTL
    assert b.d.on_frame(fid, data, 0.0) == []
    assert (b.d.state, b.d.fault_code) == (DISABLED, "NONE")
    # the same command for this node works
    b.ctl(0.0, cmd)
    assert b.d.state == (ENABLED if cmd == "ENABLE" else FAULT)


def test_frames_of_another_node_ignored():
    b = Bench()
    fid, data = frames.driver_control(CODEC, "ESTOP", 0, node_id=2)
    assert b.d.on_frame(fid, data, 0.0) == []
    fid, data = frames.encoder_feedback(CODEC, 0, 10, 0, 0, node_id=2)
    assert b.d.on_frame(fid, data, 0.0) == []
    assert b.d.state == DISABLED and b.d.foreign_frames == 2


def test_valid_crc_driver_control_with_unknown_command_is_rejected():
    b = Bench()
    fid, data = b.ctl_frame("NOP")
    raw = bytearray(data)
    raw[2] = 7  # Command: not in the value table
    out = b.d.on_frame(fid, recrc("DriverControl", bytes(raw)), 0.0)
    assert out == [] and b.d.state == DISABLED
    assert b.d.rejected_frames == 1


# ------------------------------------------------------------------ heartbeat / telemetry
def test_heartbeat_state_fault_and_counters():
    b = Bench(open_session=False)
    out = b.d.poll(0.0)  # poll: a heartbeat when due
    assert [fid for fid, _ in out] == [ID_HB]
    b.open(0.0)
    hb0 = frames.parse_heartbeat(CODEC, out[0][1])
    assert (hb0.state, hb0.fault_code, hb0.protocol_version) == ("DISABLED", "NONE", CODEC.protocol_version)
    assert (hb0.rejected_frames, hb0.late_cycles) == (0, 0)
    assert b.d.poll(0.01) == []  # not due yet
    assert [fid for fid, _ in b.d.poll(0.02)] == [ID_HB]
    fid, data = b.enc_frame()
    b.d.on_frame(fid, flip(data, 33), 0.01)  # 1 rejected
    b.d.on_frame(*b.enc_frame(), 0.0105, received_s=0.01)  # processed 0.5 ms late: 1 late cycle
    b.ctl(0.011, "ESTOP")
    hb1 = frames.parse_heartbeat(CODEC, b.d.poll(0.05)[0][1])
    assert (hb1.state, hb1.fault_code) == ("FAULT", "ESTOP")
    assert (hb1.rejected_frames, hb1.late_cycles) == (1, 1)
    assert hb1.counter > hb0.counter


def test_param_change_keeps_rejected_frames_count():
    b = Bench()
    fid, data = b.enc_frame()
    b.d.on_frame(fid, flip(data, 40), 0.0)
    assert b.d.rejected_frames == 1
    assert b.param(0.0, "EPS_INV", 800.0).result == "OK"
    assert b.d.rejected_frames == 1


def test_replayed_param_set_is_refused():
    b = Bench()
    frame = b.par_frame("EPS_INV", 800.0)
    assert frames.parse_param_ack(CODEC, b.send(frame, 0.0)[0][1]).result == "OK"
    assert frames.parse_param_ack(CODEC, b.send(frame, 0.0)[0][1]).result == "BAD_FRAME"


@pytest.mark.parametrize("decimation", [None, 3])
def test_telemetry_every_decimation_ticks(decimation):
    b = Bench()
    if decimation:
        b.param(0.0, "TELEMETRY_DECIMATION", float(decimation))
    dec = decimation or DriverConfig().telemetry_decimation
    b.sp(0.0, 3.0)
    b.enc(0.0)
    b.ctl(0.0, "ENABLE")
    with_tel = []  # 1-based index of the answered encoder frame (the one at t = 0 is frame 1)
    for n in range(1, 4 * dec + 1):
        out = b.enc(n * DT, theta=0.001)
        tel = [d for fid, d in out if fid == ID_TEL]
        if tel:
            t = frames.parse_driver_telemetry(CODEC, tel[0])
            assert t.tau_m_nm == pytest.approx(command_of(out).tau_m_nm, abs=1e-9)
            theta = 2 * math.pi * counts_for(0.001)[0] / CPR
            assert t.tau_s_nm == pytest.approx(300.0 * theta, abs=1e-3)
            assert t.v >= 0.0
            with_tel.append(n + 1)
    assert with_tel == [k * dec for k in range(1, len(with_tel) + 1)]
    assert len(with_tel) == (4 * dec + 1) // dec


def test_setpoint_beyond_tau_max_is_refused_and_counted():
    """An intact setpoint asking for more than tau_max is never used; only those -> SETPOINT_INVALID."""
    b = Bench()
    b.sp(0.0, 2.0)
    b.enc(0.0)
    b.ctl(0.0, "ENABLE")
    before = b.d.rejected_frames
    t = DT
    while t < 0.02:  # 20 ms of setpoints at 31 N m (> the default 30 N m limit), 1 kHz
        if round(t / DT) % 5 == 0:
            b.sp(t, 31.0)
        cmd = command_of(b.enc(t, theta=2.0 / 300.0))
        assert abs(cmd.tau_m_nm) <= 30.0
        if b.d.state == ENABLED:
            assert b.d._tau_d[0] == pytest.approx(2.0, abs=1e-3)  # the last valid setpoint, never 31 N m
        t += DT
    assert b.d.invalid_setpoints >= 15
    assert b.d.rejected_frames - before >= 15
    assert (b.d.state, b.d.fault_code) == ("FAULT", "SETPOINT_INVALID")
    assert b.d._tau_d is None  # FAULT forgets the setpoint; 31 N m was never taken


def test_lockstep_period_answers_a_tick_only_after_its_setpoint():
    """LOCKSTEP_PERIOD m: encoder tick n waits for setpoint n // m, whichever order they arrive in."""
    def run(setpoint_first: bool) -> list:
        b = Bench()
        b.param(0.0, "LOCKSTEP_PERIOD", 2.0)
        b.ctl(0.0, "ENABLE")
        cmds = []
        for n in range(6):
            t = n * DT
            if n % 2 == 0 and setpoint_first:
                b.sp(t, 1.0 + n)
            out = b.enc(t, theta=0.001 * n)
            if n % 2 == 0 and not setpoint_first:
                assert out == []  # held: its setpoint has not come yet
                out = b.sp(t, 1.0 + n)
            cmds.append(command_of(out))
        return [(c.tau_m_nm, c.echo_seq) for c in cmds]

    in_order, swapped = run(True), run(False)
    assert in_order == swapped
    assert [seq for _tau, seq in in_order] == list(range(6))
    assert len({tau for tau, _seq in in_order}) > 1
