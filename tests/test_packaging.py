"""A wheel is a working bench (issue 9, item 0): it carries the DBC and the shipped profiles, and the
installed package finds them from any directory; a user's own ./profiles/ still wins by name.

The wheel is built from a copy of the tracked files (nothing left in the checkout), installed with
``--target`` into a temporary directory and run from an empty one, with that directory first on
PYTHONPATH: the interpreter's dependencies are used, the checkout is not.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


def _tracked_copy(dst: Path) -> Path:
    files = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True, check=True).stdout.split()
    for f in files:
        (dst / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / f, dst / f)
    return dst


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    if shutil.which("git") is None or not (REPO / ".git").exists():
        pytest.skip("needs a git checkout (the wheel is built from the tracked files)")
    src = _tracked_copy(tmp_path_factory.mktemp("src"))
    wheels = tmp_path_factory.mktemp("wheels")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w",
                        str(wheels), str(src)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    (whl,) = wheels.glob("sea_bench-*.whl")
    site = tmp_path_factory.mktemp("site")
    r = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(site), str(whl)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    return whl, site


def _run(site: Path, cwd: Path, *args: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "SEA_BENCH_DBC"}
    env["PYTHONPATH"] = str(site)
    return subprocess.run([sys.executable, "-m", "bench.cli", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=300)


def test_the_wheel_carries_the_dbc_and_every_shipped_profile(installed):
    whl, _site = installed
    names = set(zipfile.ZipFile(whl).namelist())
    assert "bench/_data/dbc/sea_bench.dbc" in names
    shipped = {p.name for p in (REPO / "profiles").glob("*.yaml")}
    assert shipped and {f"bench/_data/profiles/{n}" for n in shipped} <= names
    # every profile's first line names ./profile.schema.json: the editor schema travels with them
    assert "bench/_data/profiles/profile.schema.json" in names


def test_installed_bench_runs_from_an_empty_directory(installed, tmp_path):
    _whl, site = installed
    where = subprocess.run([sys.executable, "-c", "import bench; print(bench.__file__)"], cwd=tmp_path,
                           env={**os.environ, "PYTHONPATH": str(site)}, capture_output=True, text=True)
    assert where.stdout.strip().startswith(str(site)), where.stdout  # the wheel's copy, not the checkout
    listed = _run(site, tmp_path, "profiles")
    assert listed.returncode == 0, listed.stderr
    assert {"step", "sine", "chirp"} <= set(listed.stdout.split()), listed.stdout
    sim = _run(site, tmp_path, "sim", "step", "-o", "step.mcap")
    assert sim.returncode == 0, sim.stderr
    assert (tmp_path / "step.mcap").stat().st_size > 0
    schema = _run(site, tmp_path, "schema")
    assert schema.returncode == 0, schema.stderr
    assert json.loads(schema.stdout) == json.loads((REPO / "profiles" / "profile.schema.json").read_text())


def test_a_users_own_profile_wins_by_name(installed, tmp_path):
    _whl, site = installed
    (tmp_path / "profiles").mkdir()
    text = (REPO / "profiles" / "step.yaml").read_text()
    assert "\nduration_s: 0.3\n" in text
    (tmp_path / "profiles" / "step.yaml").write_text(text.replace("\nduration_s: 0.3\n", "\nduration_s: 0.05\n"))
    listed = _run(site, tmp_path, "profiles")
    assert any(line.split()[:1] == ["step"] and "0.05 s" in line for line in listed.stdout.splitlines()), listed.stdout
    sim = _run(site, tmp_path, "sim", "step", "-o", "mine.mcap", "--json")
    assert sim.returncode in (0, 1), sim.stderr
    assert json.loads(sim.stdout)["metrics"]["samples"] == 250  # 0.05 s at 5 kHz: the user's profile ran
