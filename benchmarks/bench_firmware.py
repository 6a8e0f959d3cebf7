"""Figures of the C reference driver (prints figures; not a test).

1. ns per control step (theta from counts, rate estimator, RES-CLF QP with saturation): the C core
   (float32, -O2, a loop inside C: no ctypes cost per step) vs the Python core (ResClfQp.solve +
   RateEstimator.update + theta_delta_from_counts), and a whole encoder frame through each driver's
   frame handler (C through ctypes, so that one includes the ctypes call);
2. the Cortex-M4F image of the core: text/data/bss and the library symbols it links (none of malloc,
   printf, stdio), when arm-none-eabi-gcc is installed (``--install-arm`` installs Debian's
   gcc-arm-none-eabi with apt-get when it is missing);
3. realtime runs side by side, Python driver vs C driver, same profile, one after the other:
   achieved rate, late cycles (deadline misses), latency encoder-sent -> command-applied p50/p99/max.

    python benchmarks/bench_firmware.py [--profile step] [--repeat 2] [--steps 200000] [--install-arm]
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from bench import firmware as fw  # noqa: E402
from bench.control import RateEstimator, ResClfQp, theta_delta_from_counts  # noqa: E402
from bench.driver.core import DriverCore  # noqa: E402
from bench.profiles import load_profile  # noqa: E402
from bench.protocol import Codec, frames  # noqa: E402
from bench.runner.run import RunOptions, run_on_bus  # noqa: E402
from bench.transport import resolve_bus_config  # noqa: E402

COLS = ("achieved_rate_hz", "late_cycles", "late_cycle_pct", "latency_p50_us", "latency_p99_us", "latency_max_us",
        "overruns", "rejected_frames", "rms_error_nm")


def control_step_ns(n: int) -> tuple[float, float]:
    lib = fw.load_lib()
    lib.sea_shim_clf_loop(1000)
    t = time.perf_counter_ns()
    lib.sea_shim_clf_loop(n)
    c_ns = (time.perf_counter_ns() - t) / n
    qp = ResClfQp(0.025, 1.0, 300.0, 1 / 900, 30.0)
    est = RateEstimator(2e-4, 1000.0)
    m = max(n // 20, 1000)
    t = time.perf_counter_ns()
    for i in range(m):
        th = theta_delta_from_counts((i * 7) & 0x3FFFF, 0, 1 << 18)
        qp.solve(th, est.update(th), 5.0)
    return c_ns, (time.perf_counter_ns() - t) / m


def frame_ns(n: int) -> tuple[float, float]:
    from test_driver_core import Bench

    out = []
    for core in (fw.CDriverCore, DriverCore):
        import test_driver_core as tdc

        tdc.DriverCore = core
        b = Bench()
        b.sp(0.0, 5.0)
        b.enc(0.0)
        b.ctl(0.0, "ENABLE")
        codec = Codec.load()
        fr = [frames.encoder_feedback(codec, k + 1, (k * 7) & 0x3FFFF, 0, (k + 1) % 16) for k in range(n)]
        t = time.perf_counter_ns()
        for k, (fid, data) in enumerate(fr):
            b.d.on_frame(fid, data, 1e-4 * k)
        out.append((time.perf_counter_ns() - t) / n)
    tdc.DriverCore = DriverCore
    return out[0], out[1]


def arm_report(install: bool) -> str:
    if shutil.which("arm-none-eabi-gcc") is None and install and shutil.which("apt-get"):
        subprocess.run(["apt-get", "install", "-y", "-q", "--no-install-recommends", "gcc-arm-none-eabi",
                        "libnewlib-arm-none-eabi"], check=False, capture_output=True)
    if shutil.which("arm-none-eabi-gcc") is None:
        return "Cortex-M4F: skipped (no arm-none-eabi-gcc; --install-arm or apt-get install gcc-arm-none-eabi)"
    from test_firmware import arm_link_report

    r = subprocess.run(["make", "-s", "-C", str(fw.FIRMWARE), "arm"], capture_output=True, text=True)
    if r.returncode:
        return f"Cortex-M4F: build failed: {r.stderr.strip()[-300:]}"
    sizes, bad = arm_link_report(fw.BUILD / "arm" / "sea_core.elf")
    return (f"Cortex-M4F image (core + portable loop, -Os, newlib nano): text {sizes['text']} B, data {sizes['data']} B, "
            f"bss {sizes['bss']} B; malloc/printf/stdio linked: {', '.join(bad) or 'none'}")


def realtime(profile: str, repeat: int) -> list[tuple[str, dict]]:
    exe = fw.build("sea-driver")
    prof = load_profile(profile)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(repeat):
            for label, drv in (("python", None), ("c", exe)):
                o = run_on_bus(prof, RunOptions(bus=resolve_bus_config(), output=Path(tmp) / f"{label}{k}.mcap",
                                                driver_exe=drv))
                m = dict(o.report.metrics if o.report else {})
                m.update(o.timing)
                if o.aborted:
                    m["aborted"] = o.aborted
                rows.append((label, m))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="step")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--steps", type=int, default=200000)
    ap.add_argument("--install-arm", action="store_true")
    a = ap.parse_args()
    c_ns, py_ns = control_step_ns(a.steps)
    print(f"control step (counts -> theta, rate, QP): C {c_ns:.1f} ns, Python {py_ns:.0f} ns ({py_ns / c_ns:.0f}x)")
    cf, pf = frame_ns(20000)
    print(f"encoder frame through the driver core: C via ctypes {cf / 1e3:.2f} us, Python {pf / 1e3:.2f} us")
    print(arm_report(a.install_arm))
    print(f"realtime {a.profile}, host-local bus, {a.repeat} run(s) each, alternating:")
    print("driver  " + "  ".join(f"{c:>16}" for c in COLS))
    for label, m in realtime(a.profile, a.repeat):
        print(f"{label:7} " + "  ".join(f"{m.get(c, float('nan')):>16.4g}" if isinstance(m.get(c), (int, float))
                                         else f"{str(m.get(c, '-')):>16}" for c in COLS)
              + (f"  aborted: {m['aborted']}" if "aborted" in m else ""))


if __name__ == "__main__":
    main()
