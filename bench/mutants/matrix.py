"""``bench mutants``: every mutant (:mod:`bench.mutants.catalog`) on every shipped profile, offline.

For each profile, one vectorised batch (:func:`bench.sim.batch.run_batch`) runs the unmutated profile
and every mutant that applies to it (overrides per run, a setpoint-stream transform per run), and each
run is judged by the shipped profile's own limits. One row per (mutant, profile):

- ``mutant`` ``"none"``: the unmutated profile; it must PASS;
- a mutant: ``FAIL`` (caught: ``failed_limits`` says by what), ``PASS`` (not caught: a limit is too
  loose, or a metric is missing), or ``EXEMPT`` with a ``reason``: either the mutant is the identity on
  this profile (``applies``), or the profile's reviewed ``mutant_exemptions`` list names it. An exempted
  mutant is run all the same: ``observed`` is its verdict, and an exemption whose mutant is in fact
  caught is ``stale`` (remove it from the profile).

:func:`matrix_ok` is what ``bench mutants`` exits on: 0 when every unmutated profile passes, no
applicable mutant passes and no exemption is stale, else 1.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from bench.errors import ConfigError
from bench.mutants.catalog import MUTANT_NAMES, MUTANTS, Mutant
from bench.profiles import Profile, list_profiles, load_profile
from bench.sim.batch import run_batch

NONE = "none"


@dataclass(frozen=True)
class MutantRow:
    """The verdict on one mutant of one profile."""

    mutant: str
    profile: str
    verdict: str  # FAIL, PASS or EXEMPT
    failed_limits: tuple[str, ...] = ()
    reason: str | None = None
    observed: str | None = None  # EXEMPT rows that were run: FAIL or PASS
    stale: bool = False

    @property
    def ok(self) -> bool:
        """The row is what the matrix requires."""
        if self.mutant == NONE:
            return self.verdict == "PASS"
        return self.verdict != "PASS" and not self.stale

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready: mutant, profile, verdict, failed_limits (+ reason, observed, stale when EXEMPT)."""
        d: dict[str, Any] = {"mutant": self.mutant, "profile": self.profile, "verdict": self.verdict,
                             "failed_limits": list(self.failed_limits)}
        if self.verdict == "EXEMPT":
            d.update(reason=self.reason, observed=self.observed, stale=self.stale)
        return d


def select_mutants(names: Sequence[str] | None) -> tuple[Mutant, ...]:
    """The mutants called ``names`` (all when None or empty); ConfigError naming an unknown one."""
    if not names:
        return MUTANTS
    unknown = [n for n in names if n not in MUTANT_NAMES]
    if unknown:
        raise ConfigError(f"unknown mutant {unknown[0]!r}; known: {', '.join(MUTANT_NAMES)}", field="--only")
    return tuple(m for m in MUTANTS if m.name in names)


def profile_rows(base: Profile, mutants: Sequence[Mutant]) -> list[MutantRow]:
    """Run ``base`` unmutated and under each mutant (one batch) and judge every run by its limits."""
    exempt = {e.mutant: e.reason for e in base.mutant_exemptions}
    runs: list[tuple[Mutant | None, str | None]] = [(None, None)]
    rows_na: list[MutantRow] = []
    for m in mutants:
        na = m.applies(base)
        if na is not None:
            rows_na.append(MutantRow(m.name, base.name, "EXEMPT", reason=f"not applicable: {na}"))
        else:
            runs.append((m, exempt.get(m.name)))
    sets = [list(m.override_strings(base)) if m is not None else [] for m, _ in runs]
    streams = [m.stream if m is not None else None for m, _ in runs]
    res = run_batch(base, sets, setpoint_streams=streams)
    rows = []
    for i, (m, reason) in enumerate(runs):
        failed = tuple(str(r.limit) for r in res.reports[i].results if not r.passed)
        if res.diverged[i]:
            failed = ("diverged",) + failed
        verdict = "PASS" if res.passed[i] else "FAIL"
        if m is None:
            rows.append(MutantRow(NONE, base.name, verdict, failed))
        elif reason is not None:
            rows.append(MutantRow(m.name, base.name, "EXEMPT", failed, reason=reason, observed=verdict,
                                  stale=verdict == "FAIL"))
        else:
            rows.append(MutantRow(m.name, base.name, verdict, failed))
    return rows + rows_na


def run_matrix(profiles: Sequence[str] | None = None, *, only: Sequence[str] | None = None,
               overrides: Callable[[str], Sequence[str]] | Sequence[str] = (),
               progress: Callable[[str], None] | None = None) -> list[MutantRow]:
    """The mutant matrix over ``profiles`` (default: every shipped one) and mutants ``only`` (default: all).

    ``overrides``: ``--set`` strings applied to every profile (or a function of the profile name
    returning them), e.g. shorter runs for a quick matrix, or a loosened limit to see a mutant pass.
    """
    mutants = select_mutants(only)
    rows: list[MutantRow] = []
    for name in profiles or list_profiles():
        ov = overrides(name) if callable(overrides) else overrides
        base = load_profile(name, list(ov))
        if progress is not None:
            progress(f"mutants: {base.name} ({len(mutants)} mutants)")
        rows.extend(profile_rows(base, mutants))
    return rows


def matrix_ok(rows: Sequence[MutantRow]) -> bool:
    """Every unmutated profile passes, no applicable mutant passes, no exemption is stale."""
    return all(r.ok for r in rows)


def rows_json(rows: Sequence[MutantRow]) -> str:
    """The rows as a JSON list."""
    return json.dumps([r.as_dict() for r in rows], indent=2)


def format_table(rows: Sequence[MutantRow]) -> str:
    """A plain-text table, one line per row, then a verdict line."""
    lines = [f"{'profile':14s} {'mutant':28s} {'verdict':8s} caught by / reason"]
    for r in rows:
        if r.verdict == "EXEMPT":
            note = (f"[observed {r.observed}{', STALE exemption' if r.stale else ''}] " if r.observed else "") + (r.reason or "")
        else:
            note = ", ".join(r.failed_limits) or ("-" if r.mutant == NONE else "NOT CAUGHT")
        flag = "" if r.ok else "  <-- "
        lines.append(f"{r.profile:14s} {r.mutant:28s} {r.verdict:8s} {note}{flag}")
    bad = [r for r in rows if not r.ok]
    lines.append("OK: every mutant is caught, every profile passes" if not bad
                 else f"NOT OK: {len(bad)} row(s) marked <--")
    return "\n".join(lines)
