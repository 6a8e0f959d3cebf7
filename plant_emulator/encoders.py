"""Absolute rotary encoders: angle -> quantized, optionally noisy, wrapped counts.

``counts = floor(angle * cpr / (2 pi) + offset_counts + noise[tick] + 0.5) mod cpr``

i.e. rounding to the nearest count (halves round up, identically on the scalar and batch paths), then
wrapping into ``[0, cpr)``. The noise is Gaussian with standard deviation ``noise_counts`` (in counts),
one sample per tick, drawn as a block from ``numpy.random.default_rng(seed)``:
``noise[n] = noise_counts * rng.standard_normal(...)[n]``. :meth:`Encoder.prepare` draws the block up
front; a call for a tick past the block extends it by drawing the next samples of the *same* generator
stream, which numpy defines to equal one long draw, so ``noise[n]`` depends only on ``(seed,
noise_counts, n)``, never on how the block was prepared. :func:`noise_block` returns the same numbers
for a batch, so a batch run reproduces single runs exactly.

The CAN frame carries 18-bit counts, hence ``counts_per_rev`` in ``[2**8, 2**18]``.
"""

from __future__ import annotations

import math
from typing import Optional, Sequence

import numpy as np

from plant_emulator.errors import ModelError

__all__ = ["CPR_MIN", "CPR_MAX", "Encoder", "EncoderBatch", "noise_block"]

CPR_MIN: int = 2**8
CPR_MAX: int = 2**18
_TWO_PI = 2.0 * math.pi
_MIN_BLOCK = 4096


def _check_cpr(counts_per_rev: object) -> int:
    if isinstance(counts_per_rev, bool) or not isinstance(counts_per_rev, (int, np.integer)):
        raise ModelError(f"counts_per_rev: must be an integer, got {counts_per_rev!r}")
    cpr = int(counts_per_rev)
    if not CPR_MIN <= cpr <= CPR_MAX:
        raise ModelError(f"counts_per_rev: must be in [{CPR_MIN}, {CPR_MAX}] (18-bit frame), got {cpr}")
    return cpr


def _check_noise(noise_counts: object) -> float:
    if isinstance(noise_counts, bool) or not isinstance(noise_counts, (int, float, np.integer, np.floating)):
        raise ModelError(f"noise_counts: must be a real number, got {noise_counts!r}")
    v = float(noise_counts)
    if not math.isfinite(v) or v < 0.0:
        raise ModelError(f"noise_counts: must be finite and >= 0, got {noise_counts!r}")
    return v


def _check_seed(seed: object) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or int(seed) < 0:
        raise ModelError(f"seed: must be an integer >= 0, got {seed!r}")
    return int(seed)


def _check_ticks(n_ticks: object, name: str = "n_ticks") -> int:
    if isinstance(n_ticks, bool) or not isinstance(n_ticks, (int, np.integer)) or int(n_ticks) < 0:
        raise ModelError(f"{name}: must be an integer >= 0, got {n_ticks!r}")
    return int(n_ticks)


def noise_block(seed: int, n_ticks: int, noise_counts: float) -> np.ndarray:
    """The per-tick noise (counts) of an encoder with this seed and noise level, ticks ``0..n_ticks-1``.

    Equal to what :meth:`Encoder.counts` adds at those ticks. Zeros when ``noise_counts == 0``.
    """
    seed = _check_seed(seed)
    n = _check_ticks(n_ticks)
    sigma = _check_noise(noise_counts)
    if sigma == 0.0:
        return np.zeros(n)
    return sigma * np.random.default_rng(seed).standard_normal(n)


class Encoder:
    """One absolute encoder with seeded per-tick Gaussian count noise (see module doc).

    Args:
        counts_per_rev: integer resolution in ``[2**8, 2**18]``.
        noise_counts: noise standard deviation in counts, finite, >= 0.
        seed: integer >= 0 for ``numpy.random.default_rng``.
        offset_counts: integer zero offset added before wrapping.

    Raises:
        ModelError: a parameter is out of range (the message names it).
    """

    def __init__(
        self,
        counts_per_rev: int = 2**18,
        noise_counts: float = 0.0,
        seed: int = 0,
        offset_counts: int = 0,
    ) -> None:
        self.counts_per_rev: int = _check_cpr(counts_per_rev)
        self.noise_counts: float = _check_noise(noise_counts)
        self.seed: int = _check_seed(seed)
        if isinstance(offset_counts, bool) or not isinstance(offset_counts, (int, np.integer)):
            raise ModelError(f"offset_counts: must be an integer, got {offset_counts!r}")
        self.offset_counts: int = int(offset_counts)
        self._scale = self.counts_per_rev / _TWO_PI
        self._rng = np.random.default_rng(self.seed)
        self._noise: list[float] = []

    def prepare(self, n_ticks: int) -> None:
        """Draw the noise for ticks ``0..n_ticks-1`` now (no-op for what is already drawn, or no noise)."""
        n = _check_ticks(n_ticks)
        if self.noise_counts == 0.0 or n <= len(self._noise):
            return
        more = self._rng.standard_normal(n - len(self._noise)) * self.noise_counts
        self._noise.extend(more.tolist())

    def noise(self, tick: int) -> float:
        """The noise (counts) added at ``tick`` (draws further blocks deterministically if needed)."""
        if self.noise_counts == 0.0:
            return 0.0
        if tick < 0:
            raise ModelError(f"tick: must be >= 0, got {tick}")
        if tick >= len(self._noise):
            self.prepare(max(tick + 1, 2 * len(self._noise), _MIN_BLOCK))
        return self._noise[tick]

    def counts(self, angle_rad: float, tick: int) -> int:
        """Encoder reading (int in ``[0, cpr)``) of ``angle_rad`` at ``tick``."""
        v = angle_rad * self._scale + self.offset_counts
        if self.noise_counts != 0.0:
            v = v + self.noise(tick)
        return math.floor(v + 0.5) % self.counts_per_rev

    def counts_batch(self, angles_rad: np.ndarray, tick: int, noise: Optional[np.ndarray] = None) -> np.ndarray:
        """Vectorised :meth:`counts` for a batch: one angle per run.

        Args:
            angles_rad: angles, shape ``(n_runs,)``.
            tick: tick index (column of ``noise``).
            noise: per-run noise blocks of shape ``(n_runs, n_block_ticks)`` in counts, e.g. from
                :func:`noise_block` rows; ``None`` = no noise (this encoder's own noise is not used).

        Returns:
            int64 counts of shape ``(n_runs,)`` in ``[0, cpr)``; equal to :meth:`counts` of an encoder
            with the same cpr/offset and the run's seed/noise when ``noise`` comes from :func:`noise_block`.
        """
        v = np.asarray(angles_rad, dtype=float) * self._scale + self.offset_counts
        if noise is not None:
            noise = np.asarray(noise, dtype=float)
            if noise.ndim != 2 or noise.shape[0] != v.shape[-1]:
                raise ModelError(f"noise: expected shape (n_runs={v.shape[-1]}, n_ticks), got {noise.shape}")
            if not 0 <= tick < noise.shape[1]:
                raise ModelError(f"tick: {tick} outside the noise block of {noise.shape[1]} ticks")
            v = v + noise[:, tick]
        return np.floor(v + 0.5).astype(np.int64) % self.counts_per_rev


class EncoderBatch:
    """One encoder per run of a batch, each with its own seed and noise (vectorised :meth:`Encoder.counts`).

    Run i reads exactly what ``Encoder(counts_per_rev, noise_counts[i], seeds[i])`` reads at every
    tick: its noise is the same seeded stream, drawn in blocks of ``block_ticks`` ticks as the ticks
    come (numpy's generators give a stream in pieces equal to the stream at once), so the memory does
    not grow with the run's length.

    Args:
        counts_per_rev: resolution shared by the runs.
        noise_counts: per-run noise standard deviation (counts), shape ``(n_runs,)``.
        seeds: per-run seeds (as :class:`Encoder`'s ``seed``).
        n_ticks: ticks of the run (the last block is cut there).
        block_ticks: noise drawn per block.
    """

    def __init__(self, counts_per_rev: int, noise_counts: Sequence[float], seeds: Sequence[int], n_ticks: int,
                 block_ticks: int = 2048) -> None:
        self._enc = Encoder(counts_per_rev)
        self.sigma = np.array([_check_noise(s) for s in noise_counts], dtype=float)
        if len(seeds) != self.sigma.size:
            raise ModelError(f"seeds: needs one per run ({self.sigma.size}), got {len(seeds)}")
        self._rngs = [np.random.default_rng(_check_seed(sd)) if g else None for sd, g in zip(seeds, self.sigma)]
        self._n_ticks = _check_ticks(n_ticks)
        self._block = int(block_ticks)
        self._noise = np.zeros((self.sigma.size, self._block)) if self.sigma.any() else None

    def counts(self, angles_rad: np.ndarray, tick: int) -> np.ndarray:
        """int64 counts of every run at ``tick`` (ticks must come in order, each once)."""
        b = tick % self._block
        nb = self._noise
        if nb is not None and b == 0:
            n = min(self._block, self._n_ticks - tick)
            for r, rng in enumerate(self._rngs):
                if rng is not None:
                    nb[r, :n] = rng.standard_normal(n) * self.sigma[r]
        return self._enc.counts_batch(angles_rad, b, nb)
