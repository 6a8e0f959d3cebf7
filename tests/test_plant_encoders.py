"""Tests of plant_emulator.encoders: quantization, wrap, seeded noise, batch == scalar, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant_emulator.encoders import Encoder, EncoderBatch, noise_block
from plant_emulator.errors import ModelError

CPR = 2**12
LSB = 2 * math.pi / CPR


def test_quantization_rounds_to_nearest_count() -> None:
    e = Encoder(counts_per_rev=CPR)
    assert e.counts(0.0, 0) == 0
    assert e.counts(100 * LSB, 0) == 100
    assert e.counts(100.49 * LSB, 0) == 100
    assert e.counts(100.51 * LSB, 0) == 101
    assert isinstance(e.counts(1.0, 0), int)


def test_wrap_into_range() -> None:
    e = Encoder(counts_per_rev=CPR)
    assert e.counts(2 * math.pi + 3 * LSB, 0) == 3
    assert e.counts(-1 * LSB, 0) == CPR - 1
    assert e.counts(2 * math.pi - 0.2 * LSB, 0) == 0  # rounds up to cpr, wraps to 0
    assert e.counts(-5 * 2 * math.pi + 7 * LSB, 0) == 7
    off = Encoder(counts_per_rev=CPR, offset_counts=CPR - 2)
    assert off.counts(5 * LSB, 0) == 3


def test_default_is_18_bit() -> None:
    e = Encoder()
    assert e.counts_per_rev == 2**18
    assert e.counts(math.pi, 0) == 2**17


def test_seeded_noise_reproducible_and_extends_deterministically() -> None:
    a = Encoder(counts_per_rev=CPR, noise_counts=2.0, seed=7)
    b = Encoder(counts_per_rev=CPR, noise_counts=2.0, seed=7)
    c = Encoder(counts_per_rev=CPR, noise_counts=2.0, seed=8)
    a.prepare(10)  # a short block, then ticks past it
    b.prepare(20000)
    ticks = [0, 3, 9, 10, 11, 5000, 19999, 12000]
    ca = [a.counts(1.0, n) for n in ticks]
    assert ca == [b.counts(1.0, n) for n in ticks]
    assert ca != [c.counts(1.0, n) for n in ticks]
    block = noise_block(7, 20000, 2.0)
    assert [a.noise(n) for n in ticks] == [float(block[n]) for n in ticks]
    base = 1.0 * CPR / (2 * math.pi)
    assert ca == [math.floor(base + block[n] + 0.5) for n in ticks]


def test_noise_statistics() -> None:
    block = noise_block(3, 20000, 1.5)
    assert np.std(block) == pytest.approx(1.5, rel=0.03)
    assert abs(np.mean(block)) < 0.05
    e = Encoder(counts_per_rev=CPR, noise_counts=1.5, seed=3)
    readings = np.array([e.counts(1000 * LSB, n) for n in range(5000)])
    assert np.std(readings) == pytest.approx(1.5, rel=0.1)
    assert not noise_block(3, 100, 0.0).any()
    assert Encoder(counts_per_rev=CPR).noise(12) == 0.0


def test_counts_batch_equals_scalar() -> None:
    seeds, sig = [1, 2, 3, 4], [0.0, 0.5, 2.0, 10.0]
    noise = np.stack([noise_block(s, 200, g) for s, g in zip(seeds, sig)])
    assert noise.shape == (4, 200)
    template = Encoder(counts_per_rev=CPR, offset_counts=17)
    singles = [Encoder(counts_per_rev=CPR, noise_counts=g, seed=s, offset_counts=17) for s, g in zip(seeds, sig)]
    rng = np.random.default_rng(0)
    for tick in (0, 1, 77, 199):
        angles = rng.uniform(-10, 10, 4)
        got = template.counts_batch(angles, tick, noise)
        assert got.dtype == np.int64
        assert list(got) == [enc.counts(float(a), tick) for enc, a in zip(singles, angles)]
    assert list(template.counts_batch(np.array([-LSB, 2 * math.pi]), 0)) == [16, 17]
    with pytest.raises(ModelError, match="^tick: "):
        template.counts_batch(np.zeros(4), 200, noise)


def test_encoder_batch_equals_one_encoder_per_run_across_noise_blocks() -> None:
    """Each run of an EncoderBatch reads what its own Encoder reads, tick by tick, whatever the block size
    (the noise is drawn in blocks as the ticks come: here blocks of 7 over 50 ticks)."""
    seeds, sig = [4, 9, 0], [0.0, 1.5, 20.0]
    batch = EncoderBatch(CPR, sig, seeds, 50, block_ticks=7)
    singles = [Encoder(counts_per_rev=CPR, noise_counts=g, seed=s) for s, g in zip(seeds, sig)]
    rng = np.random.default_rng(1)
    for tick in range(50):
        angles = rng.uniform(-3, 3, 3)
        assert list(batch.counts(angles, tick)) == [e.counts(float(a), tick) for e, a in zip(singles, angles)]
    with pytest.raises(ModelError, match="^seeds: "):
        EncoderBatch(CPR, sig, seeds[:2], 50)


@pytest.mark.parametrize(
    "kw, field",
    [
        ({"counts_per_rev": 2**19}, "counts_per_rev"),
        ({"counts_per_rev": 2**8 - 1}, "counts_per_rev"),
        ({"counts_per_rev": 1024.0}, "counts_per_rev"),
        ({"noise_counts": -1.0}, "noise_counts"),
        ({"noise_counts": math.inf}, "noise_counts"),
        ({"seed": -1}, "seed"),
        ({"offset_counts": 0.5}, "offset_counts"),
    ],
)
def test_invalid_encoder_params(kw: dict, field: str) -> None:
    with pytest.raises(ModelError, match=rf"^{field}: "):
        Encoder(**kw)


def test_limits_accepted() -> None:
    assert Encoder(counts_per_rev=2**8).counts(math.pi, 0) == 128
    assert Encoder(counts_per_rev=2**18).counts_per_rev == 2**18
