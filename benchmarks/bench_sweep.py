"""Robustness sweep speed and memory: in-process batch vs ``--dask local:N``; peak memory of a big sweep.

Run: ``python benchmarks/bench_sweep.py [--profile step] [--samples 2000] [--workers 2]
[--memory-samples 100000]`` (prints figures; not a test).

1. Throughput: the same sweep (``rig.k_nm_per_rad=pct(20)``, ``controller.transport_delay_ticks=uniform(0,2)``)
   in process and on a fresh LocalCluster of ``--workers`` processes (cluster start-up timed apart);
   the two summaries must be equal (checked, printed).
2. Memory: ``--memory-samples`` runs in process, in a child process, its peak RSS
   (``ru_maxrss``) printed, next to the same sweep with a tenth of the samples: what grows with N
   is the per-run metric arrays (8 B per run and metric), not the series.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

VARY = ["rig.k_nm_per_rad=pct(20)", "controller.transport_delay_ticks=uniform(0,2)"]


def _study(profile_name: str, samples: int, seed: int):
    from bench.profiles import load_profile
    from bench.study.controllers import controller_profiles
    from bench.study.design import make_design

    p = load_profile(profile_name)
    return controller_profiles(p, ["res_clf_qp"]), make_design(p, VARY, samples=samples, seed=seed)


def throughput(profile_name: str, samples: int, workers: int) -> None:
    from bench.study.dask_exec import DaskExecutor, DaskTarget, dask_client
    from bench.study.sweep import CHUNK_RUNS, dask_chunk_runs, run_study

    profs, design = _study(profile_name, samples, 1)
    t = time.perf_counter()
    local = run_study(profs, design)
    t_local = time.perf_counter() - t
    t = time.perf_counter()
    with dask_client(DaskTarget(n_workers=workers)) as client:
        client.wait_for_workers(workers)
        client.run(lambda: __import__("bench.study.sweep"))  # imports on every worker, before timing
        t_start = time.perf_counter() - t
        chunk = dask_chunk_runs(samples, workers)
        t = time.perf_counter()
        remote = run_study(profs, design, executor=DaskExecutor(client), chunk_runs=chunk)
        t_dask = time.perf_counter() - t
        worker_rss = client.run(lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
    print(f"profile {profile_name}, {samples} samples, vary {' '.join(VARY)}; "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} (other work on the host counts)")
    print(f"  in-process          {t_local:8.2f} s  {samples / t_local:8.1f} runs/s (chunks of {CHUNK_RUNS}; "
          f"{local.cpu_s:.1f} CPU s, {local.cpu_s / t_local:.2f} CPUs obtained)")
    print(f"  dask local:{workers:<2d}       {t_dask:8.2f} s  {samples / t_dask:8.1f} runs/s (chunks of {chunk}; "
          f"{remote.cpu_s:.1f} CPU s, {remote.cpu_s / t_dask:.2f} CPUs obtained; "
          f"cluster start and imports {t_start:.2f} s, not counted)")
    print(f"  speed-up            {t_local / t_dask:8.2f} x on {workers} worker processes")
    print(f"  summaries equal     {local.as_dict() == remote.as_dict()}")
    print(f"  peak RSS: client {_rss_mib():.0f} MiB, workers "
          + ", ".join(f"{v / 1024:.0f} MiB" for v in worker_rss.values()))


def _rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def memory_child(profile_name: str, samples: int) -> None:
    from bench.study.sweep import run_study

    profs, design = _study(profile_name, samples, 2)
    t = time.perf_counter()
    s = run_study(profs, design)
    wall = time.perf_counter() - t
    c = s.controllers["res_clf_qp"]
    print(json.dumps({"samples": samples, "peak_rss_mib": _rss_mib(), "wall_s": wall, "pass_rate": c.pass_rate}))


def memory(profile_name: str, samples: int) -> None:
    print(f"peak memory, in process, profile {profile_name}:")
    for n in (max(1, samples // 10), samples):
        out = subprocess.run([sys.executable, __file__, "--profile", profile_name, "--child-memory", str(n)],
                             capture_output=True, text=True, check=True).stdout
        r = json.loads(out.strip().splitlines()[-1])
        print(f"  {r['samples']:>8d} runs: peak RSS {r['peak_rss_mib']:7.0f} MiB "
              f"({'under' if r['peak_rss_mib'] < 1024 else 'OVER'} 1 GiB), {r['wall_s']:.0f} s, "
              f"{r['samples'] / r['wall_s']:.0f} runs/s, pass rate {100 * r['pass_rate']:.1f} %")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="step")
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--memory-samples", type=int, default=100_000)
    ap.add_argument("--skip-memory", action="store_true")
    ap.add_argument("--child-memory", type=int, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child_memory is not None:
        memory_child(a.profile, a.child_memory)
        return 0
    throughput(a.profile, a.samples, a.workers)
    if not a.skip_memory:
        memory(a.profile, a.memory_samples)
    return 0


if __name__ == "__main__":
    sys.exit(main())
