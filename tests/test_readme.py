"""The README's quick start stays true: CI runs exactly its test command; its commands exist."""

from __future__ import annotations

import re
from pathlib import Path

from typer.testing import CliRunner

from bench.cli import app

ROOT = Path(__file__).resolve().parents[1]


def _quick_start_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```sh\n(.+?)\n```", section)


def test_quick_start_is_two_commands_and_ci_runs_the_test_one():
    cmds = _quick_start_commands()
    assert len(cmds) == 2
    run_cmd, test_cmd = cmds
    assert run_cmd.endswith("bench run step")
    assert "pytest" in test_cmd
    assert test_cmd in (ROOT / ".ci" / "run").read_text()


def test_every_command_in_the_readme_table_exists():
    text = (ROOT / "README.md").read_text()
    names = set(re.findall(r"\| `bench (\w+)", text))
    assert {"sim", "run", "report", "paper", "profiles", "emulate", "drive"} <= names
    runner = CliRunner()
    for name in names:
        result = runner.invoke(app, [name, "--help"])
        assert result.exit_code == 0, (name, result.output)


def test_layout_names_every_room():
    """README "Layout" lists every package and top-level module of bench, the plant, the benchmarks and
    every shipped profile (and the schema next to them)."""
    text = (ROOT / "README.md").read_text()
    layout = text.split("## Layout", 1)[1].split("\n## ", 1)[0]
    rooms = [f"bench/{p.name}" for p in sorted((ROOT / "bench").iterdir())
             if (p.is_dir() and (p / "__init__.py").is_file()) or (p.suffix == ".py" and p.name != "__init__.py")]
    rooms += ["plant_emulator", "benchmarks/", "profiles/", "profile.schema.json"]
    rooms += [p.stem for p in sorted((ROOT / "profiles").glob("*.yaml"))]
    missing = [r for r in rooms if r not in layout and r.rsplit("/", 1)[-1] not in layout]
    assert missing == []
    assert len(rooms) > 25
