"""A profile that validates is never refused by the driver for range (issue 8, item 1): the schema
checks every driver-bound value against the driver's own table (bench.driver.core.PARAMS), as the
float32 it travels as; and the usual spellings of numbers (1e6) are numbers."""

from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bench.driver.core import DriverCore
from bench.errors import ConfigError
from bench.profiles import load_profile
from bench.protocol import Codec, frames
from bench.session import BenchFrames

CODEC = Codec.load()


def _driver_acks(profile) -> dict[str, str]:
    """Every ParamSet of the bench for ``profile``, answered by a real DriverCore in a session."""
    d = DriverCore(CODEC)
    out = d.on_frame(*frames.driver_control(CODEC, "OPEN_SESSION", 0, session=3), 0.0)
    bf = BenchFrames(CODEC, profile, request_tag=3)
    bf.start_session(frames.parse_session_grant(CODEC, out[0][1]).session)
    acks = {}
    for name, frame in bf.params():
        (ack_frame,) = d.on_frame(*frame, 0.0)
        acks[name] = frames.parse_param_ack(CODEC, ack_frame[1]).result
    return acks


@pytest.mark.parametrize("setting, field", [
    ("controller.eps_inv=0.5", "controller.eps_inv"), ("controller.eps_inv=1000000", "controller.eps_inv"),
    ("controller.eps_inv=1e6", "controller.eps_inv"), ("controller.model.J_kgm2=20", "controller.model.J_kgm2"),
    ("rig.J_kgm2=20", "rig.J_kgm2"), ("controller.rate_cutoff_hz=0.5", "controller.rate_cutoff_hz"),
    ("controller.Q=[[1e-7,0],[0,1]]", "controller.Q"),
])
def test_values_the_driver_would_refuse_are_refused_by_the_profile(setting, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.") + r".*outside the driver's range"):
        load_profile("step", [setting])


def test_exponent_spellings_are_numbers():
    assert load_profile("step", ["controller.eps_inv=1e3"]).controller.eps_inv == 1000.0
    assert load_profile("step", ["controller.eps_inv=1.1E+3"]).controller.eps_inv == 1100.0


def test_every_shipped_profile_is_accepted_by_the_driver():
    for name in ("step", "sine", "chirp", "chirp_ff", "square", "weighted_sine", "hold_push"):
        acks = _driver_acks(load_profile(name))
        assert set(acks.values()) == {"OK"}, (name, acks)


def _edge(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.one_of(st.sampled_from([lo, hi, lo * 0.999, hi * 1.001, math.nextafter(lo, 0), math.nextafter(hi, math.inf)]),
                     st.floats(lo * 0.5, hi * 2.0))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(eps=_edge(1.0, 1e5), tau=_edge(1e-3, 32.0), j=_edge(1e-6, 10.0), b=_edge(1e-6, 1e3), k=_edge(1e-3, 1e6),
       cutoff=_edge(1.0, 1e6), to=_edge(1e-4, 2.0))
def test_whatever_validates_the_driver_takes(eps, tau, j, b, k, cutoff, to):
    sets = [f"controller.eps_inv={eps!r}", f"controller.tau_max={tau!r}", f"controller.model.J_kgm2={j!r}",
            f"controller.model.b_nms={b!r}", f"controller.model.k_nm_per_rad={k!r}",
            f"controller.rate_cutoff_hz={cutoff!r}", f"timeouts.setpoint_s={max(to, 0.001)!r}",
            f"timeouts.encoder_s={to!r}", "setpoint.signal.amplitude_nm=0.001"]
    try:
        prof = load_profile("step", sets)
    except ConfigError as exc:
        assert any(w in str(exc) for w in ("outside the driver's range", "must be", "driver refuses")), exc
        return  # refused by the profile, naming why: the driver is never asked
    acks = _driver_acks(prof)
    assert set(acks.values()) == {"OK"}, acks


def test_the_range_edges_themselves_validate_and_are_taken():
    """The property above is not vacuous: values at the edges of every range pass both checks."""
    prof = load_profile("step", ["controller.eps_inv=100000", "controller.tau_max=0.001", "controller.model.J_kgm2=10",
                                 "controller.model.b_nms=0.0000011", "controller.model.k_nm_per_rad=1000000",
                                 "controller.rate_cutoff_hz=1", "timeouts.setpoint_s=2", "timeouts.encoder_s=0.0002",
                                 "setpoint.signal.amplitude_nm=0.001"])
    assert set(_driver_acks(prof).values()) == {"OK"}
    # 1e-6 itself is below the edge once it is a float32 (9.99999997e-07): the profile says so, as the driver would
    from bench.driver.core import check_param
    import struct

    assert check_param("MODEL_B", struct.unpack("<f", struct.pack("<f", 1e-6))[0]) is None
    with pytest.raises(ConfigError, match="controller.model.b_nms"):
        load_profile("step", ["controller.model.b_nms=0.000001"])


def test_a_timeout_the_driver_refuses_at_a_high_rate_is_refused_by_the_profile():
    """Before the one table, a 20 kHz profile with a 50 us encoder timeout validated (the schema only
    asked for one control period) and the driver then refused ENCODER_TIMEOUT (its floor is 1e-4 s)."""
    sets = ["controller.rate_hz=20000", "setpoint.rate_hz=20000", "timeouts.encoder_s=0.00005"]
    with pytest.raises(ConfigError, match=r"timeouts\.encoder_s.*outside the driver's range.*ENCODER_TIMEOUT"):
        load_profile("step", sets)
    prof = load_profile("step", sets[:2] + ["timeouts.encoder_s=0.00011"])  # (1e-4 itself is below it as a float32)
    assert set(_driver_acks(prof).values()) == {"OK"}


def test_the_table_and_the_dbc_value_table_name_the_same_parameters(monkeypatch):
    from bench.driver import params

    ids = params.wire_ids(CODEC)
    assert sorted(ids) == sorted(params.PARAMS) and len(set(ids.values())) == len(ids)
    assert set(params.SENT) <= set(params.PARAMS)
    # a DBC with one more (or one fewer) ParamId than the table is refused, naming the difference
    extra = {**CODEC.choices("ParamSet", "ParamId"), 250: "NEW_GAIN"}
    monkeypatch.setattr(CODEC, "choices", lambda msg, sig: extra)
    with pytest.raises(ConfigError, match="NEW_GAIN"):
        params.wire_ids(CODEC)


def test_what_the_bench_sends_is_read_from_the_profile_paths_of_the_table():
    """The ParamSet stream, the schema and the batch read one function: a profile field moves the value."""
    from bench.driver.params import delivered, profile_values
    from bench.session import driver_params

    p = load_profile("step", ["controller.eps_inv=777", "controller.Q=[[2,0.5],[0.5,3]]", "timeouts.encoder_s=0.001",
                              "controller.rate_cutoff_hz=.inf", "controller.tau_max=.inf"])
    v = profile_values(p)
    assert (v["EPS_INV"], v["Q11"], v["Q12"], v["Q22"], v["ENCODER_TIMEOUT"]) == (777.0, 2.0, 0.5, 3.0, 0.001)
    assert v["RATE_CUTOFF"] == 3.0e38 and v["TAU_MAX"] == 32.0 and v["LOCKSTEP_PERIOD"] == p.setpoint_decimation
    assert driver_params(p, lockstep=False)["LOCKSTEP_PERIOD"] == 0.0
    assert delivered(p)["ENCODER_TIMEOUT"] == pytest.approx(0.001, rel=1e-7) and delivered(p)["FEEDFORWARD"] is False
