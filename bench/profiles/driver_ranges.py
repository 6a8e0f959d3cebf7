"""The one place the profile validator meets the driver's parameter table (:mod:`bench.driver.params`).

Every value a profile sends to the driver as a ParamSet (the table says which, and from which profile
field) must be inside the driver's range for it, checked as the float32 it travels as, so a profile that
validates is never refused by the driver; the watchdog timeouts are bounded by the driver's
``MAX_TIMEOUT_S``.
"""

from __future__ import annotations

from typing import Any

from bench.driver.params import MAX_TIMEOUT_S, PARAMS, SENT, profile_value, range_problem
from bench.validation import Ctx

__all__ = ["MAX_TIMEOUT_S", "check_driver_ranges", "counts_per_rev"]


def counts_per_rev(ctx: Ctx, eo: Any) -> int:
    """An encoder resolution the driver takes: a power of two in its COUNTS_PER_REV range."""
    p = PARAMS["COUNTS_PER_REV"]
    n = eo.integer("counts_per_rev", 262144, ge=int(p.lo), le=int(p.hi))
    if n & (n - 1):
        ctx.fail(eo.at("counts_per_rev"), f"must be a power of two (a real encoder's resolution: 2^10 .. 2^18), got {n}")
    return n


def check_driver_ranges(ctx: Ctx, profile: Any, model_data: Any) -> None:
    """Every value the bench sends the driver for ``profile`` (:func:`bench.driver.params.profile_values`)
    in the driver's range as a float32; the error names the profile field the table gives for it. A model
    value left null (``model_data``: the file's ``controller.model``) is the rig's: then the rig's field is
    the one to blame."""
    given = model_data if isinstance(model_data, dict) else {}
    for name in SENT:
        problem = range_problem(name, profile_value(profile, name))
        if problem is not None:
            path = PARAMS[name].profile_path or name
            key = path.rsplit(".", 1)[-1]
            if path.startswith("controller.model.") and given.get(key) is None:
                path = f"rig.{key}"
            ctx.fail(path, problem)
