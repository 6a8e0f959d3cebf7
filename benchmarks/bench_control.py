"""Micro-benchmarks of bench.control: closed-form RES-CLF QP vs OSQP on the same problems.

Run: ``python benchmarks/bench_control.py`` (prints a table; not a test).
"""

from __future__ import annotations

import contextlib
import os
import statistics
import sys
import time
import timeit

import numpy as np
import osqp
import scipy.sparse as sp

from bench.control import RateEstimator, ResClfQp, ResClfQpBatch

N_STATES = 100_000
REPEATS = 7
N_OSQP = 2_000
N_BATCH = 1_000


def states(rng: np.random.Generator, n: int) -> list[tuple[float, ...]]:
    td = rng.uniform(-10, 10, n)
    th = (td + rng.normal(0, 2.0, n)) / 300.0
    thd = rng.normal(0, 1.0, n)
    tdd = rng.normal(0, 100.0, n)
    tddd = rng.normal(0, 1e4, n)
    return [tuple(map(float, s)) for s in zip(th, thd, td, tdd, tddd)]


def per_call_us(fn, args: list[tuple[float, ...]]) -> float:
    def run() -> None:
        for a in args:
            fn(*a)

    def empty(*_a: float) -> None:
        return None

    def base() -> None:
        for a in args:
            empty(*a)

    t = statistics.median(timeit.repeat(run, number=1, repeat=REPEATS))
    t0 = statistics.median(timeit.repeat(base, number=1, repeat=REPEATS))
    return (t - t0) / len(args) * 1e6, t / len(args) * 1e6


@contextlib.contextmanager
def _quiet_c_stdout():
    """OSQP's polish step prints from C even with verbose=False: silence fd 1 meanwhile."""
    sys.stdout.flush()
    saved = os.dup(1)
    with open(os.devnull, "w") as null:
        os.dup2(null.fileno(), 1)
        try:
            yield
        finally:
            os.dup2(saved, 1)
            os.close(saved)


def osqp_per_problem_us(ctl: ResClfQp, args: list[tuple[float, ...]], tight: bool) -> float:
    res = [ctl.solve(*a) for a in args]
    tol = dict(eps_abs=1e-10, eps_rel=1e-10, polishing=True) if tight else {}
    prob = osqp.OSQP()
    tm = min(ctl.tau_max, 1e30)
    prob.setup(P=sp.csc_matrix([[2.0]]), q=np.zeros(1), A=sp.csc_matrix([[1.0], [1.0]]),
               l=np.array([-np.inf, -tm]), u=np.array([0.0, tm]), verbose=False, **tol)
    l = np.array([-np.inf, -tm])
    t0 = time.perf_counter()
    for r in res:
        s = abs(r.psi1) or 1.0
        prob.update(Ax=np.array([r.psi1 / s, 1.0]), l=l, u=np.array([-r.psi0 / s, tm]))
        prob.solve(raise_error=False)
    return (time.perf_counter() - t0) / len(res) * 1e6


def main() -> int:
    rng = np.random.default_rng(0)
    ctl = ResClfQp(J=0.01, b=0.5, k=300.0, eps=1.0 / 900.0, tau_max=20.0)
    args = states(rng, N_STATES)
    solve_net, solve_gross = per_call_us(ctl.solve, args)
    cmd_net, cmd_gross = per_call_us(ctl.command, args)
    osqp_default = osqp_per_problem_us(ctl, args[:N_OSQP], tight=False)
    with _quiet_c_stdout():
        osqp_tight = osqp_per_problem_us(ctl, args[:N_OSQP], tight=True)

    batch = ResClfQpBatch(ctl.J, ctl.b, ctl.k, ctl.eps, ctl.tau_max)
    arr = [np.array(c) for c in zip(*args[:N_BATCH])]
    t_batch = statistics.median(timeit.repeat(lambda: batch.solve(*arr), number=100, repeat=REPEATS)) / 100

    est = RateEstimator(1.0 / 5000.0, 1000.0)
    thetas = [a[0] for a in args]
    t_est = statistics.median(timeit.repeat(lambda: [est.update(x) for x in thetas], number=1,
                                            repeat=REPEATS)) / len(thetas) * 1e6

    active = sum(ctl.solve(*a).active for a in args) / len(args)
    rows = [
        ("ResClfQp.solve", solve_net, solve_gross),
        ("ResClfQp.command", cmd_net, cmd_gross),
        ("OSQP update+solve (default tol)", osqp_default, osqp_default),
        ("OSQP update+solve (1e-10, polish)", osqp_tight, osqp_tight),
        (f"ResClfQpBatch.solve per element (n={N_BATCH})", t_batch / N_BATCH * 1e6,
         t_batch / N_BATCH * 1e6),
        ("RateEstimator.update (float)", t_est, t_est),
    ]
    print(f"python {sys.version.split()[0]}, {N_STATES} random states ({active:.0%} active), "
          f"median of {REPEATS} repeats")
    print(f"{'operation':46s} {'us/call':>9s} {'incl. loop':>11s}")
    for name, net, gross in rows:
        print(f"{name:46s} {net:9.3f} {gross:11.3f}")
    print(f"OSQP (default tol) / solve   = {osqp_default / solve_net:8.1f}x")
    print(f"OSQP (default tol) / command = {osqp_default / cmd_net:8.1f}x")
    print(f"OSQP (tight tol)   / solve   = {osqp_tight / solve_net:8.1f}x")
    print(f"batch per element / command  = {t_batch / N_BATCH * 1e6 / cmd_net:8.3f}")
    print(f"batch solve total (n={N_BATCH}): {t_batch * 1e6:.1f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
