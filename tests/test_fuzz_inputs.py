"""Fuzz the bus input paths: codec, frame parsers, the driver and the plant emulator (issue 4, section 3).

Properties:
- ``Codec.decode`` / ``Codec.identify`` / every ``frames.parse_*`` on any ID and any payload of 0..64
  bytes either return or raise :class:`bench.errors.ProtocolError`, never anything else.
- A :class:`DriverCore`, configured with random valid ParamSets while disabled and enabled with valid
  setpoints, fed random frames (random and own IDs, random lengths, random payloads, payloads with a
  forged valid CRC) mixed with valid ones at increasing times: never raises; every MotorCommand it
  sends decodes, stays within its ``tau_max`` and is exactly zero whenever the last heartbeat it sent
  is not ENABLED.
- A :class:`PlantCore` fed random frames: never raises, its state stays finite and the torque it
  applies stays inside the MotorCommand range.
"""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bench.driver.core import ENABLED, PARAMS, DriverCore
from bench.errors import ProtocolError
from bench.profiles import load_profile
from bench.protocol import Codec, Verdict, frames
from plant_emulator.core import PlantConfig, PlantCore

CODEC = Codec.load()
NODE = 1
PLANT_NODE = CODEC.node_ids["PLANT"]
MESSAGES = tuple(CODEC.messages)
PROTECTED = tuple(n for n, s in CODEC.messages.items() if s.protected)
ID = {n: CODEC.frame_id(n, NODE) for n in MESSAGES}
ID_HB_PLANT = CODEC.frame_id("Heartbeat", PLANT_NODE)
TAU_LSB = CODEC.spec("MotorCommand").by_name["TauM"].scale
TAU_LO = CODEC.spec("MotorCommand").by_name["TauM"].minimum
TAU_HI = CODEC.spec("MotorCommand").by_name["TauM"].maximum
F32 = struct.Struct("<f")

PARSERS = [
    frames.parse_encoder_feedback, frames.parse_motor_command, frames.parse_torque_setpoint,
    frames.parse_driver_control, frames.parse_param_set, frames.parse_param_ack,
    frames.parse_heartbeat, frames.parse_driver_telemetry, frames.parse_plant_truth,
]

FUZZ = settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
FUZZ_SLOW = settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# every ID of the DBC for every node id, plus anything else: 11-bit, 29-bit, negative
_known_ids = st.builds(lambda n, node: CODEC.messages[n].frame_id_for(node),
                       st.sampled_from(MESSAGES), st.integers(0, 15))
ids = st.one_of(_known_ids, st.sampled_from(sorted(ID.values())), st.integers(0, 0x7FF),
                st.integers(0x800, 2**29), st.integers(-(2**31), -1))
payloads = st.binary(min_size=0, max_size=64)


def forged(name: str, body: bytes, session: int = 0, freshness: int = 0) -> bytes:
    """8 bytes whose bytes 1..7 are ``body`` and byte 0 a valid CRC (node 1, ``session``, frame count
    ``freshness``): passes the E2E check."""
    data = b"\x00" + body
    return bytes((CODEC.compute_crc(name, data, NODE, session, freshness),)) + body


# ------------------------------------------------------------------ codec and parsers
@FUZZ
@given(fid=ids, data=payloads)
def test_codec_decode_and_identify_raise_only_protocol_error(fid, data):
    for call in (lambda: CODEC.identify(fid), lambda: CODEC.decode(fid, data),
                 lambda: frames.parse(CODEC, fid, data)):
        try:
            call()
        except ProtocolError as exc:
            assert str(exc)


@FUZZ
@given(name=st.sampled_from(PROTECTED), data=payloads)
def test_e2e_checks_never_raise_on_any_payload(name, data):
    if CODEC.messages[name].e2e_extended:
        rx = CODEC.e2e_receiver(name)
        assert isinstance(rx.check(data, 0.0), Verdict)
        if len(data) != 8:
            assert rx.check(data, 0.0).value == "CRC_ERROR"
        return
    assert CODEC.check_e2e(name, data) in (True, False)
    if len(data) != 8:
        assert CODEC.check_e2e(name, data) is False


@FUZZ
@given(data=payloads, forge=st.sampled_from((None,) + PROTECTED))
def test_every_parser_raises_only_protocol_error(data, forge):
    if forge is not None:  # a random payload that passes the CRC check: exercises the value checks
        data = forged(forge, (data + bytes(7))[:7])
    for parse in PARSERS:
        try:
            parse(CODEC, data)
        except ProtocolError as exc:
            assert str(exc)


def test_decode_refuses_bad_inputs_with_protocol_error():
    """The fuzz above can fail: these inputs must all be refused (as ProtocolError)."""
    for fid, data in ((0x800, bytes(8)), (-1, bytes(8)), (ID["MotorCommand"], bytes(7)),
                      (0x7F0 | NODE, bytes(8)), (ID["Heartbeat"], b"\x00\x00" + bytes([0xF0]) + bytes(5))):
        with pytest.raises(ProtocolError):
            CODEC.decode(fid, data) if fid != ID["Heartbeat"] else frames.parse_heartbeat(CODEC, data)


# ------------------------------------------------------------------ driver
class DriverRig:
    """One DriverCore with correctly sequenced senders, checking every frame it sends."""

    def __init__(self) -> None:
        self.d = DriverCore(CODEC)
        self.now = 0.0
        self.seq = 0
        self.c = {"EncoderFeedback": 0, "TorqueSetpoint": 0, "DriverControl": 1, "ParamSet": 0}
        self.last_hb_state: str | None = None
        self.commands = 0
        self.acks: list[frames.ParamAckFrame] = []
        self.session = 0
        out = self.d.on_frame(*frames.driver_control(CODEC, "OPEN_SESSION", 0, node_id=NODE, session=9), 0.0)
        self.check(out)
        assert self.session != 0

    def _ctr(self, name: str) -> int:
        v = self.c[name]
        self.c[name] = (v + 1) % 16 if name == "EncoderFeedback" else v + 1
        return v

    def feed(self, fid: int, data: bytes) -> None:
        self.check(self.d.on_frame(fid, data, self.now))

    def poll(self) -> None:
        self.check(self.d.poll(self.now))

    def check(self, out) -> None:
        d = self.d
        for fid, data in out:
            assert isinstance(data, bytes) and len(data) == 8
            name, node = CODEC.identify(fid)
            assert node == NODE
            if name == "Heartbeat":
                assert CODEC.check_e2e(name, data, NODE)
                hb = frames.parse_heartbeat(CODEC, data)
                assert hb.protocol_version == CODEC.protocol_version
                self.last_hb_state = hb.state
            elif name == "MotorCommand":
                assert CODEC.check_e2e(name, data, NODE)
                cmd = frames.parse_motor_command(CODEC, data)
                self.commands += 1
                assert math.isfinite(cmd.tau_m_nm)
                # The frame holds TauM to 1 mN m; rounding may add half a step (see the strict test).
                assert abs(cmd.tau_m_nm) <= d.cfg.tau_max + TAU_LSB / 2 + 1e-12, (cmd, d.cfg.tau_max)
                if self.last_hb_state != ENABLED or d.state != ENABLED:
                    assert cmd.tau_m_nm == 0.0 and not cmd.enabled, (cmd, self.last_hb_state, d.state)
                assert cmd.enabled == (d.state == ENABLED)
            elif name == "SessionGrant":  # a fuzzed OPEN_SESSION was granted: follow the new session
                assert CODEC.check_e2e(name, data, NODE)
                self.session = frames.parse_session_grant(CODEC, data).session
                self.c.update(TorqueSetpoint=0, DriverControl=1, ParamSet=0)
            elif name == "ParamAck":
                assert CODEC.check_e2e(name, data, NODE, self.session)
                self.acks.append(frames.parse_param_ack(CODEC, data))
            else:
                assert name == "DriverTelemetry", name
                tel = frames.parse_driver_telemetry(CODEC, data)
                assert math.isfinite(tel.tau_m_nm)

    # valid frames
    def param(self, name: str, value: float) -> frames.ParamAckFrame:
        n = len(self.acks)
        fid, data = frames.param_set(CODEC, name, 0.0, self._ctr("ParamSet"), node_id=NODE, session=self.session)
        # Value (float32, bytes 4..7) written directly: NaN and infinities reach the driver too
        self.feed(fid, forged("ParamSet", data[1:4] + F32.pack(value), self.session))
        assert len(self.acks) == n + 1
        return self.acks[-1]

    def control(self, cmd: str) -> None:
        self.feed(*frames.driver_control(CODEC, cmd, self._ctr("DriverControl"), node_id=NODE, session=self.session))

    def setpoint(self, tau: float, dot: float = 0.0, ddot: float = 0.0) -> None:
        self.feed(*frames.torque_setpoint(CODEC, tau, dot, ddot, self._ctr("TorqueSetpoint"), node_id=NODE,
                                          session=self.session))

    def encoder(self, motor: int, joint: int, *, answered: bool = False) -> None:
        n = self.commands
        self.feed(*frames.encoder_feedback(CODEC, self.seq, motor, joint, self._ctr("EncoderFeedback"),
                                           node_id=NODE))
        self.seq += 1
        if answered:  # a valid, in-sequence encoder frame is answered (when nothing forged came before)
            assert self.commands == n + 1


_counts = st.integers(0, 2**18 - 1)
_tau = st.floats(-32.768, 32.767)
_f32_any = st.floats(width=32, allow_nan=True, allow_infinity=True)
# ParamSets over every bus parameter, in and out of range, non-finite included (LOCKSTEP_PERIOD holds
# answers until setpoints arrive, by design: tests/test_driver_core.py covers it)
_param = st.tuples(st.sampled_from(sorted(set(PARAMS) - {"LOCKSTEP_PERIOD"})), st.one_of(
    _f32_any, st.sampled_from([0.0, 1.0, 2.0, 256.0, 1e-3, 32.0, 1e5, 1e6, -1.0])))

driver_events = st.one_of(
    st.tuples(st.just("raw"), st.one_of(st.sampled_from(sorted(ID.values())), ids), payloads),
    st.tuples(st.just("forged"), st.sampled_from(("EncoderFeedback", "TorqueSetpoint", "DriverControl",
                                                   "ParamSet")), st.binary(min_size=7, max_size=7)),
    st.tuples(st.just("bitflip"), st.integers(0, 63), _counts, _counts),
    st.tuples(st.just("enc"), _counts, _counts),
    st.tuples(st.just("sp"), _tau, st.floats(-1310.72, 1310.71), st.floats(-131072, 131071)),
    st.tuples(st.just("ctl"), st.sampled_from(["NOP", "ENABLE", "DISABLE", "CLEAR_FAULT", "ESTOP", "OPEN_SESSION"])),
    st.tuples(st.just("param"), _param),
    st.tuples(st.just("poll"),),
)


@FUZZ_SLOW
@given(
    tau_max=st.lists(st.floats(0.0010000000474974513, 32.0, width=32), min_size=1, max_size=3),
    extra_params=st.lists(_param, max_size=4),
    setpoint=_tau,
    events=st.lists(st.tuples(driver_events, st.floats(0.0, 0.01)), max_size=80),
)
def test_driver_on_random_frames_never_raises_nor_exceeds_tau_max(tau_max, extra_params, setpoint, events):
    r = DriverRig()
    for name, value in extra_params:  # random ParamSets while disabled (refusals are fine)
        r.param(name, value)
    for value in tau_max:  # valid TAU_MAX writes while disabled: accepted
        ack = r.param("TAU_MAX", value)
        assert ack.result == "OK", ack
        assert r.d.cfg.tau_max == value
    r.setpoint(setpoint)
    r.control("ENABLE")
    assert r.d.state == ENABLED and r.last_hb_state == ENABLED
    r.encoder(0, 0, answered=True)
    for ev, dt in events:
        r.now += dt
        kind = ev[0]
        if kind == "raw":
            r.feed(ev[1], ev[2])
        elif kind == "forged":  # random content with the CRC its stream expects next
            r.feed(ID[ev[1]], forged(ev[1], ev[2], r.session, r.c[ev[1]]))
        elif kind == "bitflip":  # a corrupted encoder frame
            fid, data = frames.encoder_feedback(CODEC, r.seq, ev[2], ev[3], r.c["EncoderFeedback"], node_id=NODE)
            b = bytearray(data)
            b[ev[1] // 8] ^= 1 << (ev[1] % 8)
            r.feed(fid, bytes(b))
        elif kind == "enc":
            r.encoder(ev[1], ev[2])
        elif kind == "sp":
            r.setpoint(ev[1], ev[2], ev[3])
        elif kind == "ctl":
            r.control(ev[1])
        elif kind == "param":
            r.param(*ev[1])
        else:
            r.poll()
    r.now += 2 * PARAMS["SETPOINT_TIMEOUT"].hi
    r.poll()  # silence beyond any allowed timeout: the watchdog must have stopped the torque
    assert r.d.state != ENABLED
    r.encoder(0, 0)


def test_driver_fuzz_rig_detects_torque_while_not_enabled():
    """The rig's checks can fail: a command with torque after a DISABLED heartbeat is caught."""
    r = DriverRig()
    r.last_hb_state = "DISABLED"
    bad = frames.motor_command(CODEC, 1.0, 0, 0, node_id=NODE)
    with pytest.raises(AssertionError):
        r.check([bad])
    r.d.cfg = r.d.cfg.__class__(tau_max=0.5)
    r.last_hb_state = r.d.state = ENABLED
    with pytest.raises(AssertionError):
        r.check([frames.motor_command(CODEC, 0.6, 0, 0, node_id=NODE)])


def test_driver_never_commands_above_tau_max_after_quantisation():
    r = DriverRig()
    ack = r.param("TAU_MAX", 1.2345)
    assert ack.result == "OK"
    r.setpoint(1.2)  # far from the spring torque of the frame below (-7 N m): saturates
    r.control("ENABLE")
    fid, data = frames.encoder_feedback(CODEC, 0, 0, 1000, 0, node_id=NODE)
    (cmd_frame,) = [o for o in r.d.on_frame(fid, data, 0.0) if o[0] == ID["MotorCommand"]]
    cmd = frames.parse_motor_command(CODEC, cmd_frame[1])
    assert cmd.saturated
    assert abs(cmd.tau_m_nm) <= r.d.cfg.tau_max, (cmd.tau_m_nm, r.d.cfg.tau_max)


# ------------------------------------------------------------------ plant
PLANT_PROFILES = {n: load_profile(n, ["duration_s=0.05"]) for n in ("step", "hold_push")}

plant_events = st.one_of(
    st.tuples(st.just("raw"), st.one_of(st.just(ID["MotorCommand"]), ids), payloads),
    st.tuples(st.just("forged"), st.binary(min_size=7, max_size=7)),
    st.tuples(st.just("cmd"), _tau, st.integers(-3, 3)),
    st.tuples(st.just("advance"),),
    st.tuples(st.just("integrate"), st.floats(0.0, 1.0)),
    st.tuples(st.just("heartbeat"),),
)


@FUZZ_SLOW
@given(profile=st.sampled_from(sorted(PLANT_PROFILES)),
       events=st.lists(st.tuples(plant_events, st.floats(0.0, 0.001)), max_size=80))
def test_plant_on_random_frames_never_raises_stays_finite_and_in_range(profile, events):
    p = PlantCore(CODEC, PlantConfig.from_profile(PLANT_PROFILES[profile]))
    ctr = 0
    now = 0.0
    max_ticks = int(0.05 / p.cfg.dt_s)
    for ev, dt in events:
        now += dt
        kind = ev[0]
        out = []
        if kind == "raw":
            out = p.on_frame(ev[1], ev[2], now)
        elif kind == "forged":
            out = p.on_frame(ID["MotorCommand"], forged("MotorCommand", ev[1]), now)
        elif kind == "cmd":
            fid, data = frames.motor_command(CODEC, ev[1], max(0, p.tick + ev[2]), ctr, node_id=NODE)
            ctr = (ctr + 1) % 16
            out = p.on_frame(fid, data, now)
        elif kind == "advance" and p.tick < max_ticks:
            out = p.emit()
            p.advance()
        elif kind == "integrate":  # realtime: integrate part of the current tick
            p.integrate_to(p.t_s + ev[1] * p.cfg.dt_s)
        elif kind == "heartbeat":
            out = p.heartbeat(now)
        for fid, data in out:
            name, _node = CODEC.identify(fid)
            CODEC.decode(fid, data)
            if name in PROTECTED:
                assert CODEC.check_e2e(name, data, fid & 0xF)
        assert all(math.isfinite(v) for v in p.x), p.x
        assert TAU_LO <= p.tau_m <= TAU_HI, p.tau_m
        assert all(TAU_LO <= tau <= TAU_HI for _tick, tau in p._pending)
    p.integrate_to(p.t_s + 0.5 * p.cfg.dt_s)
    assert all(math.isfinite(v) for v in p.x)
