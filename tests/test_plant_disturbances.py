"""Tests of plant_emulator.disturbances: push shapes, random pushes, wobble, grab, sets, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant_emulator.disturbances import DisturbanceSet, Grab, Push, RandomPushes, Wobble, from_specs
from plant_emulator.errors import ModelError


def _area(f, t0: float, t1: float, n: int = 200001) -> float:
    t = np.linspace(t0, t1, n)
    y = np.array([f(v) for v in t])
    return float(np.sum((y[1:] + y[:-1]) * 0.5 * np.diff(t)))


def test_half_sine_push() -> None:
    p = Push(t_s=1.0, peak_nm=4.0, duration_s=0.2)
    assert p.value(1.1) == pytest.approx(4.0)
    assert p.value(0.999) == 0.0 and p.value(1.2001) == 0.0 and p.value(1.05) == pytest.approx(4.0 * math.sin(math.pi / 4))
    assert _area(p.value, 0.9, 1.3) == pytest.approx(2 * 4.0 * 0.2 / math.pi, rel=1e-5)


def test_trapezoid_push() -> None:
    p = Push(t_s=0.5, peak_nm=-3.0, duration_s=0.4, shape="trapezoid")
    assert p.ramp_s == pytest.approx(0.1)  # default duration / 4
    assert p.value(0.55) == pytest.approx(-1.5) and p.value(0.7) == -3.0 and p.value(0.85) == pytest.approx(-1.5)
    assert _area(p.value, 0.4, 1.0) == pytest.approx(-3.0 * (0.4 - 0.1), rel=1e-5)
    q = Push(t_s=0.0, peak_nm=2.0, duration_s=1.0, shape="trapezoid", ramp_s=0.5)  # triangle
    assert q.value(0.5) == pytest.approx(2.0) and q.value(0.25) == pytest.approx(1.0)


def test_random_pushes_reproducible_and_in_range() -> None:
    spec = dict(seed=11, rate_hz=2.0, peak_nm=[1.0, 3.0], duration_s=[0.1, 0.3], shape="half_sine",
                t_start_s=5.0, t_end_s=505.0)
    ev = RandomPushes(**spec).events(600.0)
    again = RandomPushes(**spec).events(600.0)
    other = RandomPushes(**{**spec, "seed": 12}).events(600.0)
    key = [(e.t_s, e.peak_nm, e.duration_s) for e in ev]
    assert key == [(e.t_s, e.peak_nm, e.duration_s) for e in again]
    assert key != [(e.t_s, e.peak_nm, e.duration_s) for e in other]
    assert 850 < len(ev) < 1150  # Poisson, mean 1000
    assert all(5.0 <= e.t_s < 505.0 for e in ev)
    assert all(1.0 <= abs(e.peak_nm) <= 3.0 for e in ev)
    assert all(0.1 <= e.duration_s <= 0.3 for e in ev)
    n_pos = sum(e.peak_nm > 0 for e in ev)
    assert 0.4 < n_pos / len(ev) < 0.6
    gaps = np.diff([e.t_s for e in ev])
    assert np.mean(gaps) == pytest.approx(0.5, rel=0.1)
    # a shorter run sees a prefix of the same events
    short = RandomPushes(**spec).events(100.0)
    assert [(e.t_s, e.peak_nm) for e in short] == [(e.t_s, e.peak_nm) for e in ev[: len(short)]]
    assert all(e.t_s < 100.0 for e in short) and ev[len(short)].t_s >= 100.0


def test_random_pushes_in_set_sum_overlaps() -> None:
    spec = {"type": "random_pushes", "seed": 4, "rate_hz": 20.0, "peak_nm": [1.0, 2.0],
            "duration_s": [0.1, 0.5], "shape": "trapezoid"}
    ds = DisturbanceSet.from_specs([spec], 10.0)
    events = RandomPushes(4, 20.0, [1.0, 2.0], [0.1, 0.5], "trapezoid").events(10.0)
    assert len(ds.pushes) == len(events) > 0
    for t in np.linspace(0.0, 10.5, 997):
        assert ds.torque(float(t), 0.0, 0.0) == pytest.approx(sum(e.value(float(t)) for e in events), abs=1e-12)


def test_wobble_window_and_phase() -> None:
    w = Wobble(amplitude_nm=2.0, freq_hz=1.5, t_start_s=1.0, t_end_s=3.0, phase_rad=0.5)
    assert w.value(0.99) == 0.0 and w.value(3.0) == 0.0
    assert w.value(2.0) == pytest.approx(2.0 * math.sin(2 * math.pi * 1.5 * 2.0 + 0.5))


def test_grab_torque_sign_and_hand_motion() -> None:
    g = Grab(t_start_s=1.0, t_end_s=2.0, stiffness_nm_per_rad=50.0, damping_nms=2.0,
             hand_amplitude_rad=0.0, hand_freq_hz=1.0, hand_offset_rad=0.4)
    assert g.torque(1.5, 0.3, 0.0) == pytest.approx(5.0)  # link below the hand: pulled up
    assert g.torque(1.5, 0.5, 0.0) == pytest.approx(-5.0)
    assert g.torque(1.5, 0.4, 1.0) == pytest.approx(-2.0)  # moving away from a still hand: braked
    assert g.torque(0.99, 0.0, 0.0) == 0.0 and g.torque(2.0, 0.0, 0.0) == 0.0
    h = Grab(1.0, 2.0, 10.0, 1.0, hand_amplitude_rad=0.2, hand_freq_hz=2.0)
    q_h, q_h_dot = h.hand(1.125)  # quarter hand period after the grab start
    assert q_h == pytest.approx(0.2) and q_h_dot == pytest.approx(0.0, abs=1e-12)
    assert h.hand(1.0) == pytest.approx((0.0, 0.2 * 4 * math.pi))
    assert h.torque(1.125, 0.0, 0.0) == pytest.approx(10.0 * 0.2)


def test_set_sums_and_vectorises() -> None:
    specs = [
        {"type": "push", "t_s": 0.5, "peak_nm": 2.0, "duration_s": 1.0},
        {"type": "wobble", "amplitude_nm": 1.0, "freq_hz": 2.0},
        {"type": "grab", "t_start_s": 0.0, "t_end_s": 2.0, "stiffness_nm_per_rad": 30.0, "damping_nms": 1.0,
         "hand_amplitude_rad": 0.1, "hand_freq_hz": 1.0, "hand_offset_rad": 0.2},
    ]
    ds = from_specs(specs, 3.0)
    assert not ds.is_empty and DisturbanceSet([], 3.0).is_empty
    t, q, qd = 1.0, 0.05, -0.3
    expect = (Push(0.5, 2.0, 1.0).value(t) + Wobble(1.0, 2.0).value(t)
              + Grab(0.0, 2.0, 30.0, 1.0, 0.1, 1.0, 0.2).torque(t, q, qd))
    assert ds.torque(t, q, qd) == pytest.approx(expect)
    qa, qda = np.array([0.0, 0.05, 0.3]), np.array([0.1, -0.3, 0.0])
    for tt in (0.2, 1.0, 2.5):
        got = ds.torque(tt, qa, qda)
        assert isinstance(got, np.ndarray) and got.shape == (3,)
        np.testing.assert_allclose(got, [ds.torque(tt, float(a), float(b)) for a, b in zip(qa, qda)], rtol=1e-14)
    only_push = from_specs(specs[:1], 3.0).torque(1.0, qa, qda)
    assert isinstance(only_push, np.ndarray) and np.all(only_push == 2.0)


@pytest.mark.parametrize(
    "spec, msg",
    [
        ({"type": "push", "peak_nm": 1.0, "duration_s": 0.1}, r"disturbances\[1\]\.t_s: "),
        ({"type": "push", "t_s": 0.0, "peak_nm": 1.0, "duration_s": 0.0}, r"disturbances\[1\]\.duration_s: "),
        ({"type": "push", "t_s": 0.0, "peak_nm": 1.0, "duration_s": 0.1, "shape": "square"},
         r"disturbances\[1\]\.shape: "),
        ({"type": "push", "t_s": 0.0, "peak_nm": 1.0, "duration_s": 0.1, "shape": "trapezoid", "ramp_s": 0.06},
         r"disturbances\[1\]\.ramp_s: "),
        ({"type": "push", "t_s": 0.0, "peak_nm": 1.0, "duration_s": 0.1, "peak": 2.0}, r"disturbances\[1\]\.peak: "),
        ({"type": "shove"}, r"disturbances\[1\]\.type: "),
        ({"type": "random_pushes", "seed": 1, "rate_hz": 1.0, "peak_nm": [3.0, 1.0], "duration_s": [0.1, 0.2]},
         r"disturbances\[1\]\.peak_nm: "),
        ({"type": "random_pushes", "seed": 1, "rate_hz": -1.0, "peak_nm": [1.0, 3.0], "duration_s": [0.1, 0.2]},
         r"disturbances\[1\]\.rate_hz: "),
        ({"type": "random_pushes", "seed": 1.5, "rate_hz": 1.0, "peak_nm": [1.0, 3.0], "duration_s": [0.1, 0.2]},
         r"disturbances\[1\]\.seed: "),
        ({"type": "wobble", "amplitude_nm": 1.0, "freq_hz": 1.0, "t_start_s": 2.0, "t_end_s": 1.0},
         r"disturbances\[1\]\.t_end_s: "),
        ({"type": "grab", "t_start_s": 0.0, "t_end_s": 1.0, "stiffness_nm_per_rad": -1.0, "damping_nms": 0.0,
          "hand_amplitude_rad": 0.0, "hand_freq_hz": 1.0}, r"disturbances\[1\]\.stiffness_nm_per_rad: "),
    ],
)
def test_invalid_specs_name_index_and_key(spec: dict, msg: str) -> None:
    ok = {"type": "wobble", "amplitude_nm": 1.0, "freq_hz": 1.0}
    with pytest.raises(ModelError, match=msg):
        from_specs([ok, spec], 1.0)
