"""The layering rules, from the import graph of the tree (static: every import, lazy ones too).

- the control and physics core (``bench/control``, ``plant_emulator/models*``, ``plant_emulator/integrator``)
  never imports python-can (``can``), directly or through anything it imports;
- nothing under ``plant_emulator`` needs the bench's orchestration: no import, however indirect, of
  ``bench.runner``, ``bench.sim`` or the bench CLI (``bench.cli``, ``bench.cli_progress``); the plant may use
  the wire layer (``bench.protocol``, ``bench.transport``) and the options shared by the three CLIs
  (``bench.cli_common``);
- ``bench.profiles`` and ``bench.faults`` do not import each other in a loop (the lazy import that hid one
  is gone): the profile validator reads fault specs, fault specs never read profiles.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("bench", "plant_emulator")

CORE_GLOBS = ("bench/control/*.py", "plant_emulator/models*.py", "plant_emulator/integrator.py")
PLANT_FORBIDDEN = ("bench.runner", "bench.sim", "bench.cli", "bench.cli_progress")


def _module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(tree: ast.AST, module: str, is_pkg: bool) -> set[str]:
    """Every module name an import statement in ``tree`` may load (``from a import b``: a and a.b)."""
    out: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for child in node.orelse:  # the TYPE_CHECKING branch never runs
                visit(child)
            return
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".") if is_pkg else module.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            out.add(target)
            out.update(f"{target}.{a.name}" for a in node.names)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return out


def import_graph(root: Path, packages: tuple[str, ...] = PACKAGES) -> dict[str, set[str]]:
    """Module -> the modules it imports (names outside ``packages`` kept as given, e.g. ``can``)."""
    graph: dict[str, set[str]] = {}
    for pkg in packages:
        for path in sorted((root / pkg).rglob("*.py")):
            name = _module_name(root, path)
            tree = ast.parse(path.read_text(), filename=str(path))
            graph[name] = _imports(tree, name, path.name == "__init__.py")
    return graph


def closure(graph: dict[str, set[str]], start: str) -> dict[str, str]:
    """Every module ``start`` loads (with its parent packages), each mapped to the module that imported it."""
    seen: dict[str, str] = {start: ""}
    todo = [start]
    while todo:
        mod = todo.pop()
        parts = mod.split(".")
        deps = set(graph.get(mod, ()))
        deps.update(".".join(parts[:i]) for i in range(1, len(parts)))  # a submodule runs its packages
        for dep in deps:
            if dep and dep not in seen and (dep in graph or dep.split(".")[0] not in PACKAGES):
                seen[dep] = mod
                todo.append(dep)
    return seen


def _chain(seen: dict[str, str], mod: str) -> str:
    out = [mod]
    while seen.get(out[-1]):
        out.append(seen[out[-1]])
    return " <- ".join(out)


def violations(graph: dict[str, set[str]], starts: list[str], forbidden: tuple[str, ...]) -> list[str]:
    """Import chains from any of ``starts`` to a module named by (or under) ``forbidden``."""
    bad = []
    for start in starts:
        seen = closure(graph, start)
        for mod in sorted(seen):
            if any(mod == f or mod.startswith(f + ".") for f in forbidden):
                bad.append(_chain(seen, mod))
    return bad


def _core_modules(root: Path) -> list[str]:
    mods = sorted({_module_name(root, p) for g in CORE_GLOBS for p in root.glob(g)})
    assert mods, "no core modules found"
    return mods


GRAPH = import_graph(ROOT)


def test_control_and_physics_core_never_import_can():
    core = _core_modules(ROOT)
    assert "bench.control.resclf" in core and "plant_emulator.models" in core and "plant_emulator.integrator" in core
    assert violations(GRAPH, core, ("can",)) == []


def test_plant_emulator_never_needs_the_bench_orchestration():
    plant = sorted(m for m in GRAPH if m.split(".")[0] == "plant_emulator")
    assert "plant_emulator.process" in plant and "plant_emulator.cli" in plant
    assert violations(GRAPH, plant, PLANT_FORBIDDEN) == []


def test_profiles_and_faults_import_no_loop():
    assert violations(GRAPH, ["bench.faults"], ("bench.profiles",)) == []
    assert "bench.faults.parse" in closure(GRAPH, "bench.profiles")  # the validator does read fault specs


def test_the_core_loads_without_can_at_run_time():
    """The same rule as the process sees it: importing the core leaves ``can`` unloaded."""
    code = ("import sys; " + "; ".join(f"import {m}" for m in _core_modules(ROOT))
            + "; bad = sorted(m for m in sys.modules if m == 'can' or m.startswith('can.')); print(bad)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip() == "[]"


# --- the checker itself: an added import is caught, however indirect ---------------------------------
def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        path = tmp_path / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return tmp_path


_CLEAN = {
    "bench/__init__.py": "",
    "bench/control/__init__.py": "",
    "bench/control/resclf.py": "import math\nfrom bench.errors import ConfigError\n",
    "bench/errors.py": "",
    "bench/transport.py": "import can\n",
    "bench/runner/__init__.py": "",
    "bench/runner/run.py": "from bench import transport\n",
    "plant_emulator/__init__.py": "",
    "plant_emulator/models.py": "from bench.errors import ConfigError\n",
    "plant_emulator/process.py": "from bench.transport import Bus\n",
}


@pytest.mark.parametrize("rel, line, forbidden", [
    ("bench/control/resclf.py", "import can\n", ("can",)),
    ("bench/control/resclf.py", "def f():\n    from bench import transport  # lazy, indirect\n", ("can",)),
    ("plant_emulator/models.py", "from bench.errors import ConfigError\nimport bench.errors as _e\n"
     "from bench.runner.run import x\n", ("bench.runner",)),
    ("plant_emulator/process.py", "from bench.transport import Bus\nfrom bench.runner import run\n", ("bench.runner",)),
])
def test_checker_catches_an_added_import(tmp_path, rel, line, forbidden):
    start = rel[:-3].replace("/", ".")
    clean = _tree(tmp_path / "clean", _CLEAN)
    assert violations(import_graph(clean), [start], forbidden) == []
    broken = _tree(tmp_path / "broken", {**_CLEAN, rel: _CLEAN[rel] + line})
    found = violations(import_graph(broken), [start], forbidden)
    assert found and all(c.startswith(forbidden[0]) and c.endswith(start) for c in found), found


def test_checker_ignores_type_checking_imports(tmp_path):
    text = "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import can\n"
    tree = _tree(tmp_path, {**_CLEAN, "bench/control/resclf.py": text})
    assert violations(import_graph(tree), ["bench.control.resclf"], ("can",)) == []
