"""Figures of the studies (matplotlib, no display): overlaid runs per controller, sweep histograms."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from bench.profiles import Limit  # noqa: E402

__all__ = ["plot_compare", "plot_sweep"]


def plot_compare(rows: Sequence[Any], path: str | Path) -> Path:
    """One row of panels per profile: tau_d and tau_s of every controller; tau_s - tau_d of every one."""
    profiles = list(dict.fromkeys(r.profile for r in rows))
    fig, ax = plt.subplots(len(profiles), 2, figsize=(12, 3.0 * len(profiles)), squeeze=False,
                           constrained_layout=True)
    for i, prof in enumerate(profiles):
        first = True
        for j, r in enumerate(x for x in rows if x.profile == prof):
            s = r.series
            if s is None:
                continue
            if first:
                ax[i, 0].plot(s.t_s, s.tau_d_nm, "k--", lw=1, label=r"$\tau_d$")
                first = False
            ax[i, 0].plot(s.t_s, s.tau_s_nm, f"C{j}", lw=0.9, label=fr"$\tau_s$ {r.controller} ({r.verdict})")
            ax[i, 1].plot(s.t_s, s.tau_s_nm - s.tau_d_nm, f"C{j}", lw=0.8, label=r.controller)
        ax[i, 0].set_title(prof)
        ax[i, 0].set_ylabel("torque [N m]")
        ax[i, 1].set_ylabel(r"$\tau_s - \tau_d$ [N m]")
        ax[i, 0].legend(loc="best", fontsize=7)
        ax[i, 1].legend(loc="best", fontsize=7)
    for a in ax[-1]:
        a.set_xlabel("time [s]")
    out = Path(path)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def plot_sweep(values: dict[str, dict[str, np.ndarray]], metrics: Sequence[str], limits: Sequence[Limit],
               path: str | Path, *, title: str = "") -> Path:
    """Histograms of ``metrics`` (one panel each), every controller overlaid, the limits as lines.

    ``values``: controller -> metric -> per-run values (:attr:`bench.study.sweep.SweepReducer.values`)."""
    n = max(1, len(metrics))
    cols = min(3, n)
    rows = (n + cols - 1) // cols
    fig, ax = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.0 * rows), squeeze=False, constrained_layout=True)
    for k, name in enumerate(metrics):
        a = ax[k // cols, k % cols]
        data = {c: v[name][np.isfinite(v[name])] for c, v in values.items() if name in v}
        allv = np.concatenate(list(data.values())) if data else np.zeros(0)
        if allv.size:
            lo, hi = float(allv.min()), float(allv.max())
            bins = np.linspace(lo, hi if hi > lo else lo + 1e-9, 31)
            for j, (c, x) in enumerate(data.items()):
                a.hist(x, bins=bins, histtype="step", color=f"C{j}", lw=1.2, label=c)
        for lim in limits:
            if lim.metric == name:
                a.axvline(lim.value, color="r", ls="--", lw=0.8)
        a.set_title(name, fontsize=9)
        a.tick_params(labelsize=7)
        if k == 0:
            a.legend(fontsize=7)
    for k in range(n, rows * cols):
        ax[k // cols, k % cols].axis("off")
    if title:
        fig.suptitle(title, fontsize=10)
    out = Path(path)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
