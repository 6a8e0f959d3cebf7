"""A profile back to a plain mapping: YAML-dumpable, every default filled in, loads back equal."""

from __future__ import annotations

from typing import Any

from bench.profiles.model import DEFAULT_REALTIME_BUDGET, LINK_ONLY_KEYS, Encoders, Profile, Rig, Timeouts
from bench.profiles.signals import signal_to_dict

__all__ = ["profile_to_dict"]


def profile_to_dict(p: Profile) -> dict[str, Any]:
    """Plain, YAML-dumpable mapping (defaults filled in) that loads back to an equal Profile."""
    rig = {k: getattr(p.rig, k) for k in Rig.__dataclass_fields__ if k != "encoders"}
    if p.rig.kind != "weighted_link":
        for k in LINK_ONLY_KEYS:
            del rig[k]
    rig["encoders"] = {k: getattr(p.rig.encoders, k) for k in Encoders.__dataclass_fields__}
    c = p.controller
    limits: dict[str, Any] = {}
    for lim in p.limits:
        limits.setdefault(lim.metric, []).append(f"{lim.op} {lim.value!r}")
    out = {
        "name": p.name,
        "description": p.description,
        "duration_s": p.duration_s,
        "rig": rig,
        "controller": {
            "eps_inv": c.eps_inv,
            "tau_max": c.tau_max,
            "feedforward": c.feedforward,
            "rate_hz": c.rate_hz,
            "rate_cutoff_hz": c.rate_cutoff_hz,
            "transport_delay_ticks": c.transport_delay_ticks,
            "Q": None if c.Q is None else [list(r) for r in c.Q],
            "model": {"J_kgm2": c.model.J_kgm2, "b_nms": c.model.b_nms, "k_nm_per_rad": c.model.k_nm_per_rad},
            "kind": c.kind,
            "pd": {"kp": c.pd.kp, "kd": c.pd.kd},
            "dob": {"cutoff_hz": c.dob.cutoff_hz},
        },
        "setpoint": {"rate_hz": p.setpoint.rate_hz, "signal": signal_to_dict(p.setpoint.signal)},
        "disturbances": [d.as_mapping() for d in p.disturbances],
        "timeouts": {k: getattr(p.timeouts, k) for k in Timeouts.__dataclass_fields__},
        "truth_decimation": p.truth_decimation,
        "telemetry_decimation": p.telemetry_decimation,
        "limits": {m: (v[0] if len(v) == 1 else v) for m, v in limits.items()},
    }
    if p.realtime_budget != DEFAULT_REALTIME_BUDGET:
        rt: dict[str, list[str]] = {}
        for lim in p.realtime_budget:
            rt.setdefault(lim.metric, []).append(f"{lim.op} {lim.value!r}")
        out["realtime"] = {m: (v[0] if len(v) == 1 else v) for m, v in rt.items()}
    if p.faults:  # only when present, so profiles without faults dump exactly as before
        out["faults"] = [f.as_mapping() for f in p.faults]
    if p.mutant_exemptions:
        out["mutant_exemptions"] = [e.as_mapping() for e in p.mutant_exemptions]
    return out
