"""Build hook: a wheel carries the DBC and the shipped profiles inside the package.

The top-level ``dbc/`` and ``profiles/`` stay the sources; ``build_py`` copies them to
``bench/_data/`` in the build, where :mod:`bench.resources` finds them with ``importlib.resources``.
Everything else about the package is in ``pyproject.toml``.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

ROOT = Path(__file__).resolve().parent
DATA = (("dbc", ("*.dbc",)), ("profiles", ("*.yaml", "*.json")))


class BuildPyWithData(build_py):
    """``build_py`` that also copies the shipped data files into ``bench/_data/``."""

    def run(self) -> None:
        super().run()
        for name, patterns in DATA:
            dst = Path(self.build_lib) / "bench" / "_data" / name
            dst.mkdir(parents=True, exist_ok=True)
            for pattern in patterns:
                for src in sorted((ROOT / name).glob(pattern)):
                    shutil.copy2(src, dst / src.name)


setup(cmdclass={"build_py": BuildPyWithData})
