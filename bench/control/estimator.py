r"""Spring deflection from encoder counts, and its rate from samples.

``theta_delta_from_counts`` turns the two absolute single-turn encoders (motor side, joint side)
into the spring deflection ``theta_delta = theta_motor - theta_joint`` (rad), wrapped to half a
revolution either side so it is continuous across the count rollover.

``RateEstimator`` estimates ``theta_delta_dot`` for the controller.

Rate estimator
--------------
Backward difference followed by a first-order low-pass discretised exactly (step invariant, pole
``a = exp(-2 pi fc dt)``, ``alpha = 1 - a``)::

    d[n] = (theta[n] - theta[n-1]) / dt
    r[n] = r[n-1] + alpha (d[n] - r[n-1])          r = d  when fc = inf

    H(z) = alpha (1 - z^-1) / (dt (1 - a z^-1))

The first sample gives rate 0 (filter state 0, i.e. the bench starts at rest); a constant input
then gives exactly 0.0 forever.

* Group delay (low frequency, exact for the discrete filter): the backward difference delays by
  exactly dt/2 at all frequencies, the low-pass by ``a/(1-a)`` samples at DC, so
  ``tau_gd = dt (1/2 + a/(1-a))`` (``group_delay_s``). At 5 kHz, fc = 1000 Hz: a = 0.2846,
  tau_gd = 0.180 ms (0.90 samples); fc = inf: 0.100 ms.
* Noise gain: for white angle noise of std sigma the rate std is ``sigma * noise_gain`` with
  ``noise_gain = sqrt(sum h[n]^2) = (alpha/dt) sqrt(2/(1+a))`` (1/s). At 5 kHz: 4463 /s at
  fc = 1000 Hz, 7071 /s (sqrt2/dt) for the plain difference.
* Quantization: with 2^18 counts/rev the quantum is q = 2 pi/2^18 = 2.397e-5 rad. A single count
  step gives a rate spike of ``alpha q/dt`` (``step_gain * q``): 0.0857 rad/s at fc = 1000 Hz,
  0.120 rad/s plain. For a moving shaft the quantization error of theta_delta (difference of two
  encoders) is roughly white with sigma = q/sqrt6 = 9.79e-6 rad, giving a rate noise std of
  0.044 rad/s at fc = 1000 Hz (0.069 rad/s plain). At rest it is a constant offset and the rate is 0.
  The torque error rate the controller sees is k times this.

Choosing the cutoff: the delay acts inside the RES-CLF loop, whose bandwidth is about 1/eps
(700-1100 rad/s, 110-175 Hz). The phase lag it adds at that frequency is ``omega tau_gd``
(1000 rad/s * 0.18 ms = 0.18 rad, about 10 deg, at fc = 1000 Hz); keep it to ~10 deg, i.e. fc at
least 5-10 times the loop bandwidth, and otherwise as low as possible, since noise and quantization
spikes scale with alpha (roughly with fc below Nyquist) and are multiplied by k and by the large
``p22``/``p12`` CLF gains. 1000 Hz (the bench default) sits there at 5 kHz; for a slower control
rate scale it with the rate, and re-check against the measured encoder noise (noise_counts) on the rig.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from bench.errors import ConfigError

__all__ = ["RateEstimator", "count_difference", "deflection_of_difference", "theta_delta_from_counts"]

_TWO_PI = 2.0 * math.pi


def theta_delta_from_counts(motor_counts: Any, joint_counts: Any, counts_per_rev: int) -> Any:
    """Spring deflection (rad) from two absolute single-turn encoder readings.

    ``d = motor_counts - joint_counts`` is wrapped into ``[-cpr/2, cpr/2)`` (integer arithmetic,
    so exact) and scaled by ``2 pi / cpr``.

    Args:
        motor_counts, joint_counts: ints or numpy integer arrays in ``[0, cpr)`` (any integers work).
        counts_per_rev: counts per revolution, int > 0.

    Returns:
        float for int inputs, float64 array for array inputs.

    Raises:
        ConfigError: if counts_per_rev is not a positive integer.
    """
    if isinstance(counts_per_rev, bool) or not isinstance(counts_per_rev, (int, np.integer)) \
            or counts_per_rev <= 0:
        raise ConfigError(f"counts_per_rev must be a positive int, got {counts_per_rev!r}",
                          field="counts_per_rev")
    cpr = int(counts_per_rev)
    if isinstance(motor_counts, (int, np.integer)) and isinstance(joint_counts, (int, np.integer)):
        half = cpr // 2  # the driver's per-tick path: plain int arithmetic, no array on the way
        return ((int(motor_counts) - int(joint_counts) + half) % cpr - half) * (_TWO_PI / cpr)
    return deflection_of_difference(count_difference(motor_counts, joint_counts, cpr), cpr)


def _alpha(fc: float, dt: float) -> float:
    return 1.0 if fc == math.inf else -math.expm1(-_TWO_PI * fc * dt)


def count_difference(motor_counts: Any, joint_counts: Any, counts_per_rev: int) -> Any:
    """``motor_counts - joint_counts`` wrapped into ``[-cpr/2, cpr/2)`` (ints or int64 arrays, exact)."""
    half = counts_per_rev // 2
    if isinstance(motor_counts, (int, np.integer)) and isinstance(joint_counts, (int, np.integer)):
        return (int(motor_counts) - int(joint_counts) + half) % counts_per_rev - half
    # int64 avoids unsigned wrap-around and overflow of narrow dtypes in the subtraction
    m = np.asarray(motor_counts).astype(np.int64)
    j = np.asarray(joint_counts).astype(np.int64)
    return (m - j + half) % counts_per_rev - half


def deflection_of_difference(d: Any, counts_per_rev: int) -> Any:
    """The spring deflection (rad) of a wrapped count difference (:func:`count_difference`)."""
    scale = _TWO_PI / counts_per_rev
    if isinstance(d, np.ndarray):
        return d.astype(np.float64) * scale
    return d * scale


class RateEstimator:
    """Rate of an angle from its samples: backward difference + exact first-order low-pass.

    Args:
        dt_s: sample period (s), finite > 0.
        cutoff_hz: low-pass cutoff (Hz), > 0; ``math.inf`` gives the plain backward difference. A 1-D
            array gives one filter per element of the samples (a batch of runs, each its own cutoff).

    ``update`` accepts a float or a numpy array (a batch of runs: the same arithmetic elementwise;
    keep the shape fixed between ``reset`` calls). See the module doc for delay and noise figures.

    Raises:
        ConfigError: on an invalid parameter.
    """

    __slots__ = ("dt_s", "cutoff_hz", "alpha", "_inv_dt", "_plain", "_prev", "_rate")

    def __init__(self, dt_s: float, cutoff_hz: Any = 1000.0) -> None:
        try:
            dt = float(dt_s)
            fc = np.array(cutoff_hz, dtype=float) if isinstance(cutoff_hz, np.ndarray) else float(cutoff_hz)
        except (TypeError, ValueError):
            raise ConfigError("dt_s and cutoff_hz must be numbers", field="dt_s") from None
        if not (math.isfinite(dt) and dt > 0.0):
            raise ConfigError(f"dt_s must be finite and > 0, got {dt_s!r}", field="dt_s")
        if not np.all(np.asarray(fc) > 0.0) or np.ndim(fc) > 1:
            raise ConfigError(f"cutoff_hz must be > 0 (inf allowed; a float or a 1-D array), got {cutoff_hz!r}",
                              field="cutoff_hz")
        self.dt_s = dt
        self.cutoff_hz = fc
        if isinstance(fc, np.ndarray):  # one filter per run: each alpha exactly as the scalar filter's
            self._plain = fc == math.inf
            self.alpha = np.array([_alpha(float(f), dt) for f in fc])
            if not self._plain.any():
                self._plain = False
        else:
            self._plain = fc == math.inf
            self.alpha = _alpha(fc, dt)
        self._inv_dt = 1.0 / dt
        self._prev: Any = None
        self._rate: Any = 0.0

    @property
    def pole(self) -> float:
        """Low-pass pole ``a = 1 - alpha = exp(-2 pi fc dt)``."""
        return 1.0 - self.alpha

    @property
    def group_delay_s(self) -> float:
        """Low-frequency group delay ``dt (1/2 + a/(1-a))`` (s)."""
        a = self.pole
        return self.dt_s * (0.5 + a / self.alpha)

    @property
    def noise_gain(self) -> float:
        """Rate std per unit std of white angle noise: ``(alpha/dt) sqrt(2/(1+a))`` (1/s)."""
        return self.alpha * self._inv_dt * math.sqrt(2.0 / (1.0 + self.pole))

    @property
    def step_gain(self) -> float:
        """Peak rate per unit angle step (one quantum -> ``step_gain * q`` rad/s): ``alpha/dt``."""
        return self.alpha * self._inv_dt

    def reset(self) -> None:
        """Forget the history: the next sample is treated as the first (rate 0)."""
        self._prev = None
        self._rate = 0.0

    def update(self, theta: Any, steps: int = 1) -> Any:
        """Take the next sample (rad; float or array) and return the rate estimate (rad/s).

        ``steps``: sample periods since the previous sample (> 1 when samples were lost): the
        difference is divided by the real interval and the low-pass advances that many periods, so a
        lost frame does not turn into a rate spike.
        """
        prev = self._prev
        if isinstance(theta, np.ndarray):
            theta = np.array(theta, dtype=np.float64)  # own copy: caller may mutate theirs
            if prev is None:
                self._prev = theta
                self._rate = np.zeros_like(theta)
                return self._rate.copy()
        elif prev is None:
            self._prev = theta
            self._rate = 0.0
            return 0.0
        if steps == 1:
            d = (theta - prev) * self._inv_dt
            a = self.alpha
        else:
            d = (theta - prev) * (self._inv_dt / steps)
            a = 1.0 - (1.0 - self.alpha) ** steps
        self._prev = theta
        plain = self._plain
        if plain is True:
            rate = d
        else:
            r = self._rate
            rate = r + a * (d - r)
            if plain is not False:  # per-run cutoffs, some of them infinite
                rate = np.where(plain, d, rate)
        self._rate = rate
        return rate.copy() if isinstance(rate, np.ndarray) else rate
