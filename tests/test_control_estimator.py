"""RateEstimator and theta_delta_from_counts."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from bench.control import RateEstimator, theta_delta_from_counts
from bench.errors import ConfigError

DT = 1.0 / 5000.0
CPR = 2**18


@pytest.mark.parametrize("fc", [1000.0, 300.0, math.inf])
def test_sine_rate_within_group_delay_bound(fc: float) -> None:
    est = RateEstimator(DT, fc)
    A, w = 0.05, 2 * math.pi * 5.0
    n = np.arange(5000)
    t = n * DT
    rates = np.array([est.update(A * math.sin(w * ti)) for ti in t])
    tau = est.group_delay_s
    settle = t > 50 * DT  # start-up transient decays as a^n
    delayed = A * w * np.cos(w * (t - tau))
    err = np.abs(rates - delayed)[settle]
    # a pure delay of tau_gd describes the filter to second order in w*tau
    assert err.max() <= A * w * ((w * tau) ** 2 + (w * DT) ** 2)
    # and the delay is real: without it the error is first order in w*tau
    undelayed = np.abs(rates - A * w * np.cos(w * t))[settle]
    assert undelayed.max() >= 0.9 * A * w * w * tau


def test_group_delay_and_gains_formulae() -> None:
    est = RateEstimator(DT, 1000.0)
    a = math.exp(-2 * math.pi * 1000.0 * DT)
    assert est.pole == pytest.approx(a, rel=1e-12)
    assert est.group_delay_s == pytest.approx(DT * (0.5 + a / (1 - a)), rel=1e-12)
    plain = RateEstimator(DT, math.inf)
    assert plain.group_delay_s == DT / 2 and plain.noise_gain == pytest.approx(math.sqrt(2) / DT)
    # noise gain matches a Monte Carlo on white noise
    rng = np.random.default_rng(1)
    noise = rng.normal(0.0, 1e-5, (2000, 400))
    r = [est.update(noise[i]) for i in range(noise.shape[0])]
    std = np.std(np.array(r[100:]))
    assert std == pytest.approx(1e-5 * est.noise_gain, rel=0.03)
    # one-count step spike
    e2 = RateEstimator(DT, 1000.0)
    q = 2 * math.pi / CPR
    e2.update(0.0)
    assert e2.update(q) == pytest.approx(e2.step_gain * q, rel=1e-12)


@pytest.mark.parametrize("fc", [1000.0, math.inf])
def test_constant_gives_exact_zero(fc: float) -> None:
    est = RateEstimator(DT, fc)
    assert est.update(0.123) == 0.0
    for _ in range(100):
        assert est.update(0.123) == 0.0
    est.reset()
    assert est.update(5.0) == 0.0  # reset: first sample again
    assert est.update(5.0) == 0.0


@pytest.mark.parametrize("fc", [1000.0, 50.0, math.inf])
def test_array_path_equals_float_path(fc: float) -> None:
    rng = np.random.default_rng(7)
    x = np.cumsum(rng.normal(0, 1e-3, (300, 6)), axis=0)
    batch = RateEstimator(DT, fc)
    singles = [RateEstimator(DT, fc) for _ in range(6)]
    for row in x:
        b = batch.update(row)
        s = [est.update(float(v)) for est, v in zip(singles, row)]
        assert isinstance(b, np.ndarray) and b.shape == (6,)
        assert np.array_equal(b, np.array(s))
    # the returned array is not the internal state
    b[:] = 1e9
    assert np.all(batch.update(x[-1]) != 1e9)


def test_plain_difference_is_backward_difference() -> None:
    est = RateEstimator(DT, math.inf)
    est.update(1.0)
    assert est.update(1.5) == pytest.approx(0.5 / DT, rel=1e-15)


@pytest.mark.parametrize("dt,fc", [(0.0, 100.0), (-1.0, 100.0), (math.inf, 100.0), (DT, 0.0),
                                   (DT, -5.0), (DT, math.nan)])
def test_estimator_bad_params(dt: float, fc: float) -> None:
    with pytest.raises(ConfigError):
        RateEstimator(dt, fc)


def test_counts_wrap_across_rollover() -> None:
    q = 2 * math.pi / CPR
    assert theta_delta_from_counts(5, 3, CPR) == 2 * q
    assert theta_delta_from_counts(2, CPR - 3, CPR) == pytest.approx(5 * q)  # motor rolled over
    assert theta_delta_from_counts(CPR - 3, 2, CPR) == pytest.approx(-5 * q)  # joint rolled over
    assert theta_delta_from_counts(CPR // 2, 0, CPR) == pytest.approx(-math.pi)  # [-half, half)
    assert theta_delta_from_counts(CPR // 2 - 1, 0, CPR) == pytest.approx(math.pi - q)
    m = np.array([2, CPR - 3, 100, 0], dtype=np.uint32)
    j = np.array([CPR - 3, 2, 100, CPR // 2], dtype=np.uint32)
    got = theta_delta_from_counts(m, j, CPR)
    assert got.dtype == np.float64
    np.testing.assert_allclose(got, [5 * q, -5 * q, 0.0, -math.pi], rtol=1e-15, atol=0)
    with pytest.raises(ConfigError):
        theta_delta_from_counts(1, 2, 0)


@given(st.integers(-CPR // 2, CPR // 2 - 1), st.integers(0, CPR - 1))
def test_counts_recover_deflection(delta: int, joint: int) -> None:
    motor = (joint + delta) % CPR
    got = theta_delta_from_counts(motor, joint, CPR)
    assert got == delta * (2 * math.pi / CPR)
    arr = theta_delta_from_counts(np.array([motor], dtype=np.int64), np.array([joint]), CPR)
    assert arr[0] == got
