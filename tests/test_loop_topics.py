"""``/loop/tick`` (bench/recording/loop_topics.py): the judged ticks, decimated by the extremes of the
error per bucket, written chunk by chunk. A reference decimation written here tick by tick (plain
Python, no numpy) is what the topic must hold."""

from __future__ import annotations

import io
import json
from types import SimpleNamespace

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from bench.recording.loop_topics import (LOOP_SCHEMA, LOOP_TOPIC, LoopTopicWriter, bucket_ticks,
                                         write_loop_topics)

RATE_HZ = 5000.0


def _series(n: int = 5003, seed: int = 3) -> SimpleNamespace:
    """A run's series: a smooth error with one spike up and one dip, and ticks without a command."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / RATE_HZ
    tau_d = 5.0 * np.sin(2 * np.pi * 2.0 * t)
    tau_s = tau_d - 0.01 * np.sin(2 * np.pi * 7.0 * t) - 1e-4 * rng.standard_normal(n)
    tau_s[1234] -= 0.5  # error +0.5 at one tick
    tau_s[3001] += 0.7  # error -0.7 at one tick
    tau_m = rng.standard_normal(n)
    tau_m[::97] = np.nan  # no command recorded for these ticks
    return SimpleNamespace(t_s=t, tau_d_nm=tau_d, tau_s_nm=tau_s, tau_m_nm=tau_m,
                           active=rng.random(n) < 0.3, saturated=rng.random(n) < 0.05)


def _reference(series, m: int) -> list[int]:
    """The ticks the topic must hold: per bucket of m, the first lowest and first highest error."""
    err = [d - s for d, s in zip(series.tau_d_nm.tolist(), series.tau_s_nm.tolist())]
    out = []
    for b in range(0, len(err), m):
        chunk = err[b:b + m]
        lo = b + chunk.index(min(chunk))
        hi = b + chunk.index(max(chunk))
        out.extend(sorted({lo, hi}))
    return out


def _write(fn) -> list[tuple[int, dict]]:
    buf = io.BytesIO()
    w = Writer(buf)
    w.start()
    fn(w)
    w.finish()
    buf.seek(0)
    return [(m.log_time, json.loads(m.data)) for _s, _c, m in make_reader(buf).iter_messages(topics=[LOOP_TOPIC])]


def test_a_spike_of_the_error_in_one_tick_is_in_the_decimated_topic():
    s = _series()
    msgs = _write(lambda w: write_loop_topics(w, s, rate_hz=RATE_HZ, t0_ns=10**18))
    m = bucket_ticks(RATE_HZ, n_ticks=len(s.t_s))
    assert m == 10 and len(msgs) < len(s.t_s) / 4  # decimated: two of every 10 ticks at most
    errors = {round(msg["t_s"] * RATE_HZ): msg["error_nm"] for _t, msg in msgs}
    assert errors[1234] == pytest.approx(0.5, abs=0.02) and errors[3001] == pytest.approx(-0.7, abs=0.02)
    assert max(errors.values()) == errors[1234] and min(errors.values()) == errors[3001]


def test_the_messages_are_the_reference_ticks_and_validate_against_the_schema():
    s = _series()
    msgs = _write(lambda w: write_loop_topics(w, s, rate_hz=RATE_HZ, t0_ns=10**18))
    ticks = _reference(s, bucket_ticks(RATE_HZ, n_ticks=len(s.t_s)))
    assert [round(msg["t_s"] * RATE_HZ) for _t, msg in msgs] == ticks
    validator = jsonschema.Draft202012Validator(LOOP_SCHEMA)
    for (log_ns, msg), k in zip(msgs, ticks):
        validator.validate(msg)
        assert log_ns == 10**18 + round(k / RATE_HZ * 1e9)  # the tick's time on the recording's clock
        assert msg["tau_d_nm"] == pytest.approx(s.tau_d_nm[k]) and msg["tau_s_nm"] == pytest.approx(s.tau_s_nm[k])
        assert msg["active"] == bool(s.active[k]) and msg["saturated"] == bool(s.saturated[k])
        assert ("tau_m_nm" in msg) == bool(np.isfinite(s.tau_m_nm[k]))  # JSON has no NaN: left out


@pytest.mark.parametrize("cuts", [(777, 2000), (5, 6, 7, 4999), (10, 20, 5000)])
def test_chunk_by_chunk_gives_the_messages_of_one_call(cuts):
    """The judge may hand the series over in chunks cut anywhere, inside a bucket too."""
    s = _series()
    m = bucket_ticks(RATE_HZ, n_ticks=len(s.t_s))
    whole = _write(lambda w: write_loop_topics(w, s, rate_hz=RATE_HZ, t0_ns=0))

    def chunked(w):
        lw = LoopTopicWriter(w, t0_ns=0, bucket=m)
        bounds = (0, *cuts, len(s.t_s))
        for a, b in zip(bounds, bounds[1:]):
            lw.write(SimpleNamespace(**{k: v[a:b] for k, v in vars(s).items()}))
        lw.finish()
        assert lw.messages == len(whole)

    assert _write(chunked) == whole


def test_the_bucket_grows_so_a_run_of_any_length_has_a_bounded_number_of_messages():
    assert bucket_ticks(RATE_HZ, n_ticks=5000 * 60) == 10  # 1,000 messages a second at most
    m = bucket_ticks(RATE_HZ, n_ticks=5000 * 3600, max_messages=300_000)
    assert 2 * (5000 * 3600) / m <= 300_000
