"""PNG figures in the style of the paper's Fig. 2-5 (matplotlib Agg)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _save(fig, path: Path) -> str:
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path.name


def fig2(run, terms, ivs, path: Path) -> str:
    s = run.series
    t0 = float(run.profile.setpoint.signal.t0_s)
    win = (s.t_s >= t0 - 0.003) & (s.t_s <= t0 + 0.04)
    t = (s.t_s[win] - t0) * 1e3
    fig, ax = plt.subplots(4, 1, figsize=(8, 9), sharex=True, constrained_layout=True)
    ax[0].plot(t, s.tau_d_nm[win], "k--", lw=1, label=r"$\tau_d$")
    ax[0].plot(t, s.tau_s_nm[win], "C0", lw=1.2, label=r"$\tau_s$")
    ax[0].set_ylabel("torque [N m]")
    ax[0].legend(fontsize=8)
    ax[1].plot(t, s.tau_m_nm[win], "C1", lw=1, drawstyle="steps-post", label=r"$\tau_m$")
    for st, d in ivs:
        if st - t0 <= 0.04:
            ax[1].axvspan((st - t0) * 1e3, (st - t0 + d) * 1e3, color="C2", alpha=0.2, lw=0)
    ax[1].set_ylabel(r"$\tau_m$ [N m]" + "\n(green: zero effort)")
    ax[2].semilogy(t, np.maximum(terms["V"][win], 1e-9), "C4", lw=1)
    ax[2].set_ylabel(r"$V_\varepsilon$")
    con = terms["psi0"] + terms["psi1"] * s.tau_m_nm
    ax[3].plot(t, terms["psi0"][win], "C3", lw=0.8, label=r"$\bar\psi_0$ (no effort)")
    ax[3].plot(t, con[win], "C0", lw=0.8, label=r"$\bar\psi_0+\bar\psi_1\tau_m$")
    ax[3].axhline(0, color="k", lw=0.5)
    ax[3].set_yscale("symlog", linthresh=1e3)
    ax[3].set_ylabel("CLF constraint (<= 0)")
    ax[3].legend(fontsize=8)
    ax[3].set_xlabel("time after step [ms]")
    ax[0].set_title(f"Fig. 2: step, 1/eps = {run.profile.controller.eps_inv:g}, no saturation (offline bench)")
    return _save(fig, path)


def fig3(runs, path: Path) -> str:
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True, constrained_layout=True)
    for i, r in enumerate(runs):
        s = r.series
        t0 = float(r.profile.setpoint.signal.t0_s)
        w = (s.t_s >= t0 - 0.003) & (s.t_s <= t0 + 0.05)
        lab = f"1/eps = {r.profile.controller.eps_inv:g}"
        ax[0].plot((s.t_s[w] - t0) * 1e3, s.tau_s_nm[w], f"C{i}", lw=1.2, label=lab)
        ax[1].plot((s.t_s[w] - t0) * 1e3, s.tau_m_nm[w], f"C{i}", lw=0.9, drawstyle="steps-post", label=lab)
    ax[0].plot((s.t_s[w] - t0) * 1e3, s.tau_d_nm[w], "k--", lw=1, label=r"$\tau_d$")
    ax[0].set_ylabel(r"$\tau_s$ [N m]")
    ax[0].legend(fontsize=8)
    ax[1].set_ylabel(r"$\tau_m$ [N m]")
    ax[1].set_xlabel("time after step [ms]")
    ax[0].set_title(f"Fig. 3: steps with saturation |tau_m| <= {runs[0].profile.controller.tau_max:g} N m")
    return _save(fig, path)


def tracking(runs, path: Path, title: str, bands=(0.1, 0.2)) -> str:
    fig, ax = plt.subplots(len(runs), 2, figsize=(12, 2.8 * len(runs)), constrained_layout=True, squeeze=False)
    for i, r in enumerate(runs):
        s = r.series
        ax[i, 0].plot(s.t_s, s.tau_d_nm, "k--", lw=0.8, label=r"$\tau_d$")
        ax[i, 0].plot(s.t_s, s.tau_s_nm, "C0", lw=0.8, label=r"$\tau_s$")
        if s.truth_t_s.size and np.any(s.truth_tau_ext_nm != 0):
            ax[i, 0].plot(s.truth_t_s, s.truth_tau_ext_nm, "C2", lw=0.8, label="push")
        ax[i, 0].set_ylabel(f"{r.tag}\n[N m]")
        ax[i, 0].legend(fontsize=7, loc="upper right")
        ax[i, 1].plot(s.t_s, s.tau_s_nm - s.tau_d_nm, "C3", lw=0.6)
        for b in bands:
            ax[i, 1].axhline(b, color="0.5", lw=0.5, ls=":")
            ax[i, 1].axhline(-b, color="0.5", lw=0.5, ls=":")
        m = r.report.metrics
        ax[i, 1].set_title(f"rms {m['rms_error_nm']:.3f}, max {m['max_error_nm']:.3f} N m", fontsize=9)
        ax[i, 1].set_ylabel("error [N m]")
    ax[-1, 0].set_xlabel("time [s]")
    ax[-1, 1].set_xlabel("time [s]")
    fig.suptitle(title)
    return _save(fig, path)


def theorem(res: dict, path: Path) -> str:
    fig, ax = plt.subplots(figsize=(6, 4.5), constrained_layout=True)
    for i, (name, sw) in enumerate(res["sweeps"].items()):
        eps = 1.0 / np.array([r["eps_inv"] for r in sw["rows"]])
        d = np.array([r["max_abs_y_diff_rad"] for r in sw["rows"]])
        ax.loglog(eps, d, "o-", color=f"C{i}", label=f"{name}: slope {sw['slope']:.2f}")
    e = np.array([1 / 1600, 1 / 100])
    ax.loglog(e, 0.5 * e, "k:", lw=0.8, label="O(eps)")
    ax.loglog(e, 20 * e**2, "k--", lw=0.8, label="O(eps^2)")
    ax.set_xlabel("eps [s]")
    ax.set_ylabel("max |y_full - y_rigid| [rad]")
    ax.legend(fontsize=7)
    ax.set_title("Theorem 1: full-order SEA vs rigid model")
    return _save(fig, path)
