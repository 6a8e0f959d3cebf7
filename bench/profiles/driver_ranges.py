"""The one place the profile validator meets the driver's own parameter table.

Every value a profile sends to the driver as a ParamSet must be inside the driver's range for it
(:data:`bench.driver.core.PARAMS`), checked as the float32 it travels as, so a profile that validates
is never refused by the driver; the watchdog timeouts are bounded by the driver's ``MAX_TIMEOUT_S``.
"""

from __future__ import annotations

import math
import struct
from typing import Any

from bench.driver.core import MAX_TIMEOUT_S
from bench.driver.core import PARAMS as DRIVER_PARAMS
from bench.profiles.model import Controller
from bench.validation import Ctx, Obj, join

__all__ = ["MAX_TIMEOUT_S", "check_driver_ranges", "counts_per_rev", "driver_range"]


def counts_per_rev(ctx: Ctx, eo: Any) -> int:
    """An encoder resolution the driver takes: a power of two in its COUNTS_PER_REV range."""
    _f, lo, hi, _kind = DRIVER_PARAMS["COUNTS_PER_REV"]
    n = eo.integer("counts_per_rev", 262144, ge=int(lo), le=int(hi))
    if n & (n - 1):
        ctx.fail(eo.at("counts_per_rev"), f"must be a power of two (a real encoder's resolution: 2^10 .. 2^18), got {n}")
    return n


def _f32(v: float) -> float:
    """``v`` as the float32 a ParamSet frame carries it."""
    return struct.unpack("<f", struct.pack("<f", v))[0] if math.isfinite(v) and abs(v) < 3.4e38 else v


def driver_range(ctx: Ctx, path: str, param: str, value: float) -> None:
    """A value the driver receives as ParamSet ``param`` must be in the driver's range (the one table of
    ranges is :data:`bench.driver.core.PARAMS`), as the float32 it travels as: a profile that validates
    is never refused by the driver."""
    _field, lo, hi, _kind = DRIVER_PARAMS[param]
    v = _f32(value)
    if not lo <= v <= hi:
        ctx.fail(path, f"{value:g} is outside the driver's range {lo:g} .. {hi:g} (parameter {param})")


def check_driver_ranges(ctx: Ctx, o: Obj, mo: Obj, c: Controller) -> None:
    """Every controller value the driver receives (``o``: the controller section, ``mo``: its model) in range."""
    driver_range(ctx, o.at("eps_inv"), "EPS_INV", c.eps_inv)
    if math.isfinite(c.tau_max):
        driver_range(ctx, o.at("tau_max"), "TAU_MAX", c.tau_max)
    if math.isfinite(c.rate_cutoff_hz):
        driver_range(ctx, o.at("rate_cutoff_hz"), "RATE_CUTOFF", c.rate_cutoff_hz)
    for key, param in (("J_kgm2", "MODEL_J"), ("b_nms", "MODEL_B"), ("k_nm_per_rad", "MODEL_K")):
        # a model value left null is the rig's: then the rig's field is the one to blame
        path = mo.at(key) if mo.data.get(key) is not None else f"rig.{key}"
        driver_range(ctx, path, param, getattr(c.model, key))
    if c.Q is not None:
        for (i, j), param in (((0, 0), "Q11"), ((0, 1), "Q12"), ((1, 1), "Q22")):
            driver_range(ctx, join(join(o.at("Q"), i), j), param, c.Q[i][j])
