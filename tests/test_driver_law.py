"""bench.driver.law.TorqueLaw through its public API: one driver's tick is the configured controller fed
the rate estimate and the setpoint in effect, clamped to the largest MotorCommand value within tau_max;
a batch's element i is exactly the single driver of config[i]; telemetry values are clipped to their frame.

(The law inside the driver, frames in and frames out: tests/test_driver_core*.py. The references here
are the controllers and the estimator of bench.control built by hand from the configuration.)"""

from __future__ import annotations

import math
from dataclasses import replace
from decimal import Decimal

import numpy as np
import pytest

from bench.control import PdDobTorque, PdTorque, RateEstimator, ResClfQp, setpoint_in_effect
from bench.driver.core import DriverConfig
from bench.driver.law import FLOAT32_MAX, TorqueLaw
from bench.errors import ConfigError
from bench.protocol import Codec

_CODEC = Codec.load()
RES = _CODEC.spec("MotorCommand").by_name["TauM"].resolution  # 0.001 N m
TAU_S_RANGE = _CODEC.signal_range("DriverTelemetry", "TauS")

# (theta rad, steps, tau_d, tau_d_dot, tau_d_ddot, age ticks): a step, a lost frame, a ramp, saturation
# both ways (|tau_d| far beyond tau_max), a feedforward ramp several ticks after its setpoint
TICKS = [
    (0.0, 1, 1.0, 0.0, 0.0, 0),
    (0.001, 1, 1.0, 0.0, 0.0, 1),
    (0.003, 3, 2.0, 40.0, 0.0, 0),
    (0.004, 1, 2.0, 40.0, 900.0, 4),
    (-0.002, 2, -25.0, -300.0, 0.0, 2),
    (0.05, 1, 28.0, 500.0, -2000.0, 3),
    (0.02, 1, -0.5, 0.0, 0.0, 0),
]


def law(cfg: DriverConfig | list[DriverConfig]) -> TorqueLaw:
    return TorqueLaw(cfg, RES, TAU_S_RANGE)


def reference_controller(c: DriverConfig):
    """The controller a driver of ``c`` should run, built from its fields without the law."""
    if c.controller_kind == 1:
        return PdTorque(c.J_kgm2, c.b_nms, c.k_nm_per_rad, c.pd_kp, c.pd_kd, c.tau_max)
    if c.controller_kind == 2:
        return PdDobTorque(c.J_kgm2, c.b_nms, c.k_nm_per_rad, c.pd_kp, c.pd_kd, c.tau_max, c.dob_cutoff_hz,
                           1.0 / c.control_rate_hz)
    q = None if c.Q == (1.0, 0.0, 1.0) else [[c.Q[0], c.Q[1]], [c.Q[1], c.Q[2]]]
    return ResClfQp(J=c.J_kgm2, b=c.b_nms, k=c.k_nm_per_rad, eps=1.0 / c.eps_inv, tau_max=c.tau_max, Q=q)


def clamp(tau: float, tau_max: float) -> float:
    """``tau`` within the largest multiple of the TauM resolution not above tau_max (decimal arithmetic)."""
    lim = float(Decimal(str(tau_max)) // Decimal(str(RES)) * Decimal(str(RES)))
    return max(-lim, min(lim, tau))


# ------------------------------------------------------------------ one driver
@pytest.mark.parametrize("cfg", [
    DriverConfig(tau_max=6.0005),
    DriverConfig(tau_max=6.0005, Q=(2.0, 0.3, 1.5), eps_inv=700.0, rate_cutoff_hz=300.0),
    DriverConfig(tau_max=6.0005, feedforward=True, control_rate_hz=2000.0, J_kgm2=0.03),
    DriverConfig(tau_max=6.0005, controller_kind=1, pd_kp=3.0, pd_kd=0.002),
    DriverConfig(tau_max=6.0005, controller_kind=2, pd_kp=2.0, pd_kd=0.001, dob_cutoff_hz=40.0,
                 control_rate_hz=2000.0, feedforward=True),
], ids=["clf", "clf_q_eps_cutoff", "clf_feedforward_2khz", "pd", "pd_dob_feedforward"])
def test_one_driver_commands_its_controller_fed_the_rate_estimate_and_setpoint_in_effect(cfg):
    got_law = law(cfg)
    ref = reference_controller(cfg)
    est = RateEstimator(1.0 / cfg.control_rate_hz, cfg.rate_cutoff_hz)
    for n, (theta, steps, td, tdd, tddd, age) in enumerate(TICKS):
        rate = est.update(theta, steps)
        want = ref.solve(theta, rate, *setpoint_in_effect(td, tdd, tddd, age, cfg.control_rate_hz, cfg.feedforward))
        res, tau_m = got_law.step(theta, steps, td, tdd, tddd, age)
        assert (res.tau_m, res.active, res.saturated, res.V) == pytest.approx(
            (want.tau_m, want.active, want.saturated, want.V), rel=1e-12, abs=1e-12), n
        assert tau_m == pytest.approx(clamp(want.tau_m, cfg.tau_max), abs=1e-12), n
        sent = tau_m if n % 3 else 0.0  # what the driver sent (zero when it held the torque)
        got_law.applied(sent)
        if isinstance(ref, PdTorque):  # the QP keeps no state and has no such method
            ref.applied(sent)


def test_feedforward_off_gives_the_controller_the_setpoint_held_with_no_derivatives():
    cfg = DriverConfig()
    res, _ = law(cfg).step(0.001, 1, 2.0, 400.0, 9000.0, 4)
    want = reference_controller(cfg).solve(0.001, RateEstimator(1.0 / cfg.control_rate_hz).update(0.001), 2.0)
    assert res.tau_m == pytest.approx(want.tau_m, rel=1e-12)


@pytest.mark.parametrize("tau_max, limit", [(1.0005, 1.0), (0.3, 0.3), (7.0, 7.0)])
def test_command_is_clamped_to_the_largest_motor_command_within_tau_max(tau_max, limit):
    # 0.3 / 0.001 is 299.99999999999994 in floats: the limit is still 0.3, not 0.299
    one = law(DriverConfig(tau_max=tau_max))
    assert one.step(0.0, 1, 1000.0, 0.0, 0.0, 0)[1] == pytest.approx(limit, abs=1e-12)
    assert one.step(0.0, 1, -1000.0, 0.0, 0.0, 0)[1] == pytest.approx(-limit, abs=1e-12)
    many = law([DriverConfig(tau_max=tau_max), DriverConfig(tau_max=30.0)])
    _, tau = many.step(np.zeros(2), 1, np.array([1000.0, -1000.0]), 0.0, 0.0, 0)
    assert tau == pytest.approx([limit, -30.0], abs=1e-12)
    _, tau = many.step(np.zeros(2), 1, np.array([-1000.0, 1000.0]), 0.0, 0.0, 0)
    assert tau == pytest.approx([-limit, 30.0], abs=1e-12)


def test_command_inside_the_limit_is_the_controllers_own():
    for tau_d in (0.01, -0.01):
        res, tau_m = law(DriverConfig(tau_max=6.0)).step(0.0, 1, tau_d, 0.0, 0.0, 0)
        assert 0.0 < abs(res.tau_m) < 6.0 and tau_m == res.tau_m


def test_telemetry_clips_spring_torque_to_the_frame_and_v_to_the_largest_float32():
    lo, hi = TAU_S_RANGE
    one = law(DriverConfig())
    k = DriverConfig().k_nm_per_rad
    assert one.telemetry(0.01, 5.0) == (pytest.approx(k * 0.01), 5.0)
    assert one.telemetry(10.0 * hi / k, math.inf) == (hi, FLOAT32_MAX)
    assert one.telemetry(10.0 * lo / k, 1e39) == (lo, FLOAT32_MAX)
    many = law([DriverConfig(), DriverConfig(k_nm_per_rad=150.0)])
    ts, v = many.telemetry(np.array([10.0 * hi / k, 0.01]), np.array([math.inf, 5.0]))
    assert ts.tolist() == [hi, pytest.approx(1.5)] and v.tolist() == [FLOAT32_MAX, 5.0]
    ts, v = many.telemetry(np.array([0.01, 10.0 * lo / 150.0]), np.array([2.0, 1e39]))
    assert ts.tolist() == [pytest.approx(k * 0.01), lo] and v.tolist() == [2.0, FLOAT32_MAX]


def test_invalid_controller_parameter_is_a_config_error():
    with pytest.raises(ConfigError):
        law(DriverConfig(Q=(1.0, 2.0, 1.0)))  # not positive definite


# ------------------------------------------------------------------ a batch
BATCH = [
    DriverConfig(tau_max=6.0005),
    DriverConfig(eps_inv=700.0, tau_max=30.0, rate_cutoff_hz=300.0, feedforward=True),
    DriverConfig(controller_kind=1, pd_kp=3.0, pd_kd=0.002, tau_max=6.0005, J_kgm2=0.03),
    DriverConfig(controller_kind=2, pd_kp=2.0, pd_kd=0.001, dob_cutoff_hz=40.0, tau_max=4.0,
                 k_nm_per_rad=270.0, feedforward=True),
    DriverConfig(controller_kind=2, b_nms=0.2, tau_max=2.5),
    DriverConfig(controller_kind=1, b_nms=0.05, feedforward=True, tau_max=12.0),
]


@pytest.mark.parametrize("cfgs", [
    BATCH,
    [c for c in BATCH if not c.feedforward],
    [c for c in BATCH if c.controller_kind == 0],
    [replace(c, feedforward=True) for c in BATCH],
    [BATCH[0], BATCH[2], BATCH[1], BATCH[5]],
    [replace(c, Q=(2.0, 0.3, 1.5)) for c in BATCH if c.controller_kind == 0],
], ids=["mixed_kinds_and_feedforward", "mixed_kinds_feedforward_off", "one_kind", "all_feedforward", "two_kinds",
        "clf_weight_q"])
def test_batch_element_i_is_the_single_driver_of_config_i(cfgs):
    batch = law(cfgs)
    singles = [law(c) for c in cfgs]
    n = len(cfgs)
    for t, (theta, steps, td, tdd, tddd, age) in enumerate(TICKS):
        thetas = theta * np.linspace(1.0, 1.5, n)
        tds = td * np.linspace(1.0, 0.7, n)
        res, tau = batch.step(thetas, steps, tds, tdd, tddd, np.full(n, age))
        assert res.active.dtype == bool and res.saturated.dtype == bool
        ts, v = batch.telemetry(thetas, res.V)
        for i, one in enumerate(singles):
            r1, tau1 = one.step(float(thetas[i]), steps, float(tds[i]), tdd, tddd, age)
            got = (res.tau_m[i], bool(res.active[i]), bool(res.saturated[i]), res.V[i], tau[i])
            assert got == pytest.approx((r1.tau_m, r1.active, r1.saturated, r1.V, tau1), rel=1e-9, abs=1e-12), (t, i)
            assert (ts[i], v[i]) == pytest.approx(one.telemetry(float(thetas[i]), r1.V), rel=1e-9), (t, i)
            one.applied(tau1 if t % 3 else 0.0)
        batch.applied(np.where(t % 3, tau, 0.0))


def test_batch_feedforward_flag_is_one_bool_when_all_agree_and_per_run_otherwise():
    assert law([DriverConfig(feedforward=True)] * 2).feedforward is True
    assert law([DriverConfig()] * 2).feedforward is False
    assert law(DriverConfig()).feedforward is False
    assert law(DriverConfig(feedforward=True)).feedforward is True
    assert law([DriverConfig(feedforward=True), DriverConfig()]).feedforward.tolist() == [True, False]


def test_empty_batch_is_a_config_error_naming_config():
    with pytest.raises(ConfigError) as e:
        law([])
    assert (e.value.field, e.value.reason) == ("config", "a batch needs at least one driver configuration")


@pytest.mark.parametrize("field, other", [
    ("control_rate_hz", 2000.0), ("Q", (2.0, 0.0, 1.0)), ("counts_per_rev", 2**16), ("telemetry_decimation", 1)])
def test_batch_drivers_must_share_rate_q_resolution_and_telemetry_cadence(field, other):
    with pytest.raises(ConfigError) as e:
        law([DriverConfig(), DriverConfig(), replace(DriverConfig(), **{field: other})])
    assert (e.value.field, e.value.reason) == (field, f"every driver of a batch must share {field}")
    law([replace(DriverConfig(), **{field: other})] * 2)  # equal in every driver: accepted


def test_batch_differing_in_other_fields_is_accepted():
    law([DriverConfig(), DriverConfig(eps_inv=500.0, tau_max=5.0, controller_kind=1, feedforward=True)])
