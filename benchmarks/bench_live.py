"""Does the live view slow the loop? Realtime runs with and without ``--live``, interleaved, side by side.

    python benchmarks/bench_live.py [--runs 4] [--profile sine] [--duration 3]

Prints, per variant, the median and the range of the deadline figures each run reports
(``deadline_miss_pct`` when the bench has it, else ``late_cycle_pct``), latency p99 and the bench's
CPU, plus the host's load average before and after (a loaded host makes every figure worse).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

KEYS = ("deadline_miss_pct", "late_cycle_pct", "latency_p99_us", "bench_cpu_pct")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run(profile: str, duration: float, live: bool, out: Path) -> dict:
    cmd = [sys.executable, "-m", "bench.cli", "run", profile, "--set", f"duration_s={duration}", "--json",
           "-o", str(out)]
    if live:
        cmd += ["--live-at", f"127.0.0.1:{_free_port()}"]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    try:
        return json.loads(p.stdout).get("metrics", {})
    except ValueError:
        return {"error": p.stderr.strip().splitlines()[-1:]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=4)
    ap.add_argument("--profile", default="sine")
    ap.add_argument("--duration", type=float, default=3.0)
    a = ap.parse_args()
    print(f"load average before: {os.getloadavg()}")
    results: dict[bool, list[dict]] = {False: [], True: []}
    with tempfile.TemporaryDirectory() as d:
        for k in range(a.runs):
            for live in (False, True):
                results[live].append(_run(a.profile, a.duration, live, Path(d) / f"{k}-{live}.mcap"))
    print(f"load average after: {os.getloadavg()}")
    for live, rows in results.items():
        print(f"\n{'with' if live else 'without'} --live ({len(rows)} runs of {a.profile}, {a.duration:g} s):")
        for key in KEYS:
            vals = [r[key] for r in rows if isinstance(r.get(key), (int, float))]
            if vals:
                print(f"  {key:20s} median {statistics.median(vals):8.2f}   min {min(vals):8.2f}   max {max(vals):8.2f}")
        errors = [r["error"] for r in rows if "error" in r]
        if errors:
            print(f"  runs without figures: {len(errors)} ({errors[0]})")


if __name__ == "__main__":
    main()
