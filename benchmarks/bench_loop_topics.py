"""What ``/loop/tick`` costs at the end of a run: the write per message and per tick, extrapolated.

    python benchmarks/bench_loop_topics.py --realtime 60        # a realtime sine run, then the figures
    python benchmarks/bench_loop_topics.py --realtime 60 --set timeouts.encoder_s=0.1  # a loaded host
    python benchmarks/bench_loop_topics.py --sim 60             # an offline sine run (no bus)
    python benchmarks/bench_loop_topics.py --sim 60 --capture   # ... re-recorded as a realtime run records
    python benchmarks/bench_loop_topics.py --recording run.mcap # an existing recording

On one recording: the judge (series from the frames), the decimation alone (numpy, per tick), the
``/loop/tick`` write alone into an in-memory MCAP (per message), and the rewrite that adds the metrics
with and without the topic (the bus runs' judge step, :func:`bench.report.judge.judge_and_amend`). Then
the same figures for a 10-minute 5 kHz run (3,000,000 ticks) from the per-tick and per-message costs
measured here (the topic's message cap applies). Prints the host's load average: a loaded host
makes every figure worse.
"""

from __future__ import annotations

import argparse
import io
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

from mcap.writer import Writer

from bench.profiles import load_profile
from bench.recording.amend import add_metrics
from bench.recording.loop_topics import bucket_ticks, extremes, write_loop_topics
from bench.recording.reader import stream_recording
from bench.report.judge import _judge, first_tick_ns, write_run_loop_topics

TICKS_10_MIN = 3_000_000


def _make(args: argparse.Namespace, workdir: Path) -> Path:
    if args.recording:
        return Path(args.recording)
    prof = load_profile("sine", [f"duration_s={args.realtime or args.sim}", *args.set])
    out = workdir / "run.mcap"
    if args.sim:
        from bench.sim.offline import simulate

        simulate(prof, out)
        if args.capture:
            out = _as_capture(out, workdir / "capture.mcap")
    else:
        from bench.runner.run import RunOptions, run_on_bus
        from bench.transport import resolve_bus_config

        o = run_on_bus(prof, RunOptions(bus=resolve_bus_config(), output=out, mode="realtime"))
        print(f"run: {o.verdict} {o.aborted or ''}")
    return out


def _as_capture(src: Path, dst: Path) -> Path:
    """The frames of an offline recording re-recorded the way a realtime run records them (every frame
    in /can/capture batches, the control plane also per frame), as a realtime recording: what the
    judge step of a long realtime run works on, when the host is too loaded to run one."""
    from bench.protocol import Codec
    from bench.recording import RunWriter, read_recording
    from bench.recording.metadata import DBC_ATTACHMENT

    rec = read_recording(src)
    meta = {k: dict(v) for k, v in rec.metadata.items()}
    meta["run"]["mode"] = "realtime"
    att = {k: ("text/plain", v) for k, v in rec.attachments.items()}
    codec = Codec.from_string(rec.attachments[DBC_ATTACHMENT].decode())
    with RunWriter(dst, codec=codec, metadata=meta, attachments=att, capture=True) as w:
        for f in rec.frames:
            w.frame(f.log_time_ns, f.arbitration_id, f.data)
        for t, ev in rec.events:
            w.event(t, **ev)
    return dst


def _timed(fn):
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--recording")
    g.add_argument("--realtime", type=float, metavar="SECONDS")
    g.add_argument("--sim", type=float, metavar="SECONDS")
    ap.add_argument("--capture", action="store_true", help="with --sim: re-record it as a realtime run records")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="profile override")
    args = ap.parse_args()
    print(f"load average before: {os.getloadavg()}")
    with tempfile.TemporaryDirectory() as d:
        src = _make(args, Path(d))
        rec = stream_recording(src)
        (report, series, prof), judge_s = _timed(lambda: _judge(rec, None, None))
        ticks = len(series.t_s)
        rate = prof.controller.rate_hz
        m = bucket_ticks(rate, n_ticks=prof.n_ticks)
        _idx, decim_s = _timed(lambda: extremes(series.tau_d_nm - series.tau_s_nm, m))
        _t0, t0_s = _timed(lambda: first_tick_ns(rec, series))
        w = Writer(io.BytesIO(), chunk_size=1024 * 1024)
        w.start()
        n_msg, write_s = _timed(lambda: write_loop_topics(w, series, rate_hz=rate, t0_ns=0, n_ticks=prof.n_ticks))
        w.finish()
        copy = Path(d) / "copy.mcap"
        shutil.copy(src, copy)
        _none, amend_s = _timed(lambda: add_metrics(copy, report.as_dict()))
        shutil.copy(src, copy)
        _none, amend_loop_s = _timed(lambda: add_metrics(copy, report.as_dict(), more=lambda wr: write_run_loop_topics(
            wr, rec, series, prof)))
        size = src.stat().st_size
    per_msg = (write_s - decim_s) / max(n_msg, 1)
    per_tick = decim_s / max(ticks, 1)
    print(f"recording: {size / 1e6:.1f} MB, {ticks} judged ticks at {rate:g} Hz, mode {report.metrics['mode']}")
    print(f"judge {judge_s:.2f} s; first-tick scan {t0_s * 1e3:.1f} ms; bucket {m} ticks -> {n_msg} messages")
    print(f"loop write {write_s:.3f} s = decimation {decim_s * 1e3:.1f} ms ({per_tick * 1e9:.0f} ns/tick) + "
          f"{per_msg * 1e6:.2f} us/message")
    print(f"rewrite with metrics {amend_s:.2f} s, with metrics and /loop/tick {amend_loop_s:.2f} s "
          f"(+{amend_loop_s - amend_s:.2f} s)")
    m10 = bucket_ticks(rate, n_ticks=TICKS_10_MIN)
    n10 = len(extremes_count_bound(TICKS_10_MIN, m10))
    est = per_tick * TICKS_10_MIN + per_msg * n10
    scale = TICKS_10_MIN / max(ticks, 1)
    print(f"10-minute 5 kHz run ({TICKS_10_MIN} ticks): bucket {m10} -> at most {n10} messages: /loop/tick "
          f"about {est:.2f} s; judge about {judge_s * scale:.1f} s, rewrite about {amend_s * scale:.1f} s "
          f"(both linear in ticks)")
    print(f"load average after: {os.getloadavg()}")
    return 0


def extremes_count_bound(n_ticks: int, m: int) -> range:
    """At most two messages per bucket of ``m`` ticks."""
    return range(2 * -(-n_ticks // m))


if __name__ == "__main__":
    sys.exit(main())
