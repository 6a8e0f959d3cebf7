"""Protocol timing: us per encode/decode per message (fast path vs cantools) and per CRC.

Run: python benchmarks/bench_protocol.py [--n 20000]
Also prints the bus load of the bench's traffic on classic CAN 1 Mbit/s and CAN FD 1/5 Mbit/s.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import timeit

from cantools.autosar.end_to_end import compute_profile2_crc

from bench.protocol import Codec, bus_load, e2e_context, e2e_crc, frames, profile2_crc


def _sample(codec: Codec, name: str) -> dict:
    spec = codec.messages[name]
    out = {}
    for sg in spec.signals:
        if sg.is_float:
            out[sg.name] = 1.25
        elif sg.is_integer:
            out[sg.name] = (sg.raw_min + sg.raw_max) // 3
        else:
            out[sg.name] = sg.maximum / 3
    return out


def _us(fn, n: int) -> float:
    return min(timeit.repeat(fn, number=n, repeat=5)) / n * 1e6


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=20000)
    n = ap.parse_args().n
    codec = Codec.load()
    print(f"python {platform.python_version()} on {platform.machine()}, {os.cpu_count()} cpus; "
          f"best of 5 x {n}")
    hdr = (f"{'message':16s} {'fast enc':>9s} {'fast dec':>9s} {'ct enc':>8s} {'ct dec':>8s} "
           f"{'ct enc+crc':>10s}   [us]")
    print(hdr)
    for name, spec in codec.messages.items():
        sig = _sample(codec, name)
        fid = spec.frame_id
        if spec.protected:
            fast_sig = {k: v for k, v in sig.items() if k not in ("CRC", "AliveCounter")}
            enc = lambda: codec.encode(name, fast_sig, counter=5)  # noqa: E731  (incl. counter + CRC)
        else:
            enc = lambda: codec.encode(name, sig)  # noqa: E731
        _, data = enc()
        m = codec.db.get_message_by_name(name)
        ct_enc = lambda: m.encode(sig)  # noqa: E731
        did = spec.e2e_data_id
        ct_full = (lambda: compute_profile2_crc(m.encode(sig), did)) if spec.protected else ct_enc
        print(f"{name:16s} {_us(enc, n):9.2f} {_us(lambda: codec.decode(fid, data), n):9.2f} "
              f"{_us(ct_enc, n):8.2f} {_us(lambda: m.decode(data), n):8.2f} {_us(ct_full, n):10.2f}")
    payload = bytes(range(8))
    ctx = e2e_context(65, 1, 0x21, 0x230)
    print(f"CRC profile 2: table {_us(lambda: profile2_crc(payload, 17), n):.2f} us, "
          f"cantools compute_profile2_crc {_us(lambda: compute_profile2_crc(payload, 17), n):.2f} us; "
          f"with the 4-byte context: table {_us(lambda: e2e_crc(payload, ctx), n):.2f} us")
    print(f"check_e2e (plain stream): {_us(lambda: codec.check_e2e('EncoderFeedback', payload), n):.2f} us")
    sp = [frames.torque_setpoint(codec, 1.0, 0.0, 0.0, k, session=0x0121)[1] for k in range(n)]

    def stream() -> None:  # n frames of a 12-bit freshness stream, in sequence, through a fresh receiver
        rx = codec.e2e_receiver("TorqueSetpoint", session=0x0121)
        for data in sp:
            rx.check(data, 0.0)

    per = min(timeit.repeat(stream, number=1, repeat=5)) / n * 1e6
    print(f"E2EReceiver.check (12-bit freshness stream, in sequence): {per:.2f} us")

    # Bench traffic: 5 kHz loop (EncoderFeedback + MotorCommand per tick), setpoints at 1 kHz,
    # telemetry and truth at 500 Hz, 3 heartbeats at 10 Hz. All 8-byte standard frames.
    rate = 5000 * 2 + 1000 + 500 + 500 + 3 * 10
    print(f"\nbench traffic: {rate} frames/s of 8-byte standard frames "
          "(5 kHz encoder + command, 1 kHz setpoint, 500 Hz telemetry + truth, 3 x 10 Hz heartbeat)")
    for label, kw in (("classic 1 Mbit/s", dict(bitrate=1e6)),
                      ("CAN FD 1/5 Mbit/s", dict(bitrate=1e6, fd=True, data_bitrate=5e6))):
        worst = bus_load({8: rate}, **kw)
        best = bus_load({8: rate}, stuffing=False, **kw)
        loop = bus_load({8: 10000}, **kw)
        print(f"  {label:18s}: load {best:6.1%} (no stuffing) .. {worst:6.1%} (worst-case stuffing); "
              f"loop frames alone {loop:6.1%} worst case")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
