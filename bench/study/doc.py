"""The results page ``docs/comparison.md``: every shipped profile x every controller, nominal and
under plant mismatch, generated (``python benchmarks/comparison_doc.py``), never written by hand.

Per profile: the nominal offline run of each controller (verdict and the judged metrics, overlaid
plot) and Monte Carlo sweeps (:mod:`bench.study.sweep`) under each scenario of :data:`SCENARIOS`
(the controller keeps the profile's nominal model), with pass rate and p50 / worst of every judged
metric, and histograms of the combined scenario.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from bench.profiles import list_profiles, load_profile
from bench.study.compare import compare
from bench.study.controllers import available_controllers, controller_profiles
from bench.study.design import make_design
from bench.study.plots import plot_compare, plot_sweep
from bench.study.sweep import CHUNK_RUNS, SweepReducer, run_study

__all__ = ["SCENARIOS", "write_comparison"]

#: (name, --vary specs); a spec whose field the profile lacks (link mass on a locked rig) is left out
SCENARIOS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("k +-20 %", ("rig.k_nm_per_rad=pct(20)",)),
    ("link mass +-30 %", ("rig.link_mass_kg=pct(30)",)),
    ("delay 0-2 ticks", ("controller.transport_delay_ticks=uniform(0,2)",)),
    ("all three", ("rig.k_nm_per_rad=pct(20)", "rig.link_mass_kg=pct(30)",
                   "controller.transport_delay_ticks=uniform(0,2)")),
)
#: metrics of the bench's own side of the link (the same for every controller): not compared
_BENCH_SIDE = ("setpoint_fidelity_max_nm", "setpoints_missing", "coverage")
#: shown although no profile limits it: the error against the plant's TRUE spring torque (the judged
#: errors use the encoders and the nominal stiffness, as the driver does, so they hide a k mismatch)
_EXTRA = ("rms_true_error_nm",)


def _applicable(profile: Any, specs: Sequence[str]) -> tuple[str, ...]:
    link = profile.rig.kind == "weighted_link"
    return tuple(s for s in specs if link or not s.startswith("rig.link_"))


def _fmt(v: float | None) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.4g}"


def _profile_section(name: str, controllers: Sequence[str], samples: int, seed: int, png_dir: Path,
                     rel: str, executor: Any, chunk: int) -> list[str]:
    p = load_profile(name)
    judged = [lim for lim in p.limits if lim.metric not in _BENCH_SIDE]
    cols = list(dict.fromkeys([lim.metric for lim in judged] + list(_EXTRA)))  # a band is one column
    extra = [m for m in _EXTRA if m not in {lim.metric for lim in judged}]
    rows = compare([p], controllers, mode="offline")
    plot_compare(rows, png_dir / f"{name}_nominal.png")
    out = [f"## {name}", "", (p.description or "").strip(), "",
           f"Nominal (offline): ![{name} nominal]({rel}/{name}_nominal.png)", "",
           "| controller | verdict | " + " | ".join(f"`{lim}`" for lim in judged)
           + "".join(f" | `{m}`" for m in extra) + " |",
           "|---|---|" + "---|" * (len(judged) + len(extra))]
    for r in rows:
        got = {s: v for s, v, _ok in r.limits}
        bad = {s for s, _v, ok in r.limits if not ok}
        cells = [_fmt(got.get(str(lim))) + (" **!**" if str(lim) in bad else "") for lim in judged]
        cells += [_fmt(r.metrics.get(m)) for m in extra]
        out.append(f"| {r.controller} | {r.verdict} | " + " | ".join(cells) + " |")
    out += ["", f"Under mismatch ({samples} samples per scenario, the same samples for every controller, "
            f"seed {seed}; each cell: p50 / worst):", "",
            "| scenario | controller | pass rate | " + " | ".join(f"`{m}`" for m in cols) + " |",
            "|---|---|---|" + "---|" * len(cols)]
    profs = controller_profiles(p, controllers)
    for scen, specs in SCENARIOS:
        vary = _applicable(p, specs)
        if not vary or (scen != "all three" and len(vary) < len(specs)):
            continue
        design = make_design(p, vary, samples=samples, seed=seed)
        red = SweepReducer(profs, samples)
        s = run_study(profs, design, executor=executor, chunk_runs=chunk, reducer=red)
        for c, cs in s.controllers.items():
            cells = []
            for metric in cols:
                m = cs.metrics.get(metric)
                cells.append("-" if m is None else f"{_fmt(m.p50)} / {_fmt(m.worst)}")
            out.append(f"| {scen} | {c} | {100 * cs.pass_rate:.0f} % | " + " | ".join(cells) + " |")
        if scen == "all three":
            plot_sweep(red.values, [lim.metric for lim in judged] or ["rms_error_nm"], p.limits,
                       png_dir / f"{name}_sweep.png", title=f"{name}: " + ", ".join(vary))
            out += ["", f"Histograms, all three at once: ![{name} sweep]({rel}/{name}_sweep.png)"]
    return out + [""]


def write_comparison(path: str | Path, *, samples: int = 40, seed: int = 1, profiles: Sequence[str] | None = None,
                     executor: Any = None, chunk: int = CHUNK_RUNS, command: str = "",
                     progress: Callable[[str], None] | None = None) -> Path:
    """Write the page to ``path`` and its PNGs to ``<path without .md>/`` (relative links)."""
    out = Path(path)
    png_dir = out.with_suffix("")
    png_dir.mkdir(parents=True, exist_ok=True)
    controllers = available_controllers()
    names = list(profiles or list_profiles())
    lines = ["# Controller comparison and robustness", "",
             f"Generated by `{command or 'python benchmarks/comparison_doc.py'}` - do not edit by hand.", "",
             f"Controllers: {', '.join(controllers)}. Profiles: every shipped one ({', '.join(names)}). "
             "Each profile is judged by its own limits. Nominal runs are the offline simulation (the "
             "vectorised batch, equal to the recorded offline run); the mismatch scenarios are "
             "`bench sweep` Monte Carlo sweeps in which the plant varies and the controller keeps the "
             "profile's nominal model (`controller.model` pinned). Scenarios: "
             + "; ".join(f"{n}: `{' '.join(s)}`" for n, s in SCENARIOS)
             + " (link mass only on the weighted-link profiles). `!` marks a failed limit. The judged "
             "errors are measured as the bench measures them (encoders x the nominal stiffness); "
             "`rms_true_error_nm` is the error of the plant's true spring torque, which a stiffness "
             "mismatch shows and the judged errors do not. `zero_effort_transient_fraction` (step) is the "
             "paper's Fig. 2 claim about the RES-CLF QP (zero effort while the CLF constraint is inactive): "
             "a PD loop commands effort at every tick by design.", ""]
    rel = os.path.relpath(png_dir, out.parent)
    for name in names:
        if progress is not None:
            progress(name)
        lines += _profile_section(name, controllers, samples, seed, png_dir, rel, executor, chunk)
    out.write_text("\n".join(lines))
    return out
