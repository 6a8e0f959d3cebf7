"""Protocol codec: DBC structure, known vectors (bytes derived by hand from the DBC layout),
fast path == cantools, ranges, resolution, strictness, node-id mapping."""

from __future__ import annotations

import ast
import math
import random
import struct
import subprocess
import sys
from pathlib import Path

import cantools
import pytest
from cantools.autosar.end_to_end import compute_profile2_crc
from hypothesis import given, settings
from hypothesis import strategies as st

from bench.errors import ProtocolError
from bench.protocol import Codec, frames

REPO = Path(__file__).resolve().parents[1]
DBC = REPO / "dbc" / "sea_bench.dbc"
CODEC = Codec.load()
NAMES = list(CODEC.messages)


def crc(payload7: bytes, data_id: int, node: int = 1, session: int = 0, freshness: int = 0) -> int:
    """cantools' own profile-2 CRC of a frame whose bytes 1..7 are payload7, followed by the context
    (data id, node, session byte, freshness byte): the last context byte is profile 2's data id."""
    return compute_profile2_crc(b"\x00" + payload7 + bytes((data_id, node, session & 0xFF)), (freshness >> 4) & 0xFF)


# ------------------------------------------------------------------ DBC structure
def test_dbc_loads_strict_and_structure():
    db = cantools.database.load_file(str(DBC), strict=True)
    assert sorted(n.name for n in db.nodes) == ["BENCH", "DRIVER", "PLANT"]
    assert db.dbc.attributes["ProtocolVersion"].value == 2 == CODEC.protocol_version
    assert CODEC.node_ids == {"BENCH": 15, "DRIVER": 1, "PLANT": 14}
    classes = set()
    for m in db.messages:
        assert m.length == 8, m.name
        assert not m.is_extended_frame and m.frame_id <= 0x7FF, m.name
        assert m.frame_id & 0xF == 1, m.name  # DBC ids are for node id 1
        classes.add(m.frame_id >> 4)
        assert m.comment, m.name
        for s in m.signals:
            assert s.comment, (m.name, s.name)
            assert s.byte_order == "little_endian", (m.name, s.name)
            if s.is_float or s.scale != 1 or s.name in {"Seq", "EchoSeq", "MotorCounts", "JointCounts"}:
                assert s.unit, (m.name, s.name)  # physical signals carry a unit
    assert len(classes) == len(db.messages)
    ids = {m.name: m.frame_id for m in db.messages}
    loop = [ids["EncoderFeedback"], ids["MotorCommand"]]
    assert max(loop) < min(v for k, v in ids.items() if k not in {"EncoderFeedback", "MotorCommand"})
    assert ids["EncoderFeedback"] < ids["MotorCommand"]
    data_ids = [s.e2e_data_id for s in CODEC.messages.values() if s.protected]
    assert len(data_ids) == len(set(data_ids)) == 8
    assert {n for n, s in CODEC.messages.items() if not s.protected} == {"DriverTelemetry", "PlantTruth"}


def test_cantools_dump_runs():
    r = subprocess.run([sys.executable, "-m", "cantools", "dump", str(DBC)], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert not r.stderr
    for name in NAMES:
        assert name in r.stdout


def test_protocol_package_never_imports_can():
    for py in (REPO / "bench" / "protocol").glob("*.py"):
        tree = ast.parse(py.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                assert all(a.name.split(".")[0] != "can" for a in node.names), py
            if isinstance(node, ast.ImportFrom):
                assert (node.module or "").split(".")[0] != "can", py


def test_load_is_cached_and_missing_dbc_raises(tmp_path, monkeypatch):
    assert Codec.load() is Codec.load(DBC)
    with pytest.raises(ProtocolError, match="not found"):
        Codec.load(tmp_path / "nope.dbc")
    bad = tmp_path / "bad.dbc"
    bad.write_text("this is not a dbc")
    with pytest.raises(ProtocolError, match="cannot be loaded"):
        Codec.load(bad)
    monkeypatch.setenv("SEA_BENCH_DBC", str(DBC))
    assert Codec.load() is CODEC


# ------------------------------------------------------------------ known vectors (hand-derived)
# Layout reminder (Intel, start bit = LSB): byte 0 CRC, byte 1 bits 0-3 AliveCounter.
def test_vector_encoder_feedback():
    # Seq=0x1234 @12|16, MotorCounts=0x2ABCD @28|18, JointCounts=0x01234 @46|18, counter 5.
    # b1 = 5 | (Seq&0xF)<<4 = 0x45; b2 = Seq>>4 = 0x23; b3 = Seq>>12 | (0xD<<4) = 0xD1;
    # b4 = 0x2ABCD>>4 & 0xFF = 0xBC; b5 = 0x2ABCD>>12 = 0x2A | (0x1234&3)<<6 = 0x2A;
    # b6 = 0x1234>>2 & 0xFF = 0x8D; b7 = 0x1234>>10 = 0x04.
    p = bytes([0x45, 0x23, 0xD1, 0xBC, 0x2A, 0x8D, 0x04])
    fid, data = frames.encoder_feedback(CODEC, 0x1234, 0x2ABCD, 0x01234, 5)
    assert fid == 0x011
    assert data == bytes([crc(p, 17)]) + p
    assert data == bytes.fromhex("42 45 23 d1 bc 2a 8d 04")
    assert frames.parse_encoder_feedback(CODEC, data) == frames.EncoderFeedbackFrame(0x1234, 0x2ABCD, 0x1234, 5)


def test_vector_motor_command():
    # TauM=-1.5 N m -> raw -1500 -> 0xFA24 @16|16; EchoSeq=0xBEEF @32|16;
    # b1 = counter 0xA | Active<<4 | Saturated(0)<<5 | Enabled<<6 = 0x5A.
    p = bytes([0x5A, 0x24, 0xFA, 0xEF, 0xBE, 0x00, 0x00])
    fid, data = frames.motor_command(CODEC, -1.5, 0xBEEF, 0xA, active=True, saturated=False, enabled=True)
    assert fid == 0x021
    assert data == bytes([crc(p, 33)]) + p
    f = frames.parse_motor_command(CODEC, data)
    assert f == frames.MotorCommandFrame(-1.5, 0xBEEF, True, False, True, 0xA)


def test_vector_torque_setpoint():
    # TauD=1.234 -> 1234=0x04D2 @12|16; TauDDot=-12.3 -> -1230 -> 2^18-1230=0x3FB32 @28|18;
    # TauDDdot=5000=0x1388 @46|18; counter 3.
    # b1 = 3 | 0x2<<4 = 0x23; b2 = 0x4D; b3 = 0x0 | 0x2<<4 = 0x20; b4 = 0xB3; b5 = 0x3F | (0x1388&3)<<6 = 0x3F;
    # b6 = 0x1388>>2 & 0xFF = 0xE2; b7 = 0x1388>>10 = 0x04.
    p = bytes([0x23, 0x4D, 0x20, 0xB3, 0x3F, 0xE2, 0x04])
    fid, data = frames.torque_setpoint(CODEC, 1.234, -12.3, 5000.0, 3, session=0x1234)
    assert fid == 0x041
    assert data == bytes([crc(p, 65, 1, 0x34, 3)]) + p
    # frame count 0x2A3: the same low nibble on the wire, bits 4..11 (0x2A) in the CRC
    fid, data2 = frames.torque_setpoint(CODEC, 1.234, -12.3, 5000.0, 0x2A3, session=0x1234)
    assert data2 == bytes([crc(p, 65, 1, 0x34, 0x2A3)]) + p and data2 != data
    f = frames.parse_torque_setpoint(CODEC, data)
    assert f.tau_d_nm == pytest.approx(1.234) and f.tau_d_dot_nm_s == pytest.approx(-12.3)
    assert f.tau_d_ddot_nm_s2 == 5000.0 and f.counter == 3


def test_vector_driver_control():
    # TargetNode=1 @12|4, Command ESTOP=4 @16|8, Session 0xBEEF @24|16, Seq 0x12345F @40|24:
    # b1 = counter (Seq & 0xF = 0xF) | 1<<4 = 0x1F, b2 = 0x04, b3..4 = EF BE, b5..7 = 5F 34 12.
    p = bytes([0x1F, 0x04, 0xEF, 0xBE, 0x5F, 0x34, 0x12])
    fid, data = frames.driver_control(CODEC, "ESTOP", 0x12345F, session=0xBEEF)
    assert fid == 0x031 and data == bytes([crc(p, 49, 1, 0xEF)]) + p
    assert frames.parse_driver_control(CODEC, data) == frames.DriverControlFrame("ESTOP", 1, 15, 0xBEEF, 0x12345F)
    # node 3: the ID's low nibble and TargetNode both 3 (and the node is in the CRC context)
    fid, data = frames.driver_control(CODEC, 1, 2, node_id=3, session=0x0101)
    p = bytes([0x32, 0x01, 0x01, 0x01, 0x02, 0, 0])
    assert fid == 0x033 and data == bytes([crc(p, 49, 3, 0x01)]) + p
    # OPEN_SESSION: Session carries the request tag, the CRC context no session (the driver has none to give yet)
    fid, data = frames.driver_control(CODEC, "OPEN_SESSION", 0, session=0x0777)
    p = bytes([0x10, 0x05, 0x77, 0x07, 0, 0, 0])
    assert data == bytes([crc(p, 49, 1, 0)]) + p


def test_vector_param_set_and_ack():
    # ParamSet: ParamId TAU_MAX=2 @16|8, SeqHigh @24|8, Value 1.5f = 0x3FC00000 @32|32 (LE 00 00 C0 3F);
    # seq 0x2A5: counter 5, SeqHigh 0x2A.
    p = bytes([0x05, 0x02, 0x2A, 0x00, 0x00, 0xC0, 0x3F])
    fid, data = frames.param_set(CODEC, "TAU_MAX", 1.5, 0x2A5, session=0x0102)
    assert fid == 0x601 and data == bytes([crc(p, 97, 1, 0x02)]) + p
    assert frames.parse_param_set(CODEC, data) == frames.ParamSetFrame(2, "TAU_MAX", 1.5, 5, 0x2A5)
    # ParamAck: EPS_INV=1 @16|8, Result NOT_DISABLED=2 @24|8, 1100.0f: exp 127+10=0x89,
    # mantissa 0.07421875*2^23=0x098000 -> 0x44898000 (LE 00 80 89 44), counter 7.
    p = bytes([0x07, 0x01, 0x02, 0x00, 0x80, 0x89, 0x44])
    fid, data = frames.param_ack(CODEC, "EPS_INV", "NOT_DISABLED", 1100.0, 7, session=0x0102)
    assert fid == 0x611 and data == bytes([crc(p, 113, 1, 0x02)]) + p
    assert frames.parse_param_ack(CODEC, data) == frames.ParamAckFrame(1, "EPS_INV", "NOT_DISABLED", 1100.0, 7)


def test_vector_heartbeat():
    # PLANT node 14 -> 0x70E. State RUNNING=3 @12|4, FaultCode NONE @16|8, ProtocolVersion 2 @24|8,
    # RejectedFrames 0x0102 @32|16, LateCycles 70000 saturates to 0xFFFF @48|16, counter 9: b1 = 0x39.
    p = bytes([0x39, 0x00, 0x02, 0x02, 0x01, 0xFF, 0xFF])
    fid, data = frames.heartbeat(CODEC, 14, "RUNNING", "NONE", 9, rejected_frames=0x0102, late_cycles=70000)
    assert fid == 0x70E and data == bytes([crc(p, 129, 14)]) + p
    name, node, f = frames.parse(CODEC, fid, data)
    assert (name, node) == ("Heartbeat", 14)
    assert f == frames.HeartbeatFrame("RUNNING", "NONE", 2, 0x0102, 0xFFFF, 9)


def test_vector_session_grant():
    # Session 0x5EA1 @16|16, RequestTag 0x0777 @32|16, counter 2; CRC context without a session.
    p = bytes([0x02, 0xA1, 0x5E, 0x77, 0x07, 0, 0])
    fid, data = frames.session_grant(CODEC, 0x5EA1, 0x0777, 2)
    assert fid == 0x621 and data == bytes([crc(p, 99)]) + p
    assert frames.parse_session_grant(CODEC, data) == frames.SessionGrantFrame(0x5EA1, 0x0777, 2)


def test_vector_driver_telemetry_and_plant_truth():
    # TauS 2.0 -> 2000=0x07D0; TauM -0.001 -> -1=0xFFFF; V 0.5f=0x3F000000. Not protected.
    fid, data = frames.driver_telemetry(CODEC, 2.0, -0.001, 0.5)
    assert fid == 0x101 and data == bytes([0xD0, 0x07, 0xFF, 0xFF, 0x00, 0x00, 0x00, 0x3F])
    assert frames.parse_driver_telemetry(CODEC, data) == frames.DriverTelemetryFrame(2.0, -0.001, 0.5)
    # TauSTrue -32.768 -> 0x8000; JointAngle 1.0 rad -> 10000=0x2710; JointRate -0.002 -> 0xFFFE;
    # TauExt 32.767 -> 0x7FFF.
    fid, data = frames.plant_truth(CODEC, -32.768, 1.0, -0.002, 32.767)
    assert fid == 0x111 and data == bytes([0x00, 0x80, 0x10, 0x27, 0xFE, 0xFF, 0xFF, 0x7F])
    f = frames.parse_plant_truth(CODEC, data)
    assert f == frames.PlantTruthFrame(-32.768, 1.0, -0.002, 32.767)


# ------------------------------------------------------------------ fast path == cantools
def _raw_to_phys(sg, raw):
    return raw * sg.scale + sg.offset if not sg.is_integer else raw


@st.composite
def raw_signals(draw, name):
    spec = CODEC.messages[name]
    out = {}
    for sg in spec.signals:
        if sg.is_float:
            out[sg.name] = draw(st.floats(width=32, allow_nan=False, allow_infinity=False))
        else:
            raw = draw(st.integers(sg.raw_min, sg.raw_max))
            out[sg.name] = _raw_to_phys(sg, raw)
    return out


def test_codec_compiled_in_the_test_agrees_with_cantools():
    """A codec compiled here (the module's CODEC was compiled at import, before any test ran): its
    generated encoders and decoders agree with cantools on random in-range values and random bytes,
    and refuse out-of-range values naming the signal."""
    fresh = Codec.from_string(CODEC.dbc_text, source="fresh.dbc")
    assert fresh.protocol_version == CODEC.protocol_version and fresh.node_ids == CODEC.node_ids
    rng = random.Random(14)
    for name, spec in fresh.messages.items():
        assert (spec.frame_id, spec.protected, spec.message_class) == \
            (CODEC.messages[name].frame_id, CODEC.messages[name].protected, CODEC.messages[name].message_class)
        for _ in range(60):
            sig = {sg.name: (struct.unpack("<f", struct.pack("<f", rng.uniform(-1e6, 1e6)))[0] if sg.is_float
                             else _raw_to_phys(sg, rng.randint(sg.raw_min, sg.raw_max))) for sg in spec.signals}
            fid, fast = fresh.encode(name, sig)
            assert fid == spec.frame_id and fast == CODEC.reference_encode(name, sig), (name, sig)
            assert fresh.decode(fid, fast).signals == CODEC.reference_decode(name, fast)
            payload = bytes(rng.randrange(256) for _ in range(8))
            ref = CODEC.reference_decode(name, payload)
            narrowed = [sg for sg in spec.signals if not sg.is_float
                        and not sg.raw_min <= int(round((ref[sg.name] - sg.offset) / sg.scale)) <= sg.raw_max]
            if narrowed:  # raw value outside the DBC's (narrower) range: refused, naming the signal
                with pytest.raises(ProtocolError, match=f"{name}.*{narrowed[0].name}.*outside the DBC range"):
                    fresh.decode(fid, payload)
                continue
            got = fresh.decode(fid, payload).signals
            assert got.keys() == ref.keys()
            for k, v in ref.items():
                assert (math.isnan(got[k]) if isinstance(v, float) and math.isnan(v) else got[k] == v), (name, k)
        for sg in spec.signals:
            if sg.is_float or (spec.protected and sg.name in {"CRC", "AliveCounter"}):
                continue
            base = {s.name: _raw_to_phys(s, s.raw_min) for s in spec.signals
                    if not (spec.protected and s.name in {"CRC", "AliveCounter"})}
            counter = 0 if spec.protected else None
            for raw in (sg.raw_max + 1, sg.raw_min - 1):
                with pytest.raises(ProtocolError, match=f"{name} .*{sg.name}"):
                    fresh.encode(name, {**base, sg.name: _raw_to_phys(sg, raw)}, counter=counter)
            if not sg.is_integer and sg.minimum is not None and sg.maximum is not None:
                tol = abs(sg.scale) * 1e-6  # cantools' tolerance at the physical limits
                for v in (sg.maximum + 0.5 * tol, sg.minimum - 0.5 * tol):
                    fresh.encode(name, {**base, sg.name: v}, counter=counter)
                for v in (sg.maximum + 2 * tol, sg.minimum - 2 * tol):
                    with pytest.raises(ProtocolError, match=f"{name} .*{sg.name}"):
                        fresh.encode(name, {**base, sg.name: v}, counter=counter)


@pytest.mark.parametrize("name", NAMES)
@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_fast_encode_equals_cantools(name, data):
    sig = data.draw(raw_signals(name))
    fid, fast = CODEC.encode(name, sig)  # CRC/AliveCounter given -> written verbatim
    assert fid == CODEC.messages[name].frame_id
    assert fast == CODEC.reference_encode(name, sig)
    assert CODEC.decode(fid, fast).signals == CODEC.reference_decode(name, fast)


@pytest.mark.parametrize("name", NAMES)
@settings(max_examples=300, deadline=None)
@given(payload=st.binary(min_size=8, max_size=8))
def test_fast_decode_equals_cantools_on_random_bytes(name, payload):
    spec = CODEC.messages[name]
    ref = CODEC.reference_decode(name, payload)
    narrowed = [sg for sg in spec.signals if not sg.is_float
                and not sg.raw_min <= int(round((ref[sg.name] - sg.offset) / sg.scale)) <= sg.raw_max]
    if narrowed:
        with pytest.raises(ProtocolError, match=f"{name}.*{narrowed[0].name}.*outside the DBC range"):
            CODEC.decode(spec.frame_id, payload)
        return
    fast = CODEC.decode(spec.frame_id, payload).signals
    assert fast.keys() == ref.keys()
    for k, v in ref.items():
        if isinstance(v, float) and math.isnan(v):
            assert math.isnan(fast[k])
        else:
            assert fast[k] == v and type(fast[k]) is type(v), k


@pytest.mark.parametrize("name", [n for n in NAMES if CODEC.messages[n].protected])
@settings(max_examples=100, deadline=None)
@given(data=st.data(), counter=st.integers(0, 15))
def test_counter_fills_alive_counter_and_cantools_crc(name, data, counter):
    sig = data.draw(raw_signals(name))
    del sig["CRC"], sig["AliveCounter"]
    spec = CODEC.messages[name]
    _, b = CODEC.encode(name, sig, counter=counter, session=0x0203)
    assert b[1] & 0x0F == counter
    assert b[0] == crc(b[1:], CODEC.data_id(name), 1, 0x03 if spec.e2e_session else 0)
    if not spec.e2e_extended:
        assert CODEC.check_e2e(name, b, 1, 0x0203)
    ref = CODEC.reference_encode(name, dict(sig, AliveCounter=counter, CRC=b[0]))
    assert ref == b


# ------------------------------------------------------------------ round trip, resolution, ranges
@pytest.mark.parametrize("name", NAMES)
@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_round_trip_within_resolution(name, data):
    spec = CODEC.messages[name]
    sig = {}
    for sg in spec.signals:
        if sg.name in {"CRC", "AliveCounter"} and spec.protected:
            continue
        if sg.is_float:
            sig[sg.name] = data.draw(st.floats(-1e30, 1e30, allow_nan=False))
        elif sg.is_integer:
            sig[sg.name] = data.draw(st.integers(sg.raw_min, sg.raw_max))
        else:
            sig[sg.name] = data.draw(st.floats(sg.minimum, sg.maximum, allow_nan=False))
    fid, b = CODEC.encode(name, sig, counter=7 if spec.protected else None)
    out = CODEC.decode(fid, b).signals
    for sg in spec.signals:
        if sg.name not in sig:
            continue
        if sg.is_float:
            assert out[sg.name] == struct.unpack("<f", struct.pack("<f", sig[sg.name]))[0]
        else:
            assert abs(out[sg.name] - sig[sg.name]) <= sg.scale / 2 * (1 + 1e-9), sg.name


def _numeric_signals():
    for n, spec in CODEC.messages.items():
        for sg in spec.signals:
            if spec.protected and sg.name in {"CRC", "AliveCounter"}:
                continue
            yield n, sg.name


def _base(name):
    spec = CODEC.messages[name]
    return {sg.name: (0.0 if sg.is_float else _raw_to_phys(sg, max(sg.raw_min, 0)))
            for sg in spec.signals if not (spec.protected and sg.name in {"CRC", "AliveCounter"})}


def _enc(name, sig):
    return CODEC.encode(name, sig, counter=0 if CODEC.messages[name].protected else None)


@pytest.mark.parametrize(("name", "signal"), list(_numeric_signals()))
def test_range_limits_and_non_finite(name, signal):
    sg = CODEC.messages[name].by_name[signal]
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(ProtocolError, match=f"{name}.*{signal}.*not finite"):
            _enc(name, dict(_base(name), **{signal: bad}))
    if sg.is_float:
        for v in (3.4028234663852886e38, -1e38, 1e-40):
            _, b = _enc(name, dict(_base(name), **{signal: v}))
        with pytest.raises(ProtocolError, match=f"{signal}.*float32"):
            _enc(name, dict(_base(name), **{signal: 1e39}))
        return
    for raw, beyond in ((sg.raw_max, sg.raw_max + 1), (sg.raw_min, sg.raw_min - 1)):
        v = _raw_to_phys(sg, raw)
        fid, b = _enc(name, dict(_base(name), **{signal: v}))
        assert CODEC.decode(fid, b).signals[signal] == pytest.approx(v, abs=1e-12)
        with pytest.raises(ProtocolError, match=f"{name} \\(0x[0-9a-f]{{3}}\\): signal {signal}: value"):
            _enc(name, dict(_base(name), **{signal: _raw_to_phys(sg, beyond)}))


def test_resolution_rounds_to_nearest_step():
    sp = CODEC.messages["TorqueSetpoint"]
    for tau, raw in ((0.0014, 1), (0.0016, 2), (-0.0016, -2), (1.23449, 1234), (1.23451, 1235)):
        _, b = CODEC.encode("TorqueSetpoint", {"TauD": tau, "TauDDot": 0.0, "TauDDdot": 0.0}, counter=0)
        assert CODEC._raw_of(sp.by_name["TauD"], b) == raw
    # TauDDot steps of 0.01 N m/s, TauDDdot of 1 N m/s^2 (a non-integral value is rounded, it is scaled)
    _, b = CODEC.encode("TorqueSetpoint", {"TauD": 0.0, "TauDDot": 0.016, "TauDDdot": 0.0}, counter=0)
    assert CODEC.decode(0x41, b).signals["TauDDot"] == pytest.approx(0.02)
    # scale-1 signals round too (like cantools); they decode to ints
    _, b = CODEC.encode("TorqueSetpoint", {"TauD": 0.0, "TauDDot": 0.0, "TauDDdot": 78956.6}, counter=0)
    assert CODEC.decode(0x41, b).signals["TauDDdot"] == 78957


def test_bench_ranges_fit_and_round_trip_within_resolution():
    # |tau| <= 30 N m; chirp to 20 Hz, 5 N m: tau_dot <= 2*pi*20*5 = 628 N m/s, tau_ddot <= 79e3 N m/s^2
    w = 2 * math.pi * 20
    for tau, td, tdd in ((30.0, 5 * w, 5 * w * w), (-30.0, -5 * w, -5 * w * w)):
        sp = frames.parse_torque_setpoint(CODEC, frames.torque_setpoint(CODEC, tau, td, tdd, 0)[1])
        assert (sp.tau_d_nm, sp.tau_d_dot_nm_s, sp.tau_d_ddot_nm_s2) == \
            (pytest.approx(tau, abs=5e-4), pytest.approx(td, abs=5e-3), pytest.approx(tdd, abs=0.5))
        mc = frames.parse_motor_command(CODEC, frames.motor_command(CODEC, tau, 0, 0)[1])
        assert mc.tau_m_nm == pytest.approx(tau, abs=5e-4)
        tl = frames.parse_driver_telemetry(CODEC, frames.driver_telemetry(CODEC, tau, tau, 1e10)[1])
        assert (tl.tau_s_nm, tl.tau_m_nm) == (pytest.approx(tau, abs=5e-4), pytest.approx(tau, abs=5e-4))
        assert tl.v == pytest.approx(1e10, rel=1e-6)  # a float32 signal
        frames.plant_truth(CODEC, tau, math.pi, 30.0, tau)


# ------------------------------------------------------------------ strictness
def test_wrong_length_unknown_id_and_bad_inputs():
    _, b = frames.torque_setpoint(CODEC, 1.0, 0.0, 0.0, 0)
    for bad in (b[:7], b + b"\x00", b""):
        with pytest.raises(ProtocolError, match=r"TorqueSetpoint \(0x041\): wrong length"):
            CODEC.decode(0x041, bad)
    for fid in (0x001, 0x7FF, 0x051):
        with pytest.raises(ProtocolError, match=f"{fid:#05x}: unknown ID"):
            CODEC.decode(fid, b)
    for fid in (0x800, -1, 1 << 29, "0x41", None):
        with pytest.raises(ProtocolError, match="not a standard 11-bit"):
            CODEC.decode(fid, b)
    with pytest.raises(ProtocolError, match="unknown message 'Nope'"):
        CODEC.encode("Nope", {})
    sig = {"TauD": 0.0, "TauDDot": 0.0, "TauDDdot": 0.0}
    with pytest.raises(ProtocolError, match="missing signal.*TauDDdot"):
        CODEC.encode("TorqueSetpoint", {"TauD": 0.0, "TauDDot": 0.0}, counter=0)
    with pytest.raises(ProtocolError, match="unknown signal.*'Foo'"):
        CODEC.encode("TorqueSetpoint", dict(sig, Foo=1), counter=0)
    with pytest.raises(ProtocolError, match="pass counter="):
        CODEC.encode("TorqueSetpoint", sig)
    with pytest.raises(ProtocolError, match="AliveCounter are filled from counter="):
        CODEC.encode("TorqueSetpoint", dict(sig, AliveCounter=1), counter=1)
    for ctr in (-1, 1.0):
        with pytest.raises(ProtocolError, match="alive counter must be an int in 0..15"):
            CODEC.encode("TorqueSetpoint", sig, counter=ctr)
    with pytest.raises(ProtocolError, match="alive counter must be an int in 0..15, got 16"):
        CODEC.encode("EncoderFeedback", {"Seq": 0, "MotorCounts": 0, "JointCounts": 0}, counter=16)
    with pytest.raises(ProtocolError, match="TauD: got the string .1. but the signal has no value table"):
        CODEC.encode("TorqueSetpoint", dict(sig, TauD="1"), counter=0)
    with pytest.raises(ProtocolError, match="'FLY' is not in the value table"):
        frames.driver_control(CODEC, "FLY", 0)
    with pytest.raises(ProtocolError, match="node id must be an int in 0..15"):
        CODEC.encode("TorqueSetpoint", sig, node_id=16, counter=0)


def test_decode_rejects_values_outside_value_table():
    # Command raw 9 is not in the value table (DBC range 0..5)
    fid, b = frames.driver_control(CODEC, "NOP", 0)
    forged = bytearray(b)
    forged[2] = 9
    with pytest.raises(ProtocolError, match=r"DriverControl \(0x031\): signal Command raw value 9"):
        CODEC.decode(fid, bytes(forged))
    # ParamId has the full 0..255 range so the driver can answer UNKNOWN_PARAM
    _, b = CODEC.encode("ParamSet", {"ParamId": 200, "Value": 1.0, "SeqHigh": 0}, counter=0)
    assert frames.parse_param_set(CODEC, b) == frames.ParamSetFrame(200, None, 1.0, 0, 0)


# ------------------------------------------------------------------ node ids
def test_node_id_mapping():
    sig = {"TauD": 0.5, "TauDDot": 0.0, "TauDDdot": 0.0}
    _, b1 = CODEC.encode("TorqueSetpoint", sig, counter=1)
    for node in range(16):
        fid, b = CODEC.encode("TorqueSetpoint", sig, node_id=node, counter=1)
        # the same signals; the CRC differs: the node is part of its context
        assert fid == 0x040 | node and b[1:] == b1[1:] and (b[0] == b1[0]) == (node == 1)
        d = CODEC.decode(fid, b)
        assert (d.name, d.node_id) == ("TorqueSetpoint", node)
        assert CODEC.frame_id("TorqueSetpoint", node) == fid
        assert CODEC.identify(fid) == ("TorqueSetpoint", node)
    assert CODEC.frame_id("Heartbeat", CODEC.node_ids["BENCH"]) == 0x70F
    assert CODEC.frame_id("Heartbeat", CODEC.node_ids["PLANT"]) == 0x70E
    assert CODEC.frame_id("Heartbeat") == 0x701


# ------------------------------------------------------------------ wire-layout helpers (from the DBC)
def test_split_id_ranges_and_field_reader_come_from_the_dbc():
    assert CODEC.split_id(CODEC.frame_id("Heartbeat", 14)) == (CODEC.spec("Heartbeat").message_class, 14)
    assert CODEC.signal_range("MotorCommand", "TauM") == (-32.768, 32.767)
    assert CODEC.symmetric_limit("TorqueSetpoint", "TauDDot") == pytest.approx(1310.71)
    read_echo = CODEC.field_reader("MotorCommand", "EchoSeq")
    for seq in (0, 1, 0x1234, 0xFFFF):
        _fid, data = frames.motor_command(CODEC, -1.5, seq, 3)
        assert read_echo(data) == seq == frames.parse_motor_command(CODEC, data).echo_seq
    with pytest.raises(ProtocolError, match="unsigned integer"):
        CODEC.field_reader("MotorCommand", "TauM")
