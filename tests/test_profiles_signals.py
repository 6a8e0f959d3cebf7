"""tau_d signal generators: analytic derivatives, float == array path, chirp frequency."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.errors import ConfigError
from bench.validation import Ctx
from bench.profiles.signals import (
    Chirp,
    Constant,
    Ramp,
    Segment,
    Sequence,
    Sine,
    Square,
    Step,
    Sum,
    parse_signal,
    signal_to_dict,
)

SMOOTH = {
    "sine": Sine(2.0, 3.0, offset_nm=0.5, phase_rad=0.3, t0_s=0.1),
    "chirp_lin": Chirp(2.0, 0.5, 20.0, t1_s=2.0, t0_s=0.2, method="linear", offset_nm=-0.5),
    "chirp_log": Chirp(2.0, 0.5, 20.0, t1_s=2.0, t0_s=0.2, method="logarithmic"),
    "chirp_down": Chirp(1.0, 10.0, 1.0, t1_s=1.5, method="logarithmic"),
    "ramp": Ramp(end_nm=4.0, t1_s=1.0, start_nm=-1.0, t0_s=0.5),
    "constant": Constant(1.5),
    "sum": Sum((Sine(1.0, 2.0), Chirp(0.5, 1.0, 5.0, t1_s=1.0), Constant(0.2))),
    "sequence": Sequence(
        (
            Segment(0.7, Sine(1.0, 2.0)),
            Segment(0.6, Chirp(1.0, 1.0, 8.0, t1_s=0.5, method="logarithmic")),
            Segment(1.0, Sum((Constant(1.0), Sine(0.5, 4.0)))),
        )
    ),
}
PIECEWISE = {
    "step": Step(5.0, t0_s=0.05, offset_nm=1.0),
    "square": Square(3.0, 1.3, offset_nm=0.5, duty=0.3, t0_s=0.1),
}
ALL = {**SMOOTH, **PIECEWISE}


def _kinks(sig) -> list[float]:
    """Times where sig (or a part of it) is not smooth."""
    if isinstance(sig, (Sine, Step, Square)):
        return [sig.t0_s]
    if isinstance(sig, Chirp):
        return [sig.t0_s, sig.t1_s]
    if isinstance(sig, Ramp):
        return [sig.t0_s, sig.t1_s]
    if isinstance(sig, Sum):
        return [k for s in sig.terms for k in _kinks(s)]
    if isinstance(sig, Sequence):
        out = []
        for start, seg in zip(sig.starts_s, sig.segments):
            out.append(start)
            out.extend(start + k for k in _kinks(seg.signal))
        return out
    return []


@pytest.mark.parametrize("name", sorted(SMOOTH))
def test_derivatives_match_finite_differences(name):
    sig = SMOOTH[name]
    h = 1e-6
    t = np.linspace(0.0, 3.0, 3001)
    kinks = np.array(_kinks(sig) or [-10.0])
    t = t[np.min(np.abs(t[:, None] - kinks[None, :]), axis=1) > 10 * h]
    tau, tau_dot, tau_ddot = sig.evaluate(t)
    tp, tdp, _ = sig.evaluate(t + h)
    tm, tdm, _ = sig.evaluate(t - h)
    fd1 = (tp - tm) / (2 * h)
    fd2 = (tdp - tdm) / (2 * h)
    scale1 = max(1.0, float(np.max(np.abs(tau_dot))))
    scale2 = max(1.0, float(np.max(np.abs(tau_ddot))))
    np.testing.assert_allclose(fd1, tau_dot, atol=1e-5 * scale1)
    np.testing.assert_allclose(fd2, tau_ddot, atol=1e-5 * scale2)
    # second derivative also from the values (coarser step)
    H = 1e-4
    fdd = (sig.evaluate(t + H)[0] - 2 * tau + sig.evaluate(t - H)[0]) / H**2
    t_ok = np.min(np.abs(t[:, None] - kinks[None, :]), axis=1) > 10 * H
    np.testing.assert_allclose(fdd[t_ok], tau_ddot[t_ok], atol=2e-3 * scale2)


@pytest.mark.parametrize("name", sorted(PIECEWISE))
def test_piecewise_constant_has_zero_derivatives(name):
    _, d1, d2 = ALL[name].evaluate(np.linspace(-1, 3, 101))
    assert not d1.any() and not d2.any()


@pytest.mark.parametrize("name", sorted(ALL))
def test_float_path_equals_array_path(name):
    sig = ALL[name]
    t = np.concatenate([np.linspace(-0.5, 4.0, 457), np.array(_kinks(sig), dtype=float)])
    arr = sig.evaluate(t)
    for a in arr:
        assert isinstance(a, np.ndarray) and a.shape == t.shape
    for i, ti in enumerate(t):
        f = sig.evaluate(float(ti))
        assert all(isinstance(x, float) for x in f)
        for k in range(3):
            assert f[k] == pytest.approx(arr[k][i], rel=1e-12, abs=1e-9), (name, ti, k)
    # numpy scalar takes the float path; 2-D arrays keep their shape
    assert isinstance(sig.evaluate(np.float64(0.3))[0], float)
    assert sig.evaluate(t[:456].reshape(8, 57))[0].shape == (8, 57)


@pytest.mark.parametrize("method", ["linear", "logarithmic"])
def test_chirp_instantaneous_frequency(method):
    c = Chirp(1.0, 0.5, 20.0, t1_s=4.0, t0_s=0.5, method=method)
    assert c.instantaneous_freq_hz(0.5) == pytest.approx(0.5)
    assert c.instantaneous_freq_hz(4.0) == pytest.approx(20.0)
    assert c.instantaneous_freq_hz(0.0) == pytest.approx(0.5)  # before t0: f0
    assert c.instantaneous_freq_hz(10.0) == pytest.approx(20.0)  # holds f1 after t1
    mid = c.instantaneous_freq_hz(2.25)
    assert mid == pytest.approx(10.25 if method == "linear" else math.sqrt(0.5 * 20.0))
    f = c.instantaneous_freq_hz(np.array([0.5, 4.0]))
    np.testing.assert_allclose(f, [0.5, 20.0])
    # tau_dot / (A cos phi) is 2 pi f: check at a zero crossing-free instant via the phase slope
    t = np.linspace(0.6, 3.9, 50)
    tau, tau_dot, _ = c.evaluate(t)
    phi = np.arcsin(np.clip(tau, -1, 1))
    cos_phi = np.sqrt(1 - tau**2)
    ok = cos_phi > 0.3
    np.testing.assert_allclose(np.abs(tau_dot[ok]) / cos_phi[ok], 2 * np.pi * c.instantaneous_freq_hz(t[ok]), rtol=1e-6)
    del phi


def test_chirp_phase_continuous_after_t1():
    c = Chirp(1.0, 1.0, 5.0, t1_s=1.0, method="logarithmic")
    a = c.evaluate(1.0 - 1e-9)[0]
    b = c.evaluate(1.0 + 1e-9)[0]
    assert abs(a - b) < 1e-6


def test_signal_values():
    s = Step(5.0, t0_s=0.05)
    assert s.evaluate(0.049)[0] == 0.0 and s.evaluate(0.05)[0] == 5.0
    q = Square(3.0, 1.0, duty=0.5)
    assert q.evaluate(0.25)[0] == 3.0 and q.evaluate(0.75)[0] == -3.0
    r = Ramp(end_nm=2.0, t1_s=2.0, t0_s=1.0)
    assert r.evaluate(1.5) == (1.0, 2.0, 0.0) and r.evaluate(5.0)[0] == 2.0
    seq = Sequence((Segment(1.0, Constant(1.0)), Segment(1.0, Step(2.0, t0_s=0.5))))
    assert seq.evaluate(0.5)[0] == 1.0 and seq.evaluate(1.2)[0] == 0.0 and seq.evaluate(1.6)[0] == 2.0
    assert seq.evaluate(9.0)[0] == 2.0  # last segment continues


def test_peak_bounds():
    assert Sum((Sine(2.0, 1.0, offset_nm=-1.0), Square(1.0, 1.0, offset_nm=0.5))).peak_abs() == 4.5
    assert Step(-5.0, offset_nm=2.0).peak_abs() == 3.0


@pytest.mark.parametrize("name", sorted(ALL))
def test_parse_dump_round_trip(name):
    sig = ALL[name]
    assert parse_signal(Ctx("<t>"), signal_to_dict(sig), "s") == sig


@pytest.mark.parametrize(
    "data, field",
    [
        ({"type": "chirp", "amplitude_nm": 1, "f0_hz": 0, "f1_hz": 5, "t1_s": 1, "method": "logarithmic"}, "s.f0_hz"),
        ({"type": "chirp", "amplitude_nm": 1, "f0_hz": 1, "f1_hz": 5}, "s.t1_s"),
        ({"type": "chirp", "amplitude_nm": 1, "f0_hz": 1, "f1_hz": 5, "t0_s": 2, "t1_s": 1}, "s.t1_s"),
        ({"type": "square", "amplitude_nm": 1, "freq_hz": 1, "duty": 1.0}, "s.duty"),
        ({"type": "sum", "terms": []}, "s.terms"),
        ({"type": "sequence", "segments": [{"duration_s": 0, "signal": {"type": "constant", "value_nm": 1}}]},
         "s.segments[0].duration_s"),
        ({"type": "sum", "terms": [{"type": "constant", "value_nm": 1}, {"type": "sine", "amplitude_nm": 1}]},
         "s.terms[1].freq_hz"),
        ({"amplitude_nm": 1}, "s.type"),
    ],
)
def test_parse_signal_errors(data, field):
    with pytest.raises(ConfigError) as ei:
        parse_signal(Ctx("<t>"), data, "s")
    assert ei.value.field == field
