"""FaultyBus on python-can's virtual bus (via bench.transport) with the real codec and a fake clock.

Every fault does exactly what it says on the wire inside its window and nothing outside it; each
corruption is caught by the protocol's E2E check or decode; bad values pass the CRC. Time is a fake
clock advanced by the test: nothing sleeps to synchronise.
"""

from __future__ import annotations

import itertools
import json
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bench.errors import ProtocolError
from bench.faults import FaultyBus, check_faults, read_log
from bench.protocol import Codec, Verdict, frames
from bench.transport import open_bus, resolve_bus_config

CODEC = Codec.load()
SP = CODEC.spec("TorqueSetpoint")
SP_CLASS = SP.message_class
_chan = itertools.count()


class FakeClock:
    def __init__(self, t: float = 0.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def buses():
    """(tx, rx): two virtual buses on a fresh channel; tx is what FaultyBus wraps."""
    ch = f"faults-{next(_chan)}"
    tx = open_bus(resolve_bus_config("virtual", ch))
    rx = open_bus(resolve_bus_config("virtual", ch))
    yield tx, rx
    tx.close()
    rx.close()


def drain(rx):
    out = []
    while (f := rx.recv(0)) is not None:
        out.append(f)
    return out


def setpoint(k: int) -> tuple[int, bytes]:
    """Setpoint k of the stream (frame count k: the low nibble on the wire, bits 4..11 in the CRC)."""
    return frames.torque_setpoint(CODEC, 0.001 * k, 0.0, 0.0, k)


def sp_crc_ok(data: bytes, k: int) -> bool:
    """True if ``data`` has the CRC of setpoint number k (node 1, no session)."""
    return len(data) == 8 and CODEC.compute_crc("TorqueSetpoint", data, 1, 0, k) == data[0]


def stream(fb, clock, n, dt, make=setpoint, rx=None):
    """Send frame k at t = k*dt (k < n); returns [(k, t_sent, [(t_rx, frame), ...]), ...]."""
    got = []
    for k in range(n):
        clock.t = k * dt
        fb.send(*make(k))
        if rx is not None:
            got.extend((clock.t, f) for f in drain(rx))
    return got


def make_bus(tx, faults, clock, **kw):
    return FaultyBus(tx, faults, codec=CODEC, clock=clock, t0=0.0, **kw)


# window [1.0, 2.0) with frames every 0.125 s (exact binary fractions): frames 8..15 are inside
DT = 0.125
N = 24
IN = set(range(8, 16))
WIN = {"t_start_s": 1.0, "t_end_s": 2.0}


def k_of(data: bytes) -> int:
    return round(CODEC.decode(SP.frame_id, data).signals["TauD"] * 1000)


# ------------------------------------------------------------------ drop, delay, duplicate, reorder
def test_drop_every_second_frame_in_window_only(buses):
    tx, rx = buses
    clock = FakeClock()
    fb = make_bus(tx, [{"type": "drop", "node": "bench", "message": "TorqueSetpoint", "every_n": 2, **WIN}], clock)
    stream(fb, clock, N, DT)
    got = [k_of(f.data) for f in drain(rx)]
    dropped = {9, 11, 13, 15}
    assert got == [k for k in range(N) if k not in dropped]
    assert [(i.type, i.t_s, i.sent, i.t_sent_s) for i in fb.injections] == \
        [("drop", k * DT, (), None) for k in sorted(dropped)]
    assert [i.original for i in fb.injections] == [setpoint(k)[1] for k in sorted(dropped)]


def test_drop_other_messages_untouched(buses):
    tx, rx = buses
    clock = FakeClock(1.5)
    fb = make_bus(tx, [{"type": "drop", "node": "bench", "message": "TorqueSetpoint"}], clock)
    ctl = frames.driver_control(CODEC, "ENABLE", 3)
    fb.send(*ctl)
    fb.send(*setpoint(1))
    assert [(f.arbitration_id, f.data) for f in drain(rx)] == [ctl]


def test_delay_holds_each_frame_at_least_delay_s(buses):
    tx, rx = buses
    clock = FakeClock()
    delay = 0.3
    fb = make_bus(tx, [{"type": "delay", "node": "bench", "message": "TorqueSetpoint", "delay_s": delay, **WIN}], clock)
    arrivals: dict[int, float] = {}
    t = 0.0
    k = 0
    while t < 4.0:  # fine time steps; a frame every DT; releases come from send or service
        clock.t = t
        if k < N and abs(t - k * DT) < 1e-9:
            fb.send(*setpoint(k))
            k += 1
        fb.service()
        for f in drain(rx):
            arrivals[k_of(f.data)] = clock.t
        t = round(t + 0.025, 6)
    assert sorted(arrivals) == list(range(N))
    for k, t_rx in arrivals.items():
        if k in IN:
            assert delay - 1e-9 <= t_rx - k * DT <= delay + 0.025 + 1e-9
        else:
            assert t_rx == k * DT
    assert [i.original for i in fb.injections] == [setpoint(k)[1] for k in sorted(IN)]
    assert all(i.t_sent_s - i.t_s >= delay - 1e-9 for i in fb.injections)


def test_delay_released_by_recv(buses):
    tx, rx = buses
    clock = FakeClock(0.0)
    fb = make_bus(tx, [{"type": "delay", "node": "bench", "delay_s": 0.01}], clock)
    fb.send(*setpoint(1))
    assert fb.recv(0.0) is None and drain(rx) == []
    clock.t = 0.0099
    fb.recv(0.0)
    assert drain(rx) == []
    clock.t = 0.01
    fb.recv(0.0)
    assert [f.data for f in drain(rx)] == [setpoint(1)[1]]


class _WaitingBus:
    """The inner bus of a node blocked in recv: each wait advances the fake clock by its full length
    (nothing arrives) and is recorded; everything else is the real virtual bus."""

    def __init__(self, inner, clock: FakeClock) -> None:
        self._inner, self._clock = inner, clock
        self.waits: list[float | None] = []

    def recv(self, timeout):
        self.waits.append(timeout)
        self._clock.t += timeout
        return None

    def __getattr__(self, name):
        return getattr(self._inner, name)


def test_recv_waits_no_longer_than_the_next_release(buses):
    """A node blocked in recv(0.2) waits in its bus only until the delayed frame is due (0.02 s),
    releases it then, and waits out the rest of its timeout."""
    tx, rx = buses
    clock = FakeClock(0.0)
    inner = _WaitingBus(tx, clock)
    fb = make_bus(inner, [{"type": "delay", "node": "bench", "delay_s": 0.02}], clock)
    fb.send(*setpoint(1))
    assert fb.recv(0.2) is None
    assert [f.data for f in drain(rx)] == [setpoint(1)[1]]
    (inj,) = fb.injections
    assert inj.t_sent_s == pytest.approx(0.02)  # on time, not when the 0.2 s wait ended
    assert inner.waits == pytest.approx([0.02, 0.18])


def test_duplicate_copies_back_to_back(buses):
    tx, rx = buses
    clock = FakeClock()
    fb = make_bus(tx, [{"type": "duplicate", "node": "bench", "message": "TorqueSetpoint", "copies": 2,
                        "every_n": 3, **WIN}], clock)
    stream(fb, clock, N, DT)
    got = [k_of(f.data) for f in drain(rx)]
    expect = []
    for k in range(N):
        expect += [k] * (3 if k in (10, 13) else 1)
    assert got == expect
    assert [(i.type, i.detail["copies"], len(i.sent)) for i in fb.injections] == [("duplicate", 2, 3)] * 2
    rcv = CODEC.e2e_receiver("TorqueSetpoint")
    verdicts = [rcv.check(setpoint(k)[1], 0.0) for k in got]
    assert verdicts.count(Verdict.REPEATED) == 4


def test_reorder_swaps_pairs_and_the_receiver_sees_it(buses):
    tx, rx = buses
    clock = FakeClock()
    fb = make_bus(tx, [{"type": "reorder", "node": "bench", "message": "TorqueSetpoint", **WIN}], clock)
    stream(fb, clock, N, DT)
    got = [k_of(f.data) for f in drain(rx)]
    assert got == [*range(8), 9, 8, 11, 10, 13, 12, 15, 14, *range(16, N)]
    assert [k_of(i.original) for i in fb.injections] == [8, 10, 12, 14]
    rcv = CODEC.e2e_receiver("TorqueSetpoint")
    verdicts = [rcv.check(setpoint(k)[1], 0.0) for k in got]
    # each pair's late first frame is behind the stream: refused, and the receiver does not go back
    assert [k for k, v in zip(got, verdicts) if v is not Verdict.OK] == [8, 10, 12, 14]


def test_reorder_releases_after_max_hold(buses):
    tx, rx = buses
    clock = FakeClock()
    fb = make_bus(tx, [{"type": "reorder", "node": "bench", "max_hold_s": 0.05}], clock)
    fb.send(*setpoint(1))
    clock.t = 0.04
    fb.service()
    assert drain(rx) == []
    clock.t = 0.05
    fb.service()
    assert [f.data for f in drain(rx)] == [setpoint(1)[1]]


def test_close_flushes_held_frames(buses):
    tx, rx = buses
    clock = FakeClock()
    fb = make_bus(tx, [{"type": "delay", "node": "bench", "delay_s": 5.0}], clock)
    fb.send(*setpoint(1))
    fb.close()
    assert [f.data for f in drain(rx)] == [setpoint(1)[1]]
    assert fb.injections[0].t_sent_s == 0.0


# ------------------------------------------------------------------ corruption, caught by the protocol
def _corrupt(buses, how, **kw):
    tx, rx = buses
    clock = FakeClock()
    fb = make_bus(tx, [{"type": "corrupt", "how": how, "node": "bench", "message": "TorqueSetpoint", **WIN, **kw}],
                  clock)
    stream(fb, clock, N, DT)
    return fb, drain(rx)


@pytest.mark.parametrize("bit", [None, 0, 7, 8, 11, 12, 40, 63])
def test_bit_flip_is_a_crc_mismatch(buses, bit):
    fb, got = _corrupt(buses, "bit_flip", bit=bit, seed=3)
    assert len(got) == N
    for k, f in enumerate(got):
        ok = sp_crc_ok(f.data, k)
        if k in IN:
            assert not ok and sum(bin(a ^ b).count("1") for a, b in zip(f.data, setpoint(k)[1])) == 1
        else:
            assert ok and f.data == setpoint(k)[1]
    assert len(fb.injections) == len(IN)
    assert all(i.how == "bit_flip" and (bit is None or i.detail["bit"] == bit) for i in fb.injections)


def test_every_single_bit_flip_is_detected():
    for k in range(16):
        fid, data = setpoint(k)
        for bit in range(64):
            b = bytearray(data)
            b[bit // 8] ^= 1 << (bit % 8)
            assert CODEC.e2e_receiver("TorqueSetpoint").check(bytes(b), 0.0) is Verdict.CRC_ERROR


def test_wrong_dlc_fails_decode(buses):
    fb, got = _corrupt(buses, "wrong_dlc", dlc=5)
    for k, f in enumerate(got):
        if k in IN:
            assert len(f.data) == 5
            with pytest.raises(ProtocolError, match="wrong length"):
                CODEC.decode(f.arbitration_id, f.data)
            assert CODEC.e2e_receiver("TorqueSetpoint").check(f.data, 0.0) is Verdict.CRC_ERROR
        else:
            assert CODEC.decode(f.arbitration_id, f.data).name == "TorqueSetpoint"


def test_stale_counter_is_refused_with_an_otherwise_valid_crc(buses):
    fb, got = _corrupt(buses, "stale_counter")
    rcv = CODEC.e2e_receiver("TorqueSetpoint")
    verdicts = [rcv.check(f.data, 0.0) for f in got]
    # only the counter is wrong: the CRC is the one of a frame with that counter in the original's context
    assert all(sp_crc_ok(f.data, k - (k & 0xF) + (f.data[1] & 0xF)) for k, f in enumerate(got))
    assert [k for k, v in enumerate(verdicts) if v is not Verdict.OK] == sorted(IN) + [16]
    assert all((got[k].data[1] & 0xF) == 7 for k in IN)  # frozen at the last counter before the window
    # apart from the counter (and CRC) the payload is the original
    assert all(got[k].data[2:] == setpoint(k)[1][2:] for k in IN)
    assert verdicts[16] is Verdict.WRONG_SEQUENCE  # the real counter jumped on meanwhile (0 after 7)


def test_bad_crc_is_a_crc_error(buses):
    fb, got = _corrupt(buses, "bad_crc", every_n=2)
    rcv = CODEC.e2e_receiver("TorqueSetpoint")
    verdicts = [rcv.check(f.data, 0.0) for f in got]
    assert [k for k, v in enumerate(verdicts) if v is Verdict.CRC_ERROR] == [9, 11, 13, 15]
    assert all(got[k].data[1:] == setpoint(k)[1][1:] for k in range(N))


def test_stale_and_bad_crc_skip_unprotected_frames_on_wildcard(buses):
    tx, rx = buses
    clock = FakeClock()
    fb = make_bus(tx, [{"type": "corrupt", "how": "bad_crc", "node": "plant", "message": "*"}], clock)
    truth = frames.plant_truth(CODEC, 1.0, 0.1, 0.2, 0.0)
    fb.send(*truth)
    assert [(f.arbitration_id, f.data) for f in drain(rx)] == [truth] and fb.injections == []


# ------------------------------------------------------------------ bad values with a valid CRC
def test_out_of_range_setpoint_passes_e2e_and_decodes_to_the_limit(buses):
    tx, rx = buses
    clock = FakeClock()
    fb = make_bus(tx, [{"type": "out_of_range", "node": "bench", "message": "TorqueSetpoint", **WIN}], clock)
    stream(fb, clock, N, DT)
    got = drain(rx)
    rcv = CODEC.e2e_receiver("TorqueSetpoint")
    assert all(rcv.check(f.data, 0.0) is Verdict.OK for f in got)  # CRC and counter valid
    for k, f in enumerate(got):
        s = CODEC.decode(f.arbitration_id, f.data).signals
        if k in IN:
            assert s["TauD"] == pytest.approx(32.767) and s["TauDDot"] == pytest.approx(1310.71)
            assert s["TauDDdot"] == 131071 and (f.data[1] & 0xF) == k % 16
        else:
            assert f.data == setpoint(k)[1]


def test_out_of_range_min_on_one_signal(buses):
    tx, rx = buses
    fb = make_bus(tx, [{"type": "out_of_range", "node": "bench", "message": "TorqueSetpoint",
                        "signals": ["TauD"], "extreme": "min"}], FakeClock())
    fb.send(*frames.torque_setpoint(CODEC, 1.0, 2.0, 3.0, 5))
    (f,) = drain(rx)
    s = CODEC.decode(f.arbitration_id, f.data).signals
    assert sp_crc_ok(f.data, 5)
    assert s["TauD"] == pytest.approx(-32.768) and s["TauDDot"] == pytest.approx(2.0) and s["TauDDdot"] == 3


def test_out_of_range_field_max_is_refused_by_decode(buses):
    tx, rx = buses
    fb = make_bus(tx, [{"type": "out_of_range", "node": "bench", "message": "DriverControl",
                        "signals": ["Command"], "extreme": "field_max"}], FakeClock())
    fb.send(*frames.driver_control(CODEC, "ENABLE", 2))
    (f,) = drain(rx)
    assert CODEC.check_e2e("DriverControl", f.data)
    with pytest.raises(ProtocolError, match="outside the DBC range"):
        CODEC.decode(f.arbitration_id, f.data)


@pytest.mark.parametrize("value,check", [("nan", math.isnan), ("inf", lambda v: v == math.inf),
                                         ("-inf", lambda v: v == -math.inf)])
def test_nonfinite_param_set(buses, value, check):
    tx, rx = buses
    fb = make_bus(tx, [{"type": "nonfinite", "node": "bench", "message": "ParamSet", "value": value}], FakeClock())
    fb.send(*frames.param_set(CODEC, "TAU_MAX", 5.0, 4))
    (f,) = drain(rx)
    assert CODEC.e2e_receiver("ParamSet").check(f.data, 0.0) is Verdict.OK
    assert check(frames.parse_param_set(CODEC, f.data).value)
    assert frames.parse_param_set(CODEC, f.data).param_name == "TAU_MAX" and (f.data[1] & 0xF) == 4


def test_nonfinite_insert_mode_keeps_the_stream_in_sequence(buses):
    tx, rx = buses
    clock = FakeClock()
    fb = make_bus(tx, [{"type": "nonfinite", "node": "bench", "message": "ParamSet", "rate_hz": 4.0,
                        "t_start_s": 0.1, "t_end_s": 1.0}], clock)
    rcv = CODEC.e2e_receiver("ParamSet")
    values = []
    for k in range(20):  # a genuine ParamSet every 0.1 s, counters 0, 1, 2, ...
        clock.t = k * 0.1
        fb.send(*frames.param_set(CODEC, "EPS_INV", 900.0, k % 16))
        for f in drain(rx):
            assert rcv.check(f.data, 0.0) is Verdict.OK
            values.append(frames.parse_param_set(CODEC, f.data).value)
    assert sum(math.isnan(v) for v in values) == 4  # t = 0.1, 0.35, 0.6, 0.85
    assert values.count(900.0) == 20
    assert [i.t_s for i in fb.injections] == pytest.approx([0.1, 0.4, 0.6, 0.9])
    assert all(i.original is None and i.type == "nonfinite" for i in fb.injections)


# ------------------------------------------------------------------ generated traffic
def test_flood_rate_and_window(buses):
    tx, rx = buses
    clock = FakeClock()
    fb = make_bus(tx, [{"type": "flood", "node": "plant", "rate_hz": 1000.0, "id": 0, "payload": [1, 2, 3],
                        "t_start_s": 0.5, "t_end_s": 1.5}], clock)
    times = []
    for ms in range(2001):
        clock.t = ms / 1000.0
        fb.service()
        times += [clock.t for f in drain(rx) if f.arbitration_id == 0 and f.data == b"\x01\x02\x03"]
    assert len(times) == 1000 and min(times) == 0.5 and max(times) < 1.5
    assert len(fb.injections) == 1000 and fb.counts() == {"flood": 1000}


def test_flood_after_a_stall_does_not_burst(buses):
    tx, rx = buses
    clock = FakeClock()
    fb = make_bus(tx, [{"type": "flood", "node": "plant", "rate_hz": 10000.0}], clock, max_burst=16)
    assert len(drain(rx)) == 1  # the frame due at t = 0, sent when armed
    clock.t = 1.0
    fb.service()
    assert len(drain(rx)) == 16
    clock.t = 1.001
    fb.service()
    assert 9 <= len(drain(rx)) <= 11


def test_foreign_ids(buses):
    tx, rx = buses
    clock = FakeClock()
    fb = make_bus(tx, [{"type": "foreign", "node": "bench", "rate_hz": 500.0, "t_end_s": 1.0}], clock)
    for ms in range(1500):
        clock.t = ms / 1000.0
        fb.send(*setpoint(ms)) if ms % 100 == 0 else fb.service()
    got = [f for f in drain(rx) if f.arbitration_id != SP.frame_id]
    assert len(got) == 500
    real, unknown = [], []
    for f in got:
        try:
            name, node = CODEC.identify(f.arbitration_id)
        except ProtocolError:
            unknown.append(f)
            continue
        real.append((name, node, f))
        assert node not in (1, CODEC.node_ids["PLANT"], CODEC.node_ids["BENCH"])
        spec = CODEC.spec(name)  # valid frames (for their own node), wrong node
        assert not spec.protected or CODEC.compute_crc(name, f.data, node, 0, f.data[1] & 0xF) == f.data[0]
    assert real and unknown
    assert {n for n, _, _ in real} == set(CODEC.messages)


def test_foreign_counters_count(buses):
    tx, rx = buses
    clock = FakeClock()
    fb = make_bus(tx, [{"type": "foreign", "node": "bench", "rate_hz": 100.0, "message": "TorqueSetpoint",
                        "node_ids": [3], "unknown_ids": False}], clock)
    for ms in range(0, 200, 10):
        clock.t = ms / 1000.0
        fb.service()
    got = drain(rx)
    assert {f.arbitration_id for f in got} == {SP.frame_id_for(3)}
    rcv = CODEC.e2e_receiver("TorqueSetpoint", node_id=3)
    assert all(rcv.check(f.data, 0.0) is Verdict.OK for f in got) and len(got) == 20


# ------------------------------------------------------------------ the log, arming, pass-through
def test_log_is_complete(buses, tmp_path):
    tx, rx = buses
    clock = FakeClock()
    seen = []
    faults = [
        {"type": "drop", "node": "bench", "message": "TorqueSetpoint", "every_n": 4, **WIN},
        {"type": "corrupt", "how": "bad_crc", "node": "bench", "message": "TorqueSetpoint", "every_n": 3, **WIN},
        {"type": "duplicate", "node": "bench", "message": "DriverControl", "t_start_s": 1.0},
        {"type": "flood", "node": "bench", "rate_hz": 8.0, "t_start_s": 0.0, "t_end_s": 1.0, "id": 5},
        {"type": "kill_process", "target": "plant", "t_start_s": 1.0},  # ignored by the bus
        {"type": "drop", "node": "driver", "message": "MotorCommand"},  # another node's: ignored
    ]
    fb = make_bus(tx, faults, clock, log=seen.append, node="bench")
    for k in range(N):
        clock.t = k * DT
        fb.send(*setpoint(k))
        if k % 4 == 0:
            fb.send(*frames.driver_control(CODEC, "NOP", k % 16))
    wire = drain(rx)
    assert seen == fb.injections
    c = fb.counts()
    assert c == {"drop": 2, "corrupt:bad_crc": 2, "duplicate": 4, "flood": 8}
    n_sp = sum(1 for f in wire if f.arbitration_id == SP.frame_id)
    assert n_sp == N - c["drop"]
    assert sum(1 for f in wire if f.arbitration_id == 5) == 8
    path = tmp_path / "faults.jsonl"
    fb.write_log(path)
    rows = read_log(path)
    assert rows == [json.loads(json.dumps(i.as_dict())) for i in fb.injections]
    for r, i in zip(rows, fb.injections):
        assert {"t_s", "type", "message", "arbitration_id", "original", "sent"} <= set(r)
        assert r["arbitration_id"] == i.arbitration_id and r["t_s"] == i.t_s
    drop_rows = [r for r in rows if r["type"] == "drop"]
    assert [r["t_s"] for r in drop_rows] == [11 * DT, 15 * DT] and all(r["sent"] == [] for r in drop_rows)
    assert all(r["message"] == "TorqueSetpoint" for r in drop_rows)
    bad = [r for r in rows if r["type"] == "corrupt"]
    assert all(r["original"] != r["sent"][0] for r in bad)


def test_arm_on_first_setpoint(buses):
    tx, rx = buses
    clock = FakeClock(100.0)
    fb = FaultyBus(tx, [{"type": "drop", "node": "bench", "message": "*", "t_start_s": 0.0, "t_end_s": 1.0}],
                   codec=CODEC, clock=clock, arm_on="TorqueSetpoint")
    fb.send(*frames.driver_control(CODEC, "NOP", 0))  # before arming: untouched
    assert len(drain(rx)) == 1 and not fb.armed
    fb.send(*setpoint(0))  # arms at t0 = 100 and is itself dropped
    assert fb.t0 == 100.0 and drain(rx) == []
    clock.t = 101.0
    fb.send(*setpoint(1))
    assert len(drain(rx)) == 1


def test_arm_on_received_frame(buses):
    tx, rx = buses
    clock = FakeClock(5.0)
    fb = FaultyBus(rx, [{"type": "drop", "node": "driver", "message": "MotorCommand"}], codec=CODEC,
                   clock=clock, arm_on="TorqueSetpoint")
    tx.send(*setpoint(0))
    f = fb.recv(0.0)
    assert f is not None and f.data == setpoint(0)[1]  # received frames are never altered
    assert fb.t0 == 5.0


def test_no_faults_is_the_inner_bus(buses):
    tx, rx = buses
    fb = FaultyBus(tx, [{"type": "kill_process", "target": "plant"}], codec=CODEC)
    assert fb.send == tx.send and fb.recv == tx.recv and fb.config is tx.config
    fb.send(*setpoint(1))
    assert len(drain(rx)) == 1


# ------------------------------------------------------------------ fuzz: never raises
_nodes = st.sampled_from(["plant", "driver", "bench"])
_window = st.tuples(st.floats(0, 2), st.one_of(st.none(), st.floats(0.01, 2))).map(
    lambda w: {"t_start_s": w[0], "t_end_s": None if w[1] is None else w[0] + w[1]})
_sel = st.one_of(st.builds(lambda n: {"every_n": n}, st.integers(1, 4)),
                 st.builds(lambda p, s: {"probability": p, "seed": s}, st.floats(0, 1), st.integers(0, 9)))
_any_msg = {"message": "*"}


def _spec_strategy():
    frame = st.one_of(
        st.just({"type": "drop"}),
        st.builds(lambda d: {"type": "delay", "delay_s": d}, st.floats(0.001, 0.5)),
        st.builds(lambda c: {"type": "duplicate", "copies": c}, st.integers(1, 3)),
        st.builds(lambda h: {"type": "reorder", "max_hold_s": h}, st.floats(0.001, 0.5)),
        st.builds(lambda b: {"type": "corrupt", "how": "bit_flip", "bit": b}, st.one_of(st.none(), st.integers(0, 63))),
        st.builds(lambda d: {"type": "corrupt", "how": "wrong_dlc", "dlc": d}, st.integers(0, 7)),
        st.just({"type": "corrupt", "how": "stale_counter"}),
        st.just({"type": "corrupt", "how": "bad_crc"}),
        st.builds(lambda e: {"type": "out_of_range", "extreme": e}, st.sampled_from(["max", "min", "field_max", "field_min"])),
        st.builds(lambda v: {"type": "nonfinite", "value": v}, st.sampled_from(["nan", "inf", "-inf"])),
    )
    frame_spec = st.builds(lambda f, n, w, s: {**f, "node": n, **_any_msg, **w, **s}, frame, _nodes, _window, _sel)
    gen_spec = st.one_of(
        st.builds(lambda n, w, r, i, p: {"type": "flood", "node": n, **w, "rate_hz": r, "id": i, "payload": p},
                  _nodes, _window, st.floats(1, 2000), st.integers(0, 0x7FF), st.binary(max_size=8).map(bytes.hex)),
        st.builds(lambda n, w, r, u: {"type": "foreign", "node": n, **w, "rate_hz": r, "unknown_ids": u},
                  _nodes, _window, st.floats(1, 2000), st.booleans()),
        st.builds(lambda n, w, r, m: {"type": "nonfinite", "node": n, **w, "rate_hz": r, "message": m},
                  _nodes, _window, st.floats(1, 500), st.sampled_from(["ParamSet", "ParamAck", "DriverTelemetry"])),
        st.builds(lambda n, w, r, m: {"type": "out_of_range", "node": n, **w, "rate_hz": r, "message": m},
                  _nodes, _window, st.floats(1, 500), st.sampled_from(sorted(CODEC.messages))),
    )
    return st.lists(st.one_of(frame_spec, gen_spec), min_size=1, max_size=6)


_frames = st.lists(st.tuples(st.one_of(st.integers(0, 0x7FF),
                                       st.sampled_from([s.frame_id for s in CODEC.messages.values()])),
                             st.binary(max_size=8), st.floats(0, 0.05)),
                   max_size=40)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(specs=_spec_strategy(), traffic=_frames, node=st.one_of(st.none(), _nodes))
def test_faulty_bus_never_raises(specs, traffic, node):
    ch = f"faults-fuzz-{next(_chan)}"
    tx = open_bus(resolve_bus_config("virtual", ch))
    rx = open_bus(resolve_bus_config("virtual", ch))
    clock = FakeClock()
    fb = FaultyBus(tx, check_faults(specs), codec=CODEC, clock=clock, t0=0.0, node=node)
    for fid, data, dt in traffic:
        clock.t += dt
        fb.send(fid, data)
        fb.recv(0.0)
        fb.service()
    clock.t += 1.0
    fb.service()
    fb.close()
    for inj in fb.injections:
        json.dumps(inj.as_dict())
    drain(rx)
    rx.close()
