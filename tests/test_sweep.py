"""`bench sim --sweep`: every combination of the sweeps, one vectorised batch, judged per run."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from bench.cli import app
from bench.errors import ConfigError
from bench.profiles import load_profile
from bench.sim.sweep import run_sweep, sweep_param_sets


def test_sweeps_form_the_cartesian_product():
    sets = sweep_param_sets(["controller.eps_inv=700,900", "controller.tau_max=20,25,30"])
    assert len(sets) == 6
    assert ["controller.eps_inv=700", "controller.tau_max=25"] in sets
    assert len({tuple(s) for s in sets}) == 6


@pytest.mark.parametrize("bad", ["controller.eps_inv", "=1,2", "controller.eps_inv="])
def test_malformed_sweep_is_a_config_error(bad):
    with pytest.raises(ConfigError, match="--sweep"):
        sweep_param_sets([bad])


def test_sweep_runs_each_combination_with_its_own_parameters():
    base = load_profile("step", ["duration_s=0.12"])
    res = run_sweep(base, ["controller.eps_inv=700,1100"])
    assert [p.controller.eps_inv for p in res.profiles] == [700.0, 1100.0]
    # a faster CLF rate settles faster (paper Fig. 3): the runs really differ by their parameter
    assert res.metric("settling_time_s")[1] < res.metric("settling_time_s")[0]


def test_cli_sweep_json_and_exit_code():
    runner = CliRunner()
    r = runner.invoke(app, ["sim", "step", "--set", "duration_s=0.12", "--sweep", "controller.eps_inv=700,900",
                            "--json"])
    rows = json.loads(r.output)
    assert len(rows) == 2 and {"overrides", "passed", "metrics", "failed_limits"} <= set(rows[0])
    assert r.exit_code == (0 if all(row["passed"] for row in rows) else 1)
