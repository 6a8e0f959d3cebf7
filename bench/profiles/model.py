"""The profile object tree: frozen, slotted dataclasses, fully resolved (every default filled in).

Built by :func:`bench.profiles.schema.build_profile`, dumped back by :func:`bench.profiles.dump.profile_to_dict`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Optional, Union

from bench.control.baseline import dob_cutoff_hz, pd_gains
from bench.profiles.signals import Signal
from plant_emulator.models import WeightedLinkParams

# Upper bound of controller.tau_max: the MotorCommand / TorqueSetpoint frames' range [N m].
TAU_MAX_LIMIT_NM = 32.0
MAX_DURATION_S = 600.0
MAX_CONTROL_RATE_HZ = 20000.0
#: the bound of every otherwise unbounded number in a profile (magnitude)
BIG = 1.0e6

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
