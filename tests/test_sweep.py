"""`bench sim --sweep`: every combination of the sweeps, run as a study (bench.study.grid), judged per run.

The grid on Dask equals this in-process grid bit for bit: tests/test_study_dask.py.
"""

from __future__ import annotations

import itertools
import json

import pytest
from typer.testing import CliRunner

from bench.cli import app
from bench.errors import ConfigError
from bench.profiles import load_profile
from bench.study.grid import make_grid, run_grid

SHORT = ["--set", "duration_s=0.12"]
GRID = ["controller.eps_inv=700,1100", "controller.transport_delay_ticks=0,2"]


def test_sweeps_form_the_cartesian_product_in_product_order():
    d = make_grid(["controller.eps_inv=700,900", "controller.tau_max=20,25,30"])
    assert d.n_runs == 6
    combos = [[f"controller.eps_inv={a}", f"controller.tau_max={b}"]
              for a, b in itertools.product(["700", "900"], ["20", "25", "30"])]
    assert [d.overrides(s) for s in range(d.n_runs)] == combos
    with pytest.raises(IndexError):
        d.overrides(6)


@pytest.mark.parametrize("bad", [["controller.eps_inv"], ["=1,2"], ["controller.eps_inv="],
                                 ["controller.eps_inv=1,2", "controller.eps_inv=3"]])
def test_malformed_sweep_is_a_config_error(bad):
    with pytest.raises(ConfigError, match="--sweep"):
        make_grid(bad)


def test_sweep_runs_each_combination_with_its_own_parameters():
    base = load_profile("step", ["duration_s=0.12"])
    res = run_grid(base, make_grid(["controller.eps_inv=700,1100"]))
    assert [r["overrides"] for r in res.rows] == [["controller.eps_inv=700"], ["controller.eps_inv=1100"]]
    # a faster CLF rate settles faster (paper Fig. 3): the runs really differ by their parameter
    assert res.metric("settling_time_s")[1] < res.metric("settling_time_s")[0]


def test_chunking_does_not_change_the_grid():
    base = load_profile("step", ["duration_s=0.12"])
    one = run_grid(base, make_grid(GRID))
    split = run_grid(base, make_grid(GRID), chunk_runs=3)  # chunks of 3 and 1
    assert split.rows == one.rows and len(one.rows) == 4


def _invoke(args: list[str]) -> tuple[int, object]:
    r = CliRunner().invoke(app, args)
    return r.exit_code, json.loads(r.stdout)


def test_cli_sweep_json_and_exit_code():
    code, rows = _invoke(["sim", "step", *SHORT, "--sweep", "controller.eps_inv=700,900", "--json"])
    assert len(rows) == 2 and {"overrides", "passed", "metrics", "failed_limits"} <= set(rows[0])
    assert code == (0 if all(row["passed"] for row in rows) else 1)


def test_each_grid_point_is_the_single_run_with_those_set_values(tmp_path):
    """A grid point is `bench sim --set K=V ...` with its values: the same metrics (the step profile's
    locked rig is bit-exact between the batch and the offline run), verdict and failed limits."""
    _, rows = _invoke(["sim", "step", *SHORT, *sum((["--sweep", g] for g in GRID), []), "--json"])
    combos = [[f"controller.eps_inv={a}", f"controller.transport_delay_ticks={b}"]
              for a, b in itertools.product(["700", "1100"], ["0", "2"])]
    assert [row["overrides"] for row in rows] == combos
    for i, (row, combo) in enumerate(zip(rows, combos)):
        sets = sum((["--set", o] for o in combo), [])
        code, single = _invoke(["sim", "step", *SHORT, *sets, "-o", str(tmp_path / f"r{i}.mcap"), "--json"])
        assert {k: v for k, v in single["metrics"].items() if k != "mode"} == \
               {k: v for k, v in row["metrics"].items() if k != "mode"}, row["overrides"]
        assert single["passed"] == row["passed"] and code in (0, 1)
        failed = [f"{lim['metric']} {lim['op']} {lim['limit']:g}" for lim in single["limits"] if not lim["passed"]]
        assert failed == row["failed_limits"]
    # the four points differ from each other (no key silently ignored)
    assert len({json.dumps(r["metrics"], sort_keys=True) for r in rows}) == 4


def test_dask_needs_sweep():
    r = CliRunner().invoke(app, ["sim", "step", *SHORT, "--dask", "local:2"])
    assert r.exit_code == 2 and "--dask" in r.stderr
