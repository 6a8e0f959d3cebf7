"""Sampling distributions of ``bench sweep --vary KEY=DIST``.

``DIST`` is one of

- ``uniform(a,b)``: uniform on [a, b) (a < b); on an integer field the integers a .. b inclusive;
- ``normal(mu,sigma)``: Gaussian (sigma > 0);
- ``pct(p)``: uniform within +-p % of the profile's value (0 < p < 100).

Integer fields (``controller.transport_delay_ticks``, seeds) are rounded half to even after a
normal or pct draw. Draws come from the generator the caller hands in (one per sample, see
:mod:`bench.study.design`), so they do not depend on how samples are split into chunks.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from bench.study.errors import StudyConfigError

__all__ = ["Dist", "parse_dist"]

_NUM = r"\s*([-+]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?)\s*"
_FORMS = {
    "uniform": re.compile(rf"^uniform\({_NUM},{_NUM}\)$"),
    "normal": re.compile(rf"^normal\({_NUM},{_NUM}\)$"),
    "pct": re.compile(rf"^pct\({_NUM}\)$"),
}
SYNTAX = "uniform(a,b), normal(mu,sigma) or pct(p)"


@dataclass(frozen=True)
class Dist:
    """One parsed distribution; ``params`` as written (pct: the percentage)."""

    kind: str
    params: tuple[float, ...]

    def draw(self, rng: np.random.Generator, nominal: float, integer: bool) -> float | int:
        """One value for a field whose profile value is ``nominal`` (``integer``: an int field)."""
        if self.kind == "uniform":
            a, b = self.params
            if integer:
                return int(rng.integers(int(a), int(b), endpoint=True))
            return float(rng.uniform(a, b))
        if self.kind == "normal":
            v = float(rng.normal(self.params[0], self.params[1]))
        else:
            p = self.params[0] / 100.0
            v = float(nominal) * (1.0 + float(rng.uniform(-p, p)))
        return int(round(v)) if integer else v

    def __str__(self) -> str:
        return f"{self.kind}({','.join(f'{x:g}' for x in self.params)})"


def parse_dist(text: str, *, key: str, integer: bool = False, option: str = "--vary") -> Dist:
    """Parse ``text`` (e.g. ``"pct(20)"``) for field ``key``.

    Raises:
        StudyConfigError: unknown form, bad numbers, ``a >= b``, ``sigma <= 0``, ``p`` outside
            (0, 100), or non-integer bounds of ``uniform`` on an integer field; ``field`` is the option.
    """
    s = text.strip()
    name = s.split("(", 1)[0].strip()
    rx = _FORMS.get(name)
    m = rx.match(s.replace(" ", "")) if rx is not None else None
    where = f"{key}={text}"
    if m is None:
        raise StudyConfigError(f"{where}: expected {SYNTAX}", field=option)
    vals = tuple(float(g) for g in m.groups())
    if not all(math.isfinite(v) for v in vals):
        raise StudyConfigError(f"{where}: parameters must be finite", field=option)
    if name == "uniform":
        a, b = vals
        if not a < b:
            raise StudyConfigError(f"{where}: uniform(a,b) needs a < b (got a={a:g}, b={b:g})", field=option)
        if integer and (a != int(a) or b != int(b)):
            raise StudyConfigError(f"{where}: {key} is an integer field: uniform bounds must be integers",
                                   field=option)
    elif name == "normal" and not vals[1] > 0.0:
        raise StudyConfigError(f"{where}: normal(mu,sigma) needs sigma > 0 (got {vals[1]:g})", field=option)
    elif name == "pct" and not 0.0 < vals[0] < 100.0:
        raise StudyConfigError(f"{where}: pct(p) needs 0 < p < 100 (got {vals[0]:g})", field=option)
    return Dist(name, vals)
