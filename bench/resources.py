"""Where the shipped data files are: the DBC and the profiles.

The repository's top-level ``dbc/`` and ``profiles/`` are the sources. A wheel carries copies inside
the package (``bench/_data/<name>/``, put there by the build: see ``setup.py``), found here with
``importlib.resources``; a checkout (editable install) uses the top-level directories themselves.
"""

from __future__ import annotations

import importlib.resources
from pathlib import Path

__all__ = ["shipped_dir"]


def shipped_dir(name: str) -> Path:
    """The shipped directory ``name`` (``"dbc"`` or ``"profiles"``): the installed package's copy if
    there is one, else the checkout's top-level directory (which may not exist: callers say so)."""
    packaged = importlib.resources.files("bench") / "_data" / name
    if packaged.is_dir():
        return Path(str(packaged))
    return Path(__file__).resolve().parents[1] / name
