"""The one place the profile validator meets the driver's own parameter table.

Every value a profile sends to the driver as a ParamSet must be inside the driver's range for it
(:data:`bench.driver.params.PARAMS`, the one table), checked as the float32 it travels as, so a profile
that validates is never refused by the driver; the watchdog timeouts are bounded by the driver's
``MAX_TIMEOUT_S``.
"""

from __future__ import annotations

from typing import Any

from bench.driver.params import MAX_TIMEOUT_S, SENT, profile_value, range_problem
from bench.driver.params import PARAMS as DRIVER_PARAMS
from bench.profiles.model import Profile
from bench.validation import Ctx

__all__ = ["MAX_TIMEOUT_S", "check_driver_ranges", "counts_per_rev"]


def counts_per_rev(ctx: Ctx, eo: Any) -> int:
    """An encoder resolution the driver takes: a power of two in its COUNTS_PER_REV range."""
    p = DRIVER_PARAMS["COUNTS_PER_REV"]
    n = eo.integer("counts_per_rev", 262144, ge=int(p.lo), le=int(p.hi))
    if n & (n - 1):
        ctx.fail(eo.at("counts_per_rev"), f"must be a power of two (a real encoder's resolution: 2^10 .. 2^18), got {n}")
    return n


def check_driver_ranges(ctx: Ctx, profile: Profile, model_data: Any) -> None:
    """Every value the bench sends the driver (the one table, :mod:`bench.driver.params`, says where
    each comes from) must be in the driver's range as the float32 it travels as: a profile that
    validates is never refused by the driver. A model value left null is the rig's: then the rig's
    field is the one to blame."""
    given = model_data if isinstance(model_data, dict) else {}
    for name in SENT:
        problem = range_problem(name, profile_value(profile, name))
        if problem is not None:
            path = DRIVER_PARAMS[name].profile_path or name
            key = path.rsplit(".", 1)[-1]
            if path.startswith("controller.model.") and given.get(key) is None:
                path = f"rig.{key}"
            ctx.fail(path, problem)
