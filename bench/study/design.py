"""A Monte Carlo sweep design: which fields vary, how, and each sample's overrides.

Sample ``s`` of a design with seed ``S`` draws field ``j`` from
``numpy.random.default_rng(SeedSequence(S, spawn_key=(s, j)))``: a run's parameters depend only on
the seed, its index and the field, never on how the samples are split into chunks or over how many
workers (the Dask executor and the in-process batch therefore compute the same runs).

Model mismatch: when a rig field the controller models (``rig.J_kgm2``, ``rig.b_nms``,
``rig.k_nm_per_rad``) is varied, every sample pins the matching ``controller.model.*`` field to the
profile's NOMINAL value (resolved at load, after ``--set``): a null model in a profile means "the
rig's value", so without the pin a varied rig would hand the controller the true plant. So
``--vary rig.k_nm_per_rad=pct(20)`` changes the plant while the controller keeps its nominal model;
a ``controller.model.*`` field is varied only when it is named in ``--vary`` itself.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from bench.errors import ConfigError
from bench.profiles import Profile, profile_to_dict
from bench.profiles.loader import parse_override_path
from bench.study.dists import Dist, parse_dist
from bench.study.errors import StudyConfigError

__all__ = ["MODEL_FIELDS", "Design", "SweepDesign", "Vary", "make_design", "parse_vary"]

#: the controller's plant model: pinned to the nominal values unless varied explicitly
MODEL_FIELDS: tuple[str, ...] = ("controller.model.J_kgm2", "controller.model.b_nms",
                                 "controller.model.k_nm_per_rad")
#: the largest --samples: the reducer keeps one float per run and metric (~25 metrics: ~200 B per run
#: and controller, 200 MB at this bound)
MAX_SAMPLES = 1_000_000


class Design(Protocol):
    """What a study's chunks need of its runs: this, :class:`SweepDesign` and the grid's
    :class:`bench.study.grid.GridDesign` (both picklable: a chunk carries its design to a worker)."""

    @property
    def n_runs(self) -> int:
        """Runs per controller."""

    @property
    def option(self) -> str:
        """The CLI option a refused parameter is blamed on (``--vary``, ``--sweep``)."""

    @property
    def keep_rows(self) -> bool:
        """Whether each run's JSON row comes back (the grid's per-run table), not only its figures."""

    def overrides(self, s: int) -> Mapping[str, Any] | Sequence[str]:
        """Run ``s``'s overrides, as :func:`bench.sim.batch.run_batch` takes them."""


@dataclass(frozen=True)
class Vary:
    """One ``--vary KEY=DIST``: the override path, its distribution and the profile's value."""

    key: str
    dist: Dist
    nominal: float | int
    integer: bool


@dataclass(frozen=True)
class SweepDesign:
    """``samples`` runs; sample ``s`` gets :meth:`overrides` (``pins`` first, then the draws).

    ``pins``: the nominal ``controller.model.*`` values held while the matching rig field varies."""

    samples: int
    seed: int
    varies: tuple[Vary, ...]
    pins: tuple[tuple[str, float], ...]

    @property
    def n_runs(self) -> int:
        return self.samples

    @property
    def option(self) -> str:
        return "--vary"

    @property
    def keep_rows(self) -> bool:
        return False  # a Monte Carlo sweep is summarised: per run only its figures

    def overrides(self, s: int) -> dict[str, Any]:
        """The ``--set``-style overrides of sample ``s`` (a mapping path -> value, for ``run_batch``)."""
        if not 0 <= s < self.samples:
            raise IndexError(f"sample {s} out of range 0..{self.samples - 1}")
        out: dict[str, Any] = dict(self.pins)
        for j, v in enumerate(self.varies):
            rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(s, j)))
            out[v.key] = v.dist.draw(rng, v.nominal, v.integer)
        return out


def _lookup(data: Any, key: str, profile: Profile) -> Any:
    try:
        tokens = parse_override_path(key, key)
    except ConfigError as exc:
        raise StudyConfigError(f"{key}: {exc.reason}", field="--vary") from None
    node = data
    for tok in tokens:
        ok = (isinstance(tok, int) and isinstance(node, list) and tok < len(node)) or \
             (isinstance(tok, str) and isinstance(node, dict) and tok in node)
        if not ok:
            raise StudyConfigError(f"{key}: not a field of profile {profile.name} (e.g. rig.k_nm_per_rad, "
                                   "rig.encoders.seed, controller.transport_delay_ticks, disturbances[0].seed)",
                                   field="--vary")
        node = node[tok]
    return node


def parse_vary(text: str, profile: Profile) -> Vary:
    """``"rig.k_nm_per_rad=pct(20)"`` -> :class:`Vary` (the field must be a number of ``profile``)."""
    key, sep, dist = text.partition("=")
    key = key.strip()
    if not sep or not key or not dist.strip():
        raise StudyConfigError(f"{text!r}: expected KEY=DIST (e.g. rig.k_nm_per_rad=pct(20))", field="--vary")
    value = _lookup(profile_to_dict(profile), key, profile)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise StudyConfigError(f"{key}: not a numeric field (profile value {value!r})", field="--vary")
    integer = isinstance(value, int)
    return Vary(key, parse_dist(dist, key=key, integer=integer), value, integer)


def make_design(profile: Profile, varies: Sequence[str], *, samples: int, seed: int) -> SweepDesign:
    """Validate the options of ``bench sweep`` into a :class:`SweepDesign` on ``profile``.

    Raises:
        StudyConfigError: ``samples`` <= 0 or too many, a negative seed, an unknown or non-numeric
            key, a key given twice, or a bad distribution (the message names the option).
    """
    if isinstance(samples, bool) or not isinstance(samples, int) or not 1 <= samples <= MAX_SAMPLES:
        raise StudyConfigError(f"must be an integer 1 .. {MAX_SAMPLES}, got {samples!r}", field="--samples")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise StudyConfigError(f"must be an integer >= 0, got {seed!r}", field="--seed")
    parsed = tuple(parse_vary(v, profile) for v in varies)
    keys = [v.key for v in parsed]
    dup = sorted({k for k in keys if keys.count(k) > 1})
    if dup:
        raise StudyConfigError(f"{dup[0]} is varied twice", field="--vary")
    m = profile.controller.model
    # pin the model field of every varied rig field (a null model would follow the varied rig)
    pins = tuple((k, float(getattr(m, k.rsplit(".", 1)[1]))) for k in MODEL_FIELDS
                 if k not in keys and "rig." + k.rsplit(".", 1)[1] in keys)
    return SweepDesign(samples=samples, seed=seed, varies=parsed, pins=pins)
