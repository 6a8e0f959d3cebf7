"""Fault injector cost: microseconds per send through FaultyBus with no fault window open, against
the inner bus alone (python-can's virtual bus).

Run: python benchmarks/bench_faults.py [--n 20000]
"""

from __future__ import annotations

import argparse
import math
import time

from bench.faults import FaultyBus
from bench.protocol import Codec, frames
from bench.transport import open_bus, resolve_bus_config


def _per_send(bus, rx, fid: int, data: bytes, n: int) -> float:
    best = math.inf
    for _ in range(5):
        t = time.perf_counter()
        for _ in range(n):
            bus.send(fid, data)
        best = min(best, (time.perf_counter() - t) / n)
        while rx.recv(0) is not None:  # keep the receiving queue small
            pass
    return best


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=20000)
    n = ap.parse_args().n
    codec = Codec.load()
    tx = open_bus(resolve_bus_config("virtual", "bench-faults"))
    rx = open_bus(resolve_bus_config("virtual", "bench-faults"))
    try:
        fb = FaultyBus(tx, [{"type": "drop", "node": "bench", "message": "TorqueSetpoint", "t_start_s": 1e5}],
                       codec=codec)
        fid, data = frames.torque_setpoint(codec, 0.001, 0.0, 0.0, 1)
        inner = _per_send(tx, rx, fid, data, n)
        wrapped = _per_send(fb, rx, fid, data, n)
    finally:
        tx.close()
        rx.close()
    print(f"inner virtual bus      {inner * 1e6:8.3f} us/send")
    print(f"FaultyBus, no window   {wrapped * 1e6:8.3f} us/send")
    print(f"injector overhead      {(wrapped - inner) * 1e6:8.3f} us/send")


if __name__ == "__main__":
    main()
