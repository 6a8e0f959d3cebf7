"""Reproduce the paper's results (Ames & Holley, Fig. 2-5, Theorem 1, plus a feedforward comparison).

    reproduce(outdir, *, quick=False) -> dict     # JSON-able table; writes paper.json, PNGs, MCAPs
    main_table_text(result) -> str                # the table as text for the CLI

Every figure item runs through the real offline bench (profile -> ``bench.sim.offline.simulate`` ->
MCAP -> ``bench.report.judge.judge_recording``). Theorem 1 is a continuous-time study with exact
states (``bench.paper.theorem``): no CAN, no encoders.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from bench.paper import figures
from bench.paper.runs import fig2_analysis, run, step_settling_ordered, zero_effort_intervals
from bench.paper.theorem import TheoremConfig, sweep
from plant_emulator.models import WeightedLinkParams

__all__ = ["reproduce", "main_table_text", "FIG2_OVERRIDES", "FIG3_EPS_INV"]

#: Fig. 2: the paper's simulation: 1/eps = 1100, no saturation (tau_max = inf; the driver's bus
#: parameter caps it at 32 N m, never reached by this 1 N m step).
FIG2_OVERRIDES = ("controller.eps_inv=1100", "controller.tau_max=.inf", "setpoint.signal.amplitude_nm=1.0")
FIG3_EPS_INV = (1100.0, 900.0, 700.0)
#: Fig. 3 saturation: 20 N m (the step saturates for ~3 ms). The step profile's 30 N m makes the rise
#: saturation-limited at both 1100 and 900, whose 2 % settling times then tie (see profiles/step.yaml).
FIG3_TAU_MAX = 20.0
#: Parallel spring damping used for the clean Theorem 1 sweep (see theorem_note).
THEOREM_CLEAN_B = 0.01


def reproduce(outdir: Path, *, quick: bool = False) -> dict[str, Any]:
    """Run every item, write ``paper.json``, PNGs and the MCAP recordings into ``outdir``."""
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    res: dict[str, Any] = {"quick": quick, "figures": {}}

    # Fig. 2
    r2 = run("step", out, "fig2_step_1100", FIG2_OVERRIDES, quick)
    a2, terms = fig2_analysis(r2)
    t0 = float(r2.profile.setpoint.signal.t0_s)
    ivs = zero_effort_intervals(r2.series.t_s, r2.series.tau_m_nm, t0, r2.profile.controller.dt_s)
    a2["png"] = figures.fig2(r2, terms, ivs, out / "fig2_step.png")
    res["fig2"] = a2

    # Fig. 3
    r3 = [run("step", out, f"fig3_step_{int(e)}", (f"controller.eps_inv={e:g}", f"controller.tau_max={FIG3_TAU_MAX:g}"), quick) for e in FIG3_EPS_INV]
    rows3 = [r.summary() for r in r3]
    res["fig3"] = {"rows": rows3, "settling_strictly_ordered": step_settling_ordered(rows3),
                   "png": figures.fig3(r3, out / "fig3_steps.png")}

    # Fig. 4
    r4 = [run(n, out, f"fig4_{n}", (), quick) for n in ("sine", "chirp", "square")]
    res["fig4"] = {r.tag.removeprefix("fig4_"): r.summary() for r in r4}
    res["fig4"]["png"] = figures.tracking(r4, out / "fig4_tracking.png", "Fig. 4: locked output, 1/eps = 900")

    # Fig. 5
    r5 = [run(n, out, f"fig5_{n}", (), quick) for n in ("weighted_sine", "hold_push")]
    res["fig5"] = {r.tag.removeprefix("fig5_"): r.summary() for r in r5}
    res["fig5"]["png"] = figures.tracking(r5, out / "fig5_weighted.png",
                                          "Fig. 5: weighted link (10 lb at 1 ft) with pushes, 1/eps = 900")

    # Feedforward vs the paper's constant-tau_d controller on the chirp
    rc = r4[1]
    rf = run("chirp_ff", out, "ff_chirp_ff", (), quick)
    c, f = rc.summary(), rf.summary()
    res["feedforward"] = {
        "constant_tau_d": c, "feedforward": f,
        "rms_ratio": c["rms_error_nm"] / f["rms_error_nm"],
        "max_ratio": c["max_error_nm"] / f["max_error_nm"],
        "png": figures.tracking([rc, rf], out / "ff_chirp.png",
                                "Chirp: paper's constant-tau_d controller (top) vs tau_d feedforward (bottom)"),
    }

    # Theorem 1
    cfg = TheoremConfig(duration_s=1.0, dt_s=2e-5) if quick else TheoremConfig(duration_s=2.0, dt_s=1e-5)
    sweeps = {
        f"b={THEOREM_CLEAN_B:g}, relaxed start": sweep(cfg, WeightedLinkParams(b_nms=THEOREM_CLEAN_B)),
        "b=1 (bench rig), relaxed start": sweep(cfg),
    }
    if not quick:
        from dataclasses import replace

        cc = replace(cfg, consistent_start=True)
        sweeps[f"b={THEOREM_CLEAN_B:g}, consistent start"] = sweep(cc, WeightedLinkParams(b_nms=THEOREM_CLEAN_B))
        sweeps["b=1 (bench rig), consistent start"] = sweep(cc)
    main = sweeps[f"b={THEOREM_CLEAN_B:g}, relaxed start"]
    res["theorem1"] = {"slope": main["slope"], "main": f"b={THEOREM_CLEAN_B:g}, relaxed start",
                       "sweeps": sweeps, "note": theorem_note()}
    res["theorem1"]["png"] = figures.theorem(res["theorem1"], out / "theorem1_slope.png")

    (out / "paper.json").write_text(json.dumps(_clean(res), indent=2, sort_keys=False))
    return _clean(res)


def theorem_note() -> str:
    return (
        "Continuous-time study (exact states, RK4 with the controller in every stage; no CAN, no encoders). "
        "The main sweep uses b = 0.01 N m s/rad: Lemma 2 takes the quasi-steady state k q_delta = u_d to give "
        "the rigid model (39), but (37) also feeds the parallel damper torque b q_delta' = (b/k) u_d' to the "
        "joint, an eps-independent O(b/k) term (b/k = 3.3 ms on the bench rig, larger than eps at "
        "1/eps >= 300), so with b = 1 the difference stops shrinking like eps. A relaxed start "
        "(e(0) = -u_d(0)) excites Tikhonov's boundary layer: O(eps); a consistent start with the "
        "tau_d_dot feedforward leaves only O(eps^2)."
    )


def _clean(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if hasattr(v, "item") and not isinstance(v, (str, bytes)):
        return _clean(v.item())
    return v


def _f(v: Any, fmt: str = ".3f") -> str:
    return "n/a" if v is None else format(v, fmt)


def main_table_text(result: dict[str, Any]) -> str:
    """The reproduction table as plain text."""
    L: list[str] = []
    f2 = result["fig2"]
    z = f2["zero_effort_intervals"]
    zt = f2["zero_effort_intervals_transient"]
    L.append(f"Fig. 2  step {f2['step_nm']:g} N m, 1/eps={f2['eps_inv']:g}, no saturation: "
             f"settling {_f(f2['settling_time_s'] * 1e3 if f2['settling_time_s'] else None, '.1f')} ms, "
             f"converged={f2['converged']}")
    L.append(f"        peak |tau_m| {f2['peak_abs_tau_m_nm']:.2f} N m, saturated ticks {f2['saturated_ticks']}; "
             f"zero-effort intervals in the transient: {zt['count']}, total {zt['total_s'] * 1e3:.1f} ms, "
             f"longest {zt['longest_s'] * 1e3:.1f} ms")
    L.append(f"        all zero-effort intervals after step: {z['count']} ({z['count_ge_1ms']} >= 1 ms), "
             f"total {z['total_s'] * 1e3:.1f} ms, longest {z['longest_s'] * 1e3:.1f} ms; "
             f"{f2['zero_ticks_with_active_flag_0']}/{f2['zero_effort_ticks']} zero ticks Active=0, "
             f"{f2['zero_ticks_with_psi0_le_0_offline']}/{f2['zero_effort_ticks']} psi0<=0 (offline QP); "
             f"{f2['inactive_ticks_with_tau_m_0']}/{f2['inactive_ticks_offline']} psi0<=0 ticks have tau_m=0")
    f3 = result["fig3"]
    L.append("Fig. 3  steps with tau_max={:g} N m: ".format(f3["rows"][0]["tau_max"]) + ", ".join(
        f"1/eps={r['eps_inv']:g}: settle {_f(r['settling_time_s'] * 1e3 if r['settling_time_s'] else None, '.1f')} ms "
        f"(overshoot {_f(r['overshoot_pct'], '.1f')} %, sat {100 * r['saturated_fraction']:.1f} %)"
        for r in f3["rows"]) + f"; strictly ordered={f3['settling_strictly_ordered']}")
    for key in ("sine", "chirp", "square"):
        r = result["fig4"][key]
        bw = f", bandwidth >= {r['bandwidth_hz']:g} Hz (min gain {r['gain_min_db']:.2f} dB)" if "bandwidth_hz" in r else ""
        L.append(f"Fig. 4  {key:6s} 1/eps={r['eps_inv']:g}: rms {r['rms_error_nm']:.3f}, max {r['max_error_nm']:.3f} N m"
                 f"{bw}; limits {'PASS' if r['passed'] else 'FAIL'}")
    for key in ("weighted_sine", "hold_push"):
        r = result["fig5"][key]
        L.append(f"Fig. 5  {key:13s}: max {r['max_error_nm']:.3f} N m (< 0.2: {r['max_error_nm'] < 0.2}), "
                 f"|e| < 0.1 N m {100 * r['fraction_below_0p1_nm']:.1f} % of ticks; limits {'PASS' if r['passed'] else 'FAIL'}")
    ff = result["feedforward"]
    c, f = ff["constant_tau_d"], ff["feedforward"]
    L.append(f"FF      chirp constant tau_d: rms {c['rms_error_nm']:.3f}, max {c['max_error_nm']:.3f} N m, "
             f"min gain {c['gain_min_db']:.2f} dB; feedforward: rms {f['rms_error_nm']:.3f}, max {f['max_error_nm']:.3f} N m, "
             f"min gain {f['gain_min_db']:.2f} dB -> {ff['rms_ratio']:.1f}x rms, {ff['max_ratio']:.1f}x max")
    th = result["theorem1"]
    for name, sw in th["sweeps"].items():
        vals = ", ".join(f"{r['eps_inv']:g}: {r['max_abs_y_diff_rad']:.2e}" for r in sw["rows"])
        L.append(f"Thm 1   {name}: max|y_full-y_rigid| by 1/eps [{vals}] rad, log-log slope {sw['slope']:.2f}")
    L.append(f"Thm 1   slope (main, {th['main']}): {th['slope']:.2f} (O(eps) expected ~1)")
    return "\n".join(L)
