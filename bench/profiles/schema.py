"""The profile validator: ``build_profile(data, ctx, default_name)`` checks a plain mapping (already
YAML-parsed, overrides applied) and returns a fully resolved :class:`~bench.profiles.model.Profile`.

The object tree is :mod:`bench.profiles.model`, the list-like sections are :mod:`bench.profiles.sections`,
the driver's own ranges :mod:`bench.profiles.driver_ranges`; the inverse is
:func:`bench.profiles.dump.profile_to_dict`. Every error is a :class:`bench.errors.ConfigError` naming the
source, the dotted field path and the reason.
"""

from __future__ import annotations

import re
from typing import Any, Optional

from bench.control.baseline import CONTROLLER_KINDS, dob_cutoff_hz, pd_gains
from bench.profiles.driver_ranges import MAX_TIMEOUT_S, check_driver_ranges, counts_per_rev
from bench.profiles.model import (
    BIG,
    LINK_ONLY_KEYS,
    MAX_CONTROL_RATE_HZ,
    MAX_DURATION_S,
    RIG_KINDS,
    TAU_MAX_LIMIT_NM,
    Controller,
    ControllerModel,
    DobParams,
    Encoders,
    PdGains,
    Profile,
    Rig,
    Setpoint,
    Timeouts,
)
from bench.profiles.sections import parse_budget, parse_disturbance, parse_exemptions, parse_faults, parse_limits
from bench.profiles.signals import check_signal_range, parse_signal
from bench.validation import Ctx, Obj, join, type_name

__all__ = ["TOP_KEYS", "build_profile"]

TOP_KEYS = (
    "name",
    "description",
    "duration_s",
    "rig",
    "controller",
    "setpoint",
    "disturbances",
    "timeouts",
    "truth_decimation",
    "telemetry_decimation",
    "limits",
    "realtime",
    "faults",
    "mutant_exemptions",
)
_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$")


def _or_empty(v: Any) -> Any:
    return {} if v is None else v


def _parse_rig(ctx: Ctx, data: Any) -> Rig:
    d = Rig()
    o = ctx.obj("rig", data if data is not None else {}, tuple(Rig.__dataclass_fields__))
    kind = o.choice("kind", RIG_KINDS, d.kind)
    if kind == "locked":
        for k in LINK_ONLY_KEYS:
            if k in o.data:
                ctx.fail(o.at(k), f"only allowed when rig.kind is weighted_link (rig.kind is {kind})")
    eo = ctx.obj("rig.encoders", _or_empty(o.raw("encoders", None)), tuple(Encoders.__dataclass_fields__))
    enc = Encoders(
        counts_per_rev=counts_per_rev(ctx, eo),
        motor_noise_counts=eo.number("motor_noise_counts", 0.0, ge=0.0, le=BIG),
        joint_noise_counts=eo.number("joint_noise_counts", 0.0, ge=0.0, le=BIG),
        seed=eo.integer("seed", 0, ge=0, le=2**63 - 1),
    )
    return Rig(
        kind=kind,
        J_kgm2=o.number("J_kgm2", d.J_kgm2, gt=0.0, le=BIG),
        b_nms=o.number("b_nms", d.b_nms, gt=0.0, le=BIG),
        k_nm_per_rad=o.number("k_nm_per_rad", d.k_nm_per_rad, gt=0.0, le=BIG),
        link_mass_kg=o.number("link_mass_kg", d.link_mass_kg, ge=0.0, le=BIG),
        link_length_m=o.number("link_length_m", d.link_length_m, gt=0.0, le=BIG),
        link_inertia_kgm2=o.number("link_inertia_kgm2", d.link_inertia_kgm2, ge=0.0, le=BIG),
        joint_damping_nms=o.number("joint_damping_nms", d.joint_damping_nms, ge=0.0, le=BIG),
        joint_coulomb_nm=o.number("joint_coulomb_nm", d.joint_coulomb_nm, ge=0.0, le=BIG),
        gravity_mps2=o.number("gravity_mps2", d.gravity_mps2, ge=0.0, le=100.0),
        tau_limit_nm=o.number("tau_limit_nm", d.tau_limit_nm, gt=0.0, le=TAU_MAX_LIMIT_NM),
        substeps=o.integer("substeps", d.substeps, ge=1, le=64),
        initial_spring_torque_nm=o.number("initial_spring_torque_nm", 0.0, ge=-100.0, le=100.0),
        encoders=enc,
    )


def _parse_q(ctx: Ctx, path: str, v: Any) -> Optional[tuple[tuple[float, float], tuple[float, float]]]:
    if v is None:
        return None
    rows = ctx.sequence(path, v, min_len=2, max_len=2)
    m = []
    for i, r in enumerate(rows):
        rp = join(path, i)
        r = ctx.sequence(rp, r, min_len=2, max_len=2)
        m.append(tuple(ctx.number(join(rp, j), x, ge=-BIG, le=BIG) for j, x in enumerate(r)))
    (a, b), (c, d) = m
    if abs(b - c) > 1e-12 * max(1.0, abs(b), abs(c)):
        ctx.fail(path, f"must be symmetric, got Q[0][1]={b:g} != Q[1][0]={c:g}")
    if not (a > 0.0 and a * d - b * c > 0.0):
        ctx.fail(path, "must be positive definite (Q[0][0] > 0 and det(Q) > 0)")
    return (m[0], m[1])  # type: ignore[return-value]


def _parse_controller(ctx: Ctx, data: Any, rig: Rig) -> Controller:
    o = ctx.obj(
        "controller",
        data,
        ("kind", "eps_inv", "tau_max", "feedforward", "rate_hz", "rate_cutoff_hz", "transport_delay_ticks", "Q",
         "model", "pd", "dob"),
    )
    mo = ctx.obj("controller.model", _or_empty(o.raw("model", None)), tuple(ControllerModel.__dataclass_fields__))
    model = ControllerModel(
        J_kgm2=mo.number("J_kgm2", None, gt=0.0, le=BIG) or rig.J_kgm2,
        b_nms=mo.number("b_nms", None, gt=0.0, le=BIG) or rig.b_nms,
        k_nm_per_rad=mo.number("k_nm_per_rad", None, gt=0.0, le=BIG) or rig.k_nm_per_rad,
    )
    tau_max = o.number("tau_max", gt=0.0, le=TAU_MAX_LIMIT_NM, allow_inf=True)
    if min(tau_max, TAU_MAX_LIMIT_NM) > rig.tau_limit_nm + 1e-9:
        ctx.fail(o.at("tau_max"), f"{tau_max:g} N m is above rig.tau_limit_nm = {rig.tau_limit_nm:g} N m: the driver "
                 "could command more torque than the actuator has")
    ctrl = Controller(
        eps_inv=o.number("eps_inv", gt=0.0, le=BIG),
        tau_max=tau_max,
        feedforward=o.boolean("feedforward", False),
        rate_hz=o.number("rate_hz", 5000.0, gt=0.0, le=MAX_CONTROL_RATE_HZ),
        rate_cutoff_hz=o.number("rate_cutoff_hz", 1000.0, gt=0.0, le=BIG, allow_inf=True),
        transport_delay_ticks=o.integer("transport_delay_ticks", 0, ge=0, le=10),
        Q=_parse_q(ctx, o.at("Q"), o.raw("Q", None)),
        model=model,
        kind=o.choice("kind", CONTROLLER_KINDS, "res_clf_qp"),
        **_parse_baselines(ctx, o, model),
    )
    return ctrl


def _parse_baselines(ctx: Ctx, o: Obj, model: ControllerModel) -> dict[str, Any]:
    """``controller.pd`` (kp, kd) and ``controller.dob`` (cutoff_hz); a null is the tuning rule's value
    for the controller's model (:func:`bench.control.pd_gains`, :func:`bench.control.dob_cutoff_hz`)."""
    kp0, kd0 = pd_gains(model.J_kgm2, model.b_nms, model.k_nm_per_rad)
    po = ctx.obj("controller.pd", _or_empty(o.raw("pd", None)), tuple(PdGains.__dataclass_fields__))
    kp, kd = po.number("kp", None, ge=0.0, le=1e12), po.number("kd", None, ge=0.0, le=1e9)
    do = ctx.obj("controller.dob", _or_empty(o.raw("dob", None)), tuple(DobParams.__dataclass_fields__))
    fq = do.number("cutoff_hz", None, gt=0.0, le=BIG)
    return {"pd": PdGains(kp0 if kp is None else kp, kd0 if kd is None else kd),
            "dob": DobParams(dob_cutoff_hz() if fq is None else fq)}


def _parse_setpoint(ctx: Ctx, data: Any, ctrl: Controller) -> Setpoint:
    o = ctx.obj("setpoint", data, ("rate_hz", "signal"))
    rate = o.number("rate_hz", 1000.0, gt=0.0, le=MAX_CONTROL_RATE_HZ)
    ratio = ctrl.rate_hz / rate
    m = round(ratio)
    if m < 1 or abs(ratio - m) > 1e-9 * ratio:
        ctx.fail(
            o.at("rate_hz"),
            f"must divide controller.rate_hz exactly ({ctrl.rate_hz:g} Hz / {rate:g} Hz = {ratio:g} ticks)",
        )
    sig = parse_signal(ctx, o.raw("signal"), o.at("signal"))
    check_signal_range(ctx, sig, o.at("signal"))
    peak = sig.peak_abs()
    if peak > ctrl.tau_max + 1e-9:
        ctx.fail(o.at("signal"), f"peaks at {peak:g} N m, above controller.tau_max = {ctrl.tau_max:g} N m: the "
                 "driver refuses setpoints it cannot hold (|tau_d| > tau_max)")
    return Setpoint(rate_hz=rate, signal=sig)


def build_profile(data: Any, ctx: Ctx, default_name: str) -> Profile:
    """Validate ``data`` (a YAML-parsed mapping) into a resolved :class:`Profile`."""
    if not isinstance(data, dict):
        ctx.fail("", f"top level must be a mapping of profile fields, got {type_name(data)}")
    top = ctx.obj("", data, TOP_KEYS)
    name = top.string("name", default_name, nonempty=True)
    if not _NAME_RE.match(name):
        ctx.fail("name", f"must match {_NAME_RE.pattern}, got {name!r}")
    description = top.string("description", "")
    duration = top.number("duration_s", gt=0.0, le=MAX_DURATION_S)
    rig = _parse_rig(ctx, top.raw("rig", None))
    ctrl = _parse_controller(ctx, top.raw("controller"), rig)
    sp = _parse_setpoint(ctx, top.raw("setpoint"), ctrl)
    dist_raw = top.raw("disturbances", None)
    dist_raw = [] if dist_raw is None else ctx.sequence("disturbances", dist_raw, max_len=256)
    if dist_raw and rig.kind != "weighted_link":
        ctx.fail("disturbances", f"only allowed when rig.kind is weighted_link (rig.kind is {rig.kind})")
    dists = tuple(parse_disturbance(ctx, join("disturbances", i), d) for i, d in enumerate(dist_raw))

    to = ctx.obj("timeouts", _or_empty(top.raw("timeouts", None)), tuple(Timeouts.__dataclass_fields__))
    dt, sp_dt = 1.0 / ctrl.rate_hz, 1.0 / sp.rate_hz
    tmo = Timeouts(
        # defaults scale with the rates (values at 5 kHz / 1 kHz: 0.005, 0.0006, 0.001 s)
        # at most the driver's MAX_TIMEOUT_S: a longer watchdog keeps an old torque too long
        setpoint_s=to.number("setpoint_s", max(0.005, 2.0 / sp.rate_hz), gt=0.0, le=MAX_TIMEOUT_S),
        encoder_s=to.number("encoder_s", 3.0 / ctrl.rate_hz, gt=0.0, le=MAX_TIMEOUT_S),
        command_s=to.number("command_s", max(0.001, 2.0 / ctrl.rate_hz), gt=0.0, le=MAX_TIMEOUT_S),
    )
    for key, minimum, what in (
        ("setpoint_s", sp_dt, "one setpoint period"),
        ("encoder_s", dt, "one control period"),
        ("command_s", dt, "one control period"),
    ):
        if getattr(tmo, key) < minimum * (1 - 1e-9):
            ctx.fail(join("timeouts", key), f"must be at least {what} ({minimum:g} s), got {getattr(tmo, key):g}")

    profile = Profile(
        name=name,
        description=description,
        duration_s=duration,
        rig=rig,
        controller=ctrl,
        setpoint=sp,
        disturbances=dists,
        timeouts=tmo,
        truth_decimation=top.integer("truth_decimation", 5, ge=1, le=100000),
        telemetry_decimation=top.integer("telemetry_decimation", 5, ge=1, le=100000),
        limits=parse_limits(ctx, top.raw("limits", None)),
        realtime_budget=parse_budget(ctx, top.raw("realtime", None)),
        source=ctx.source,
        faults=parse_faults(ctx, top.raw("faults", None)),
        mutant_exemptions=parse_exemptions(ctx, top.raw("mutant_exemptions", None)),
    )
    check_driver_ranges(ctx, profile, _or_empty(top.raw("controller")).get("model"))
    return profile
