"""Profile object tree (frozen, slotted dataclasses) and its validator/dumper.

``build_profile(data, ctx, default_name)`` validates a plain mapping (already YAML-parsed, overrides
applied) and returns a fully resolved :class:`Profile`; ``profile_to_dict`` is its inverse.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any, Optional, Union

from bench.control.baseline import CONTROLLER_KINDS, dob_cutoff_hz, pd_gains
from bench.driver.params import MAX_TIMEOUT_S, SENT, profile_value, range_problem
from bench.driver.params import PARAMS as DRIVER_PARAMS
from bench.profiles._fields import Ctx, Obj, join
from plant_emulator.models import WeightedLinkParams
from bench.profiles.signals import Signal, check_signal_range, parse_signal, signal_to_dict

# Upper bound of controller.tau_max: the MotorCommand / TorqueSetpoint frames' range [N m].
TAU_MAX_LIMIT_NM = 32.0
MAX_DURATION_S = 600.0
MAX_CONTROL_RATE_HZ = 20000.0
_BIG = 1.0e6

METRICS: tuple[str, ...] = (
    "rms_error_nm",
    "max_error_nm",
    "p95_error_nm",
    "rms_true_error_nm",
    "max_true_error_nm",
    "settling_time_s",
    "overshoot_pct",
    "zero_effort_fraction",
    "saturated_fraction",
    "bandwidth_hz",
    "fraction_below_0p1_nm",
    "late_cycle_pct",
    "latency_p99_us",
    "rejected_frames",
    "setpoint_fidelity_max_nm",
    "setpoints_missing",
    "setpoints_missing_fraction",
    "gain_max_db",
    "gain_min_db",
    "phase_lag_top_deg",
    "zero_effort_transient_fraction",
    "tau_m_chatter_rms_nm",
    "bad_frames",
    "stale_commands",
    "deadline_miss_pct",
)
#: what a realtime or attached run's ``realtime:`` budget may bound (its real-time contract)
BUDGET_METRICS: tuple[str, ...] = ("deadline_miss_pct", "host_stalls", "host_stall_s", "host_stall_pct",
                                   "longest_host_stall_s")
LIMIT_OPS: tuple[str, ...] = ("<=", "<", ">=", ">", "==")
RIG_KINDS: tuple[str, ...] = ("locked", "weighted_link")
PUSH_SHAPES: tuple[str, ...] = ("half_sine", "trapezoid")


# ------------------------------------------------------------------------------------------------
# dataclasses
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Encoders:
    counts_per_rev: int = 262144
    motor_noise_counts: float = 0.0
    joint_noise_counts: float = 0.0
    seed: int = 0


#: the rig's physical defaults live in one place: the plant's model parameters
_PHYS = WeightedLinkParams()


@dataclass(frozen=True, slots=True)
class Rig:
    kind: str = "locked"
    J_kgm2: float = _PHYS.J_kgm2
    b_nms: float = _PHYS.b_nms
    k_nm_per_rad: float = _PHYS.k_nm_per_rad
    link_mass_kg: float = _PHYS.link_mass_kg
    link_length_m: float = _PHYS.link_length_m
    link_inertia_kgm2: float = _PHYS.link_inertia_kgm2
    joint_damping_nms: float = _PHYS.joint_damping_nms
    joint_coulomb_nm: float = _PHYS.joint_coulomb_nm
    gravity_mps2: float = _PHYS.gravity_mps2
    substeps: int = 4
    initial_spring_torque_nm: float = 0.0
    #: the actuator's own physical torque limit [N m] (the emulator clamps and counts commands beyond it)
    tau_limit_nm: float = 32.0
    encoders: Encoders = field(default_factory=Encoders)


#: Rig keys that only mean something for ``kind: weighted_link`` (rejected on a locked rig).
LINK_ONLY_KEYS: tuple[str, ...] = (
    "link_mass_kg",
    "link_length_m",
    "link_inertia_kgm2",
    "joint_damping_nms",
    "joint_coulomb_nm",
    "gravity_mps2",
)


@dataclass(frozen=True, slots=True)
class ControllerModel:
    """The controller's plant model (resolved: a null in the file means "the rig's value")."""

    J_kgm2: float
    b_nms: float
    k_nm_per_rad: float


@dataclass(frozen=True, slots=True)
class PdGains:
    """PD gains of the baseline controllers (``pd``, ``pd_dob``): on the torque error (N m per N m) and
    on its rate (s). A null in the file is the tuning rule's value for the controller's model."""

    kp: float
    kd: float


@dataclass(frozen=True, slots=True)
class DobParams:
    """The ``pd_dob`` disturbance observer's Q-filter cutoff (Hz); null: the tuning rule's value."""

    cutoff_hz: float


_NOMINAL_PD = pd_gains(_PHYS.J_kgm2, _PHYS.b_nms, _PHYS.k_nm_per_rad)


@dataclass(frozen=True, slots=True)
class Controller:
    eps_inv: float
    tau_max: float
    feedforward: bool
    rate_hz: float
    rate_cutoff_hz: float
    transport_delay_ticks: int
    Q: Optional[tuple[tuple[float, float], tuple[float, float]]]
    model: ControllerModel
    #: ``res_clf_qp`` (the paper's controller), ``pd`` or ``pd_dob`` (:mod:`bench.control.baseline`)
    kind: str = "res_clf_qp"
    pd: PdGains = PdGains(*_NOMINAL_PD)
    dob: DobParams = DobParams(dob_cutoff_hz())

    @property
    def eps(self) -> float:
        return 1.0 / self.eps_inv

    @property
    def dt_s(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True, slots=True)
class Setpoint:
    rate_hz: float
    signal: Signal


@dataclass(frozen=True, slots=True)
class Push:
    t_s: float
    peak_nm: float
    duration_s: float
    shape: str = "half_sine"
    ramp_s: Optional[float] = None  # trapezoid only; default duration_s / 4
    type: str = "push"

    def as_mapping(self) -> dict[str, Any]:
        d = {"type": "push", "t_s": self.t_s, "peak_nm": self.peak_nm, "duration_s": self.duration_s, "shape": self.shape}
        if self.shape == "trapezoid":
            d["ramp_s"] = self.ramp_s
        return d


@dataclass(frozen=True, slots=True)
class RandomPushes:
    seed: int
    rate_hz: float
    peak_nm: tuple[float, float]
    duration_s: tuple[float, float]
    shape: str = "half_sine"
    t_start_s: float = 0.0
    t_end_s: Optional[float] = None  # null: until the end of the run
    type: str = "random_pushes"

    def as_mapping(self) -> dict[str, Any]:
        return {
            "type": "random_pushes",
            "seed": self.seed,
            "rate_hz": self.rate_hz,
            "peak_nm": list(self.peak_nm),
            "duration_s": list(self.duration_s),
            "shape": self.shape,
            "t_start_s": self.t_start_s,
            "t_end_s": self.t_end_s,
        }


@dataclass(frozen=True, slots=True)
class Wobble:
    amplitude_nm: float
    freq_hz: float
    t_start_s: float = 0.0
    t_end_s: Optional[float] = None
    phase_rad: float = 0.0
    type: str = "wobble"

    def as_mapping(self) -> dict[str, Any]:
        return {
            "type": "wobble",
            "amplitude_nm": self.amplitude_nm,
            "freq_hz": self.freq_hz,
            "t_start_s": self.t_start_s,
            "t_end_s": self.t_end_s,
            "phase_rad": self.phase_rad,
        }


@dataclass(frozen=True, slots=True)
class Grab:
    t_start_s: float
    t_end_s: float
    stiffness_nm_per_rad: float
    damping_nms: float
    hand_amplitude_rad: float
    hand_freq_hz: float
    hand_offset_rad: float = 0.0
    type: str = "grab"

    def as_mapping(self) -> dict[str, Any]:
        return {
            "type": "grab",
            "t_start_s": self.t_start_s,
            "t_end_s": self.t_end_s,
            "stiffness_nm_per_rad": self.stiffness_nm_per_rad,
            "damping_nms": self.damping_nms,
            "hand_amplitude_rad": self.hand_amplitude_rad,
            "hand_freq_hz": self.hand_freq_hz,
            "hand_offset_rad": self.hand_offset_rad,
        }


Disturbance = Union[Push, RandomPushes, Wobble, Grab]


@dataclass(frozen=True, slots=True)
class Timeouts:
    setpoint_s: float = 0.005
    encoder_s: float = 0.0006
    command_s: float = 0.001


@dataclass(frozen=True, slots=True)
class Limit:
    """A pass/fail bound on one metric: ``metric <op> value``. NaN (or a missing value) fails."""

    metric: str
    op: str
    value: float

    def check(self, x: Any) -> bool:
        try:
            x = float(x)
        except (TypeError, ValueError):
            return False
        if math.isnan(x):
            return False
        op = self.op
        if op == "<=":
            return x <= self.value
        if op == "<":
            return x < self.value
        if op == ">=":
            return x >= self.value
        if op == ">":
            return x > self.value
        return x == self.value

    def __str__(self) -> str:
        return f"{self.metric} {self.op} {self.value:g}"


#: The default real-time contract (see README, "Timing"): at most 5 % of the judged ticks may miss
#: their deadline (a command applied a tick late is what the limits are shown to absorb: they hold
#: with up to 2 ticks of transport delay), no loop of the rig may stall for more than 2 ms at once
#: (10 control periods, five times that delay: the plant holds a stale command or the setpoints jump
#: by that much), and no process may lose more than 1 % of the judged window to stalls.
DEFAULT_REALTIME_BUDGET: tuple[Limit, ...] = (
    Limit("deadline_miss_pct", "<=", 5.0),
    Limit("longest_host_stall_s", "<=", 0.002),
    Limit("host_stall_pct", "<=", 1.0),
)


@dataclass(frozen=True, slots=True)
class MutantExemption:
    """A reviewed statement that this profile cannot catch ``mutant`` (:mod:`bench.mutants`), and why."""

    mutant: str
    reason: str

    def as_mapping(self) -> dict[str, str]:
        return {"mutant": self.mutant, "reason": self.reason}


@dataclass(frozen=True, slots=True)
class Profile:
    name: str
    description: str
    duration_s: float
    rig: Rig
    controller: Controller
    setpoint: Setpoint
    disturbances: tuple[Disturbance, ...]
    timeouts: Timeouts
    truth_decimation: int
    telemetry_decimation: int
    limits: tuple[Limit, ...]
    source: str = field(default="<string>", compare=False)
    #: fault injection (``bench.faults`` dataclasses), validated against the DBC; () when absent
    faults: tuple[Any, ...] = ()
    #: the real-time contract of a realtime or attached run (profile section ``realtime:``): a run
    #: that breaks it in the judged window is INVALID, not PASS or FAIL (``DEFAULT_REALTIME_BUDGET``)
    realtime_budget: tuple[Limit, ...] = DEFAULT_REALTIME_BUDGET
    #: mutants this profile is not expected to catch (``bench mutants`` reports them EXEMPT)
    mutant_exemptions: tuple[MutantExemption, ...] = ()

    @property
    def setpoint_decimation(self) -> int:
        """Control ticks per setpoint (controller.rate_hz / setpoint.rate_hz, exact)."""
        return int(round(self.controller.rate_hz / self.setpoint.rate_hz))

    @property
    def n_ticks(self) -> int:
        """Control ticks in the run (duration_s * rate_hz, rounded)."""
        return int(round(self.duration_s * self.controller.rate_hz))


# ------------------------------------------------------------------------------------------------
# validation
# ------------------------------------------------------------------------------------------------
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


def _counts_per_rev(ctx: Ctx, eo: Any) -> int:
    """An encoder resolution the driver takes: a power of two in its COUNTS_PER_REV range."""
    p = DRIVER_PARAMS["COUNTS_PER_REV"]
    n = eo.integer("counts_per_rev", 262144, ge=int(p.lo), le=int(p.hi))
    if n & (n - 1):
        ctx.fail(eo.at("counts_per_rev"), f"must be a power of two (a real encoder's resolution: 2^10 .. 2^18), got {n}")
    return n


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
        counts_per_rev=_counts_per_rev(ctx, eo),
        motor_noise_counts=eo.number("motor_noise_counts", 0.0, ge=0.0, le=_BIG),
        joint_noise_counts=eo.number("joint_noise_counts", 0.0, ge=0.0, le=_BIG),
        seed=eo.integer("seed", 0, ge=0, le=2**63 - 1),
    )
    return Rig(
        kind=kind,
        J_kgm2=o.number("J_kgm2", d.J_kgm2, gt=0.0, le=_BIG),
        b_nms=o.number("b_nms", d.b_nms, gt=0.0, le=_BIG),
        k_nm_per_rad=o.number("k_nm_per_rad", d.k_nm_per_rad, gt=0.0, le=_BIG),
        link_mass_kg=o.number("link_mass_kg", d.link_mass_kg, ge=0.0, le=_BIG),
        link_length_m=o.number("link_length_m", d.link_length_m, gt=0.0, le=_BIG),
        link_inertia_kgm2=o.number("link_inertia_kgm2", d.link_inertia_kgm2, ge=0.0, le=_BIG),
        joint_damping_nms=o.number("joint_damping_nms", d.joint_damping_nms, ge=0.0, le=_BIG),
        joint_coulomb_nm=o.number("joint_coulomb_nm", d.joint_coulomb_nm, ge=0.0, le=_BIG),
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
        m.append(tuple(ctx.number(join(rp, j), x, ge=-_BIG, le=_BIG) for j, x in enumerate(r)))
    (a, b), (c, d) = m
    if abs(b - c) > 1e-12 * max(1.0, abs(b), abs(c)):
        ctx.fail(path, f"must be symmetric, got Q[0][1]={b:g} != Q[1][0]={c:g}")
    if not (a > 0.0 and a * d - b * c > 0.0):
        ctx.fail(path, "must be positive definite (Q[0][0] > 0 and det(Q) > 0)")
    return (m[0], m[1])  # type: ignore[return-value]


def _check_driver_ranges(ctx: Ctx, profile: Profile, model_data: Any) -> None:
    """Every value the bench sends the driver (the one table, :mod:`bench.driver.params`, says where
    each comes from) must be in the driver's range as the float32 it travels as: a profile that
    validates is never refused by the driver. A model value left null is the rig's: then the rig's
    field is the one to blame."""
    given = model_data if isinstance(model_data, dict) else {}
    for name in SENT:
        problem = range_problem(name, profile_value(profile, name))
        if problem is not None:
            path = DRIVER_PARAMS[name].profile_path or name
            key = path.rsplit(".", 1)[-1]
            if path.startswith("controller.model.") and given.get(key) is None:
                path = f"rig.{key}"
            ctx.fail(path, problem)


def _parse_controller(ctx: Ctx, data: Any, rig: Rig) -> Controller:
    o = ctx.obj(
        "controller",
        data,
        ("kind", "eps_inv", "tau_max", "feedforward", "rate_hz", "rate_cutoff_hz", "transport_delay_ticks", "Q",
         "model", "pd", "dob"),
    )
    mo = ctx.obj("controller.model", _or_empty(o.raw("model", None)), tuple(ControllerModel.__dataclass_fields__))
    model = ControllerModel(
        J_kgm2=mo.number("J_kgm2", None, gt=0.0, le=_BIG) or rig.J_kgm2,
        b_nms=mo.number("b_nms", None, gt=0.0, le=_BIG) or rig.b_nms,
        k_nm_per_rad=mo.number("k_nm_per_rad", None, gt=0.0, le=_BIG) or rig.k_nm_per_rad,
    )
    tau_max = o.number("tau_max", gt=0.0, le=TAU_MAX_LIMIT_NM, allow_inf=True)
    if min(tau_max, TAU_MAX_LIMIT_NM) > rig.tau_limit_nm + 1e-9:
        ctx.fail(o.at("tau_max"), f"{tau_max:g} N m is above rig.tau_limit_nm = {rig.tau_limit_nm:g} N m: the driver "
                 "could command more torque than the actuator has")
    ctrl = Controller(
        eps_inv=o.number("eps_inv", gt=0.0, le=_BIG),
        tau_max=tau_max,
        feedforward=o.boolean("feedforward", False),
        rate_hz=o.number("rate_hz", 5000.0, gt=0.0, le=MAX_CONTROL_RATE_HZ),
        rate_cutoff_hz=o.number("rate_cutoff_hz", 1000.0, gt=0.0, le=_BIG, allow_inf=True),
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
    fq = do.number("cutoff_hz", None, gt=0.0, le=_BIG)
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


def _t_end(ctx: Ctx, o: Obj, t_start: float) -> Optional[float]:
    return o.number("t_end_s", None, gt=t_start, le=_BIG)


def _interval(ctx: Ctx, path: str, v: Any, *, gt: float | None = None, lo_bound: float = -_BIG) -> tuple[float, float]:
    items = ctx.sequence(path, v, min_len=2, max_len=2)
    lo = ctx.number(join(path, 0), items[0], gt=gt, ge=None if gt is not None else lo_bound, le=_BIG)
    hi = ctx.number(join(path, 1), items[1], gt=gt, ge=None if gt is not None else lo_bound, le=_BIG)
    if hi < lo:
        ctx.fail(path, f"must be [lo, hi] with lo <= hi, got [{lo:g}, {hi:g}]")
    return (lo, hi)


DISTURBANCE_TYPES = ("push", "random_pushes", "wobble", "grab")
_PEAK = 100.0  # |disturbance torque| bound [N m]


def _parse_disturbance(ctx: Ctx, path: str, data: Any) -> Disturbance:
    if not isinstance(data, dict):
        ctx.fail(path, "expected a disturbance mapping with a 'type' key")
    if "type" not in data:
        ctx.fail(join(path, "type"), f"missing required field; one of {', '.join(DISTURBANCE_TYPES)}")
    kind = ctx.choice(join(path, "type"), data["type"], DISTURBANCE_TYPES)
    if kind == "push":
        o = ctx.obj(path, data, ("type", "t_s", "peak_nm", "duration_s", "shape", "ramp_s"))
        t = o.number("t_s", ge=0.0, le=_BIG)
        peak = o.number("peak_nm", ge=-_PEAK, le=_PEAK)
        dur = o.number("duration_s", gt=0.0, le=_BIG)
        shape = o.choice("shape", PUSH_SHAPES, "half_sine")
        ramp = None
        if shape == "trapezoid":
            ramp = o.number("ramp_s", dur / 4.0, gt=0.0, le=dur / 2.0)
        elif "ramp_s" in o.data:
            ctx.fail(o.at("ramp_s"), "only allowed with shape: trapezoid")
        return Push(t, peak, dur, shape, ramp)
    if kind == "random_pushes":
        o = ctx.obj(
            path, data, ("type", "seed", "rate_hz", "peak_nm", "duration_s", "shape", "t_start_s", "t_end_s")
        )
        seed = o.integer("seed", ge=0, le=2**63 - 1)
        rate = o.number("rate_hz", gt=0.0, le=1000.0)
        peak = _interval(ctx, o.at("peak_nm"), o.raw("peak_nm"), lo_bound=-_PEAK)
        if abs(peak[1]) > _PEAK:
            ctx.fail(o.at("peak_nm"), f"|peak| must be <= {_PEAK:g} N m")
        dur = _interval(ctx, o.at("duration_s"), o.raw("duration_s"), gt=0.0)
        shape = o.choice("shape", PUSH_SHAPES, "half_sine")
        ts = o.number("t_start_s", 0.0, ge=0.0, le=_BIG)
        return RandomPushes(seed, rate, peak, dur, shape, ts, _t_end(ctx, o, ts))
    if kind == "wobble":
        o = ctx.obj(path, data, ("type", "amplitude_nm", "freq_hz", "t_start_s", "t_end_s", "phase_rad"))
        amp = o.number("amplitude_nm", ge=-_PEAK, le=_PEAK)
        f = o.number("freq_hz", gt=0.0, le=1.0e4)
        ts = o.number("t_start_s", 0.0, ge=0.0, le=_BIG)
        te = _t_end(ctx, o, ts)
        return Wobble(amp, f, ts, te, o.number("phase_rad", 0.0, ge=-1.0e3, le=1.0e3))
    o = ctx.obj(
        path,
        data,
        (
            "type",
            "t_start_s",
            "t_end_s",
            "stiffness_nm_per_rad",
            "damping_nms",
            "hand_amplitude_rad",
            "hand_freq_hz",
            "hand_offset_rad",
        ),
    )
    ts = o.number("t_start_s", ge=0.0, le=_BIG)
    te = o.number("t_end_s", gt=ts, le=_BIG)
    return Grab(
        ts,
        te,
        o.number("stiffness_nm_per_rad", ge=0.0, le=_BIG),
        o.number("damping_nms", ge=0.0, le=_BIG),
        o.number("hand_amplitude_rad", ge=-10.0, le=10.0),
        o.number("hand_freq_hz", ge=0.0, le=1.0e3),
        o.number("hand_offset_rad", 0.0, ge=-10.0, le=10.0),
    )


_LIMIT_RE = re.compile(r"^\s*(<=|>=|==|<|>)\s*(\S+)\s*$")


def _parse_limit_text(ctx: Ctx, path: str, metric: str, v: Any) -> Limit:
    if not isinstance(v, str):
        ctx.fail(path, f"expected a string like '<= 0.2' or a mapping {{min: x, max: y}}, got {_tn(v)}")
    m = _LIMIT_RE.match(v)
    if not m:
        ctx.fail(path, f"expected '<op> <number>' with op in {', '.join(LIMIT_OPS)}; got {v!r}")
    try:
        x = float(m.group(2))
    except ValueError:
        ctx.fail(path, f"not a number: {m.group(2)!r}")
    if not math.isfinite(x):
        ctx.fail(path, f"limit value must be finite, got {m.group(2)!r}")
    return Limit(metric, m.group(1), x)


def _tn(v: Any) -> str:
    from bench.profiles._fields import type_name

    return type_name(v)


def _parse_limits(ctx: Ctx, data: Any, key: str = "limits",
                  metrics: tuple[str, ...] = METRICS) -> tuple[Limit, ...]:
    if data is None:
        return ()
    o = ctx.obj(key, data, metrics)
    out: list[Limit] = []
    for metric in metrics:
        if metric not in o.data:
            continue
        p, v = o.at(metric), o.data[metric]
        if isinstance(v, dict):
            mo = ctx.obj(p, v, ("min", "max"))
            lo = mo.number("min", None, ge=-_BIG * 1e6, le=_BIG * 1e6)
            hi = mo.number("max", None, ge=-_BIG * 1e6, le=_BIG * 1e6)
            if lo is None and hi is None:
                ctx.fail(p, "needs min and/or max")
            if lo is not None and hi is not None and hi < lo:
                ctx.fail(p, f"min {lo:g} > max {hi:g}")
            if lo is not None:
                out.append(Limit(metric, ">=", lo))
            if hi is not None:
                out.append(Limit(metric, "<=", hi))
        elif isinstance(v, list):
            items = ctx.sequence(p, v, min_len=1, max_len=8)
            out.extend(_parse_limit_text(ctx, join(p, i), metric, s) for i, s in enumerate(items))
        else:
            out.append(_parse_limit_text(ctx, p, metric, v))
    return tuple(out)


def build_profile(data: Any, ctx: Ctx, default_name: str) -> Profile:
    """Validate ``data`` (a YAML-parsed mapping) into a resolved :class:`Profile`."""
    if not isinstance(data, dict):
        ctx.fail("", f"top level must be a mapping of profile fields, got {_tn(data)}")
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
    dists = tuple(_parse_disturbance(ctx, join("disturbances", i), d) for i, d in enumerate(dist_raw))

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
        limits=_parse_limits(ctx, top.raw("limits", None)),
        realtime_budget=_parse_budget(ctx, top.raw("realtime", None)),
        source=ctx.source,
        faults=_parse_faults(ctx, top.raw("faults", None)),
        mutant_exemptions=_parse_exemptions(ctx, top.raw("mutant_exemptions", None)),
    )
    _check_driver_ranges(ctx, profile, _or_empty(top.raw("controller")).get("model"))
    return profile


def _parse_exemptions(ctx: Ctx, data: Any) -> tuple[MutantExemption, ...]:
    if data is None:
        return ()
    from bench.mutants.catalog import MUTANT_NAMES  # lazy: bench.mutants imports this package

    items = ctx.sequence("mutant_exemptions", data, max_len=64)
    out: list[MutantExemption] = []
    for i, item in enumerate(items):
        o = ctx.obj(join("mutant_exemptions", i), item, ("mutant", "reason"))
        name = o.choice("mutant", MUTANT_NAMES)
        reason = o.string("reason", nonempty=True)
        if any(e.mutant == name for e in out):
            ctx.fail(o.at("mutant"), f"{name!r} is exempted twice")
        out.append(MutantExemption(name, reason.strip()))
    return tuple(out)
def _parse_budget(ctx: Ctx, data: Any) -> tuple[Limit, ...]:
    """The ``realtime:`` section: bounds on the run's real-time figures, each replacing the default
    bound on the same metric (the defaults on the other metrics stay)."""
    given = _parse_limits(ctx, data, "realtime", BUDGET_METRICS)
    named = {lim.metric for lim in given}
    return tuple(lim for lim in DEFAULT_REALTIME_BUDGET if lim.metric not in named) + given


def _parse_faults(ctx: Ctx, data: Any) -> tuple[Any, ...]:
    if data is None:
        return ()
    from bench.faults.spec import parse_faults  # lazy: bench.faults imports this package

    return parse_faults(ctx, "faults", data)


# ------------------------------------------------------------------------------------------------
# dumping
# ------------------------------------------------------------------------------------------------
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
