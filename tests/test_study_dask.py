"""`bench sweep --dask` and `bench sim --sweep --dask`: the chunks on a real LocalCluster of 2 worker
processes (issue 10, item 4).

The result must be the in-process batch's, bit for bit, also when a worker is killed while it is
inside a chunk (seen through the chunk's start event on the scheduler, then SIGKILL of that process).
"""

from __future__ import annotations

import json
import os
import signal
import threading
from collections import Counter

import numpy as np
import pytest

pytest.importorskip("distributed")

from bench.profiles import load_profile  # noqa: E402
from bench.study.controllers import controller_profiles  # noqa: E402
from bench.study.dask_exec import START_TOPIC, DaskExecutor, DaskTarget, dask_client  # noqa: E402
from bench.study.design import make_design  # noqa: E402
from bench.study.grid import make_grid, run_grid  # noqa: E402
from bench.study.sweep import SweepReducer, run_study  # noqa: E402

VARY = ["rig.k_nm_per_rad=pct(20)", "controller.transport_delay_ticks=uniform(0,2)", "rig.b_nms=normal(1.0,0.1)"]


@pytest.fixture(scope="module")
def client():
    with dask_client(DaskTarget(n_workers=2)) as c:
        c.wait_for_workers(2, timeout=60)
        yield c


def _sweep(profile, design, chunk, executor=None):
    profs = controller_profiles(profile, ["res_clf_qp"])
    red = SweepReducer(profs, design.n_runs)
    summary = run_study(profs, design, executor=executor, chunk_runs=chunk, reducer=red)
    return summary.as_dict(), red


def _assert_same(a: SweepReducer, b: SweepReducer) -> None:
    for c in a.values:
        assert np.array_equal(a.passed[c], b.passed[c])
        assert a.values[c].keys() == b.values[c].keys()
        for k in a.values[c]:
            assert np.array_equal(a.values[c][k], b.values[c][k], equal_nan=True), k


def test_local_cluster_is_loopback_with_two_worker_processes(client):
    info = client.scheduler_info()
    assert len(info["workers"]) == 2
    assert client.scheduler.address.startswith("tcp://127.0.0.1:")
    assert all(w.startswith("tcp://127.0.0.1:") for w in info["workers"])
    # every listening HTTP server (no dashboard: health routes only) is on loopback too
    assert client.run_on_scheduler(lambda dask_scheduler: dask_scheduler.http_server.address) == "127.0.0.1"
    assert set(client.run(lambda dask_worker: dask_worker.http_server.address).values()) == {"127.0.0.1"}
    pids = client.run(os.getpid)
    assert len(set(pids.values())) == 2 and os.getpid() not in pids.values()


def test_dask_equals_in_process_bit_for_bit(client):
    p = load_profile("step", ["duration_s=0.1"])
    d = make_design(p, VARY, samples=24, seed=11)
    local, red_local = _sweep(p, d, 24)
    remote, red_remote = _sweep(p, d, 5, DaskExecutor(client))  # other chunks, two processes
    assert remote == local
    _assert_same(red_local, red_remote)
    assert len(set(red_local.values["res_clf_qp"]["rms_error_nm"])) > 1


def test_a_worker_killed_inside_a_chunk_costs_a_resubmission_not_the_result(client):
    p = load_profile("step", ["duration_s=0.3"])
    d = make_design(p, VARY, samples=120, seed=5)
    starts: Counter = Counter()
    killed: dict = {}
    lock = threading.Lock()

    def on_start(event) -> None:  # runs in the client's event loop as the scheduler publishes the event
        _t, msg = event
        with lock:
            starts[msg["chunk"]] += 1
            if not killed:
                killed.update(msg)
                os.kill(msg["pid"], signal.SIGKILL)

    client.subscribe_topic(START_TOPIC, on_start)
    try:
        remote, red_remote = _sweep(p, d, 40, DaskExecutor(client))
    finally:
        client.unsubscribe_topic(START_TOPIC)
    assert killed, "no chunk started"
    assert starts[killed["chunk"]] >= 2, (killed, starts)  # the killed chunk ran again
    local, red_local = _sweep(p, d, 120)
    assert remote == local
    _assert_same(red_local, red_remote)
    client.wait_for_workers(2, timeout=60)  # the nanny restarted the killed worker


def test_cli_sweep_on_a_local_cluster_prints_the_in_process_result():
    from typer.testing import CliRunner

    from bench.cli import app

    args = ["sweep", "step", "--set", "duration_s=0.1", "--samples", "12", "--seed", "3", "--json",
            "--vary", "rig.k_nm_per_rad=pct(20)", "--vary", "controller.transport_delay_ticks=uniform(0,2)"]
    local = CliRunner().invoke(app, args)
    remote = CliRunner().invoke(app, [*args, "--dask", "local:2"])
    assert remote.exit_code == local.exit_code and local.exit_code in (0, 1), remote.output
    assert remote.stdout == local.stdout and '"runs": 12' in local.stdout


def test_grid_on_dask_equals_the_in_process_grid_bit_for_bit(client):
    """`bench sim --sweep` is a study: its grid runs through the same executor, one run per chunk here."""
    p = load_profile("step", ["duration_s=0.1"])
    d = make_grid(["controller.eps_inv=700,900,1100", "controller.transport_delay_ticks=0,2"])
    local = run_grid(p, d)
    remote = run_grid(p, d, executor=DaskExecutor(client), chunk_runs=1)
    assert len(local.rows) == 6 and remote.rows == local.rows
    assert len({r["metrics"]["rms_error_nm"] for r in local.rows}) == 6


def test_cli_grid_on_a_local_cluster_prints_the_in_process_result():
    from typer.testing import CliRunner

    from bench.cli import app

    args = ["sim", "step", "--set", "duration_s=0.1", "--json",
            "--sweep", "controller.eps_inv=700,1100", "--sweep", "rig.k_nm_per_rad=270,330"]
    local = CliRunner().invoke(app, args)
    remote = CliRunner().invoke(app, [*args, "--dask", "local:2"])
    assert remote.exit_code == local.exit_code and local.exit_code in (0, 1), remote.output
    assert remote.stdout == local.stdout and len(json.loads(local.stdout)) == 4
