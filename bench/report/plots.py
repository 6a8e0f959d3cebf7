"""Plots of a run in the style of the paper's Fig. 2 to 5 (matplotlib, no display needed)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from bench.report.series import RunSeries, join_series  # noqa: E402


def plot_run(series: RunSeries, path: str | Path, *, title: str = "") -> Path:
    """Write a 4-panel PNG: tau_d and tau_s; tracking error; tau_m with the binding-constraint
    intervals shaded; the CLF value V (log scale, from the driver's telemetry)."""
    fig, ax = plt.subplots(4, 1, figsize=(9, 9), sharex=True, constrained_layout=True)
    t = series.t_s
    ax[0].plot(t, series.tau_d_nm, "k--", lw=1, label=r"$\tau_d$")
    ax[0].plot(t, series.tau_s_nm, "C0", lw=1, label=r"$\tau_s$ (encoders)")
    if series.truth_t_s.size:
        ax[0].plot(series.truth_t_s, series.truth_tau_s_nm, "C3", lw=0.8, alpha=0.7, label=r"$\tau_s$ true")
        if np.any(series.truth_tau_ext_nm != 0):
            ax[0].plot(series.truth_t_s, series.truth_tau_ext_nm, "C2", lw=0.8, alpha=0.7, label="disturbance")
    ax[0].set_ylabel("torque [N m]")
    ax[0].legend(loc="best", fontsize=8)
    ax[1].plot(t, series.tau_s_nm - series.tau_d_nm, "C0", lw=0.8)
    for lim in (0.1, -0.1):
        ax[1].axhline(lim, color="0.6", lw=0.6, ls=":")
    for lim in (0.2, -0.2):
        ax[1].axhline(lim, color="0.4", lw=0.6, ls="--")
    ax[1].set_ylabel("error [N m]")
    ax[2].plot(t, series.tau_m_nm, "C1", lw=0.8, label=r"$\tau_m$")
    if series.active.any():
        ymin, ymax = np.nanmin(series.tau_m_nm), np.nanmax(series.tau_m_nm)
        ax[2].fill_between(t, ymin, ymax, where=series.active, color="C1", alpha=0.12, step="mid",
                           label="CLF constraint binding")
    ax[2].set_ylabel(r"$\tau_m$ [N m]")
    ax[2].legend(loc="best", fontsize=8)
    if series.telemetry_t_s.size:
        v = np.maximum(series.telemetry_v, 1e-12)
        ax[3].semilogy(series.telemetry_t_s, v, "C4", lw=0.8)
    ax[3].set_ylabel(r"$V_\varepsilon$")
    ax[3].set_xlabel("time [s]")
    if title:
        ax[0].set_title(title)
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


#: samples a plot keeps: a longer run's series is decimated for its PNG (20 s at 5 kHz plot whole)
PLOT_SAMPLES = 100_000


class PlotSeries:
    """The series a plot draws, from chunks (:meth:`add`): whole up to ``max_samples`` samples, then
    decimated by a stride that doubles as the run goes on (memory bounded by ``2 * max_samples``).
    A decimated series keeps, of every ``stride`` samples, the one with the largest |error| (a spike
    stays visible); truth and telemetry rows keep every ``stride``-th row."""

    def __init__(self, max_samples: int = PLOT_SAMPLES) -> None:
        self.max_samples = max(1, int(max_samples))
        self.stride = 1
        self.chunks: list[RunSeries] = []
        self.n = 0

    def add(self, chunk: RunSeries) -> None:
        """Take the next chunk of the run's series."""
        self.chunks.append(_decimate(chunk, self.stride) if self.stride > 1 else chunk)
        self.n += int(self.chunks[-1].t_s.size)
        if self.n > 2 * self.max_samples:
            joined = join_series(self.chunks)
            self.chunks, self.stride = [_decimate(joined, 2)], self.stride * 2
            self.n = int(self.chunks[0].t_s.size)

    def series(self) -> RunSeries:
        """What to plot (the whole series when it was never decimated)."""
        return join_series(self.chunks)


def _decimate(s: RunSeries, stride: int) -> RunSeries:
    n = s.t_s.size // stride * stride
    err = np.abs(np.nan_to_num(s.tau_s_nm[:n] - s.tau_d_nm[:n], nan=0.0)).reshape(-1, stride)
    pick = np.arange(0, n, stride) + np.argmax(err, axis=1)
    if n < s.t_s.size:
        pick = np.append(pick, n)  # the tail's first sample
    per_tick = ("t_s", "tau_d_nm", "tau_s_nm", "tau_m_nm", "active", "saturated")
    rows = ("truth_t_s", "truth_tau_s_nm", "truth_tau_d_nm", "truth_tau_ext_nm")
    tele = ("telemetry_t_s", "telemetry_tau_s_nm", "telemetry_v")
    out = {f: getattr(s, f)[pick] for f in per_tick}
    out.update({f: getattr(s, f)[::stride] for f in rows + tele})
    return replace(s, **out)
