"""Faults files: the JSON a bench hands a child process (``--faults FILE``)."""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from typing import Any

from bench.errors import ConfigError
from bench.faults.parse import check_faults, parse_faults
from bench.faults.spec import Fault, faults_to_list
from bench.validation import Ctx

__all__ = ["dump_faults_file", "load_faults_file"]

_MAX_BYTES = 1 << 20


def load_faults_file(path: str | os.PathLike[str], codec: Any = None) -> tuple[Fault, ...]:
    """Read and validate a faults file: ``{"faults": [...]}`` or a bare JSON list.

    Errors are ``ConfigError(source=path, field="faults[i].key")``.
    """
    src = os.fspath(path)
    try:
        with open(src, "rb") as fh:
            raw = fh.read(_MAX_BYTES + 1)
    except OSError as exc:
        raise ConfigError(f"cannot read faults file: {exc.strerror or exc}", source=src) from None
    if len(raw) > _MAX_BYTES:
        raise ConfigError(f"faults file larger than {_MAX_BYTES} bytes", source=src)
    try:
        data = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise ConfigError(f"not a JSON faults file: {exc}", source=src) from None
    ctx = Ctx(src)
    if isinstance(data, dict):
        o = ctx.obj("", data, ("faults",))
        data = o.raw("faults", None)
    return parse_faults(ctx, "faults", data, codec)


def dump_faults_file(faults: Iterable[Fault], path: str | os.PathLike[str], codec: Any = None) -> None:
    """Validate ``faults`` and write them as ``{"faults": [...]}`` (loads back equal)."""
    checked = check_faults(list(faults), codec)
    text = json.dumps({"faults": faults_to_list(checked)}, indent=1, allow_nan=False)
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(text + "\n")
