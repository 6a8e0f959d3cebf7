"""The one table of driver parameters: what the bench sends in ParamSet frames and the driver takes.

Every parameter a driver can be given over the bus is one :class:`DriverParam` row of :data:`PARAMS`:
its ParamSet name (the wire id is that name's ParamId in the DBC value table, :func:`wire_ids`; the
value travels as the frame's float32 ``Value``, scaled as the DBC says), the :class:`DriverConfig`
field it sets, the profile path it comes from, its unit and its range. Readers:

- the profile schema (``bench.profiles.schema``) checks every value a profile sends with
  :func:`check_profile`: a profile that validates is never refused by the driver for range;
- the bench's ParamSet stream (``bench.session.BenchFrames.params``) sends :func:`profile_values` in
  table order;
- the driver (``bench.driver.core``) checks and applies them (:func:`check_param`, :func:`with_param`);
- the batch (``bench.sim.batch``) computes what the driver holds after those frames (:func:`delivered`);
- the C driver (``firmware/src/sea_driver.c``) has its own copy of the ranges; ``tests/test_firmware.py``
  checks that it equals this table.

Pure: no I/O; imports neither ``can`` nor the profiles (a profile is read by attribute paths).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

from bench.control.baseline import CONTROLLER_KINDS
from bench.errors import ConfigError

#: Longest watchdog a driver accepts: past it a lost stream keeps an old torque for too long.
MAX_TIMEOUT_S = 2.0
#: Largest E2E counter jump accepted as "frames lost": 3 lost frames in a row at most, not a gap the
#: sequence check no longer sees (with 15, any counter but a repeat would pass).
MAX_E2E_DELTA = 3
#: What an infinite rate cutoff (no low-pass) travels as: a float32 the driver reads as "no filter".
NO_CUTOFF_HZ = 3.0e38

KINDS = ("float", "bool", "int", "pow2")


@dataclass(frozen=True)
class DriverParam:
    """One bus parameter of the driver.

    Attributes:
        name: the ParamSet / ParamAck ``ParamId`` label in the DBC value table.
        field: the :class:`bench.driver.core.DriverConfig` field it sets (``index``: element of a tuple field).
        unit: SI unit of the value ("" for counts, flags and ratios).
        lo, hi: inclusive range of the value the driver accepts (after the float32 trip).
        kind: "float", "bool" (0 or 1), "int" or "pow2" (an int power of two).
        profile_path: the profile field it comes from, as written in a profile file (errors name it);
            None: never sent by the bench (the driver keeps its default).
        read: the :class:`Profile` attribute path holding the value, when it is not ``profile_path``
            (``[i]`` indexes a tuple).
        inf_as: what an infinite profile value is sent as; none_as: what a null one is sent as;
            choices: a profile value that is one of these names is sent as its index.
        doc: one line for the reader.
    """

    name: str
    field: str
    unit: str
    lo: float
    hi: float
    kind: str
    profile_path: str | None
    doc: str
    read: str | None = None
    index: int | None = None
    inf_as: float | None = None
    none_as: float | None = None
    choices: tuple[str, ...] | None = None


def _p(name: str, field: str, unit: str, lo: float, hi: float, kind: str, path: str | None, doc: str,
       **kw: Any) -> DriverParam:
    return DriverParam(name, field, unit, float(lo), float(hi), kind, path, doc, **kw)


#: The table, in the order the bench sends it (Q12 after Q11 and Q22: every intermediate Q stays
#: positive definite; the controller's gains before its kind; LOCKSTEP_PERIOD last).
_ROWS: tuple[DriverParam, ...] = (
    _p("EPS_INV", "eps_inv", "1/s", 1.0, 1e5, "float", "controller.eps_inv", "RES-CLF rate 1/eps"),
    _p("TAU_MAX", "tau_max", "N m", 1e-3, 32.0, "float", "controller.tau_max", "motor torque bound",
       inf_as=32.0),
    _p("MODEL_J", "J_kgm2", "kg m^2", 1e-6, 10.0, "float", "controller.model.J_kgm2", "model motor inertia"),
    _p("MODEL_B", "b_nms", "N m s/rad", 1e-6, 1e3, "float", "controller.model.b_nms", "model spring damping"),
    _p("MODEL_K", "k_nm_per_rad", "N m/rad", 1e-3, 1e6, "float", "controller.model.k_nm_per_rad",
       "model spring stiffness"),
    _p("FEEDFORWARD", "feedforward", "", 0, 1, "bool", "controller.feedforward", "use tau_d derivatives"),
    _p("RATE_CUTOFF", "rate_cutoff_hz", "Hz", 1.0, 3.4e38, "float", "controller.rate_cutoff_hz",
       "rate estimator low-pass cutoff (about 3e38: none)", inf_as=NO_CUTOFF_HZ),
    _p("COUNTS_PER_REV", "counts_per_rev", "", 2**10, 2**18, "pow2", "rig.encoders.counts_per_rev",
       "encoder resolution (real absolute encoders: 10..18 bit)"),
    _p("SETPOINT_TIMEOUT", "setpoint_timeout_s", "s", 1e-4, MAX_TIMEOUT_S, "float", "timeouts.setpoint_s",
       "setpoint watchdog"),
    _p("ENCODER_TIMEOUT", "encoder_timeout_s", "s", 1e-4, MAX_TIMEOUT_S, "float", "timeouts.encoder_s",
       "encoder watchdog"),
    _p("TELEMETRY_DECIMATION", "telemetry_decimation", "", 1, 100000, "int", "telemetry_decimation",
       "ticks per DriverTelemetry frame"),
    _p("Q11", "Q", "", 1e-6, 1e6, "float", "controller.Q[0][0]", "CLF weight Q[0][0]", index=0, none_as=1.0),
    _p("Q22", "Q", "", 1e-6, 1e6, "float", "controller.Q[1][1]", "CLF weight Q[1][1]", index=2, none_as=1.0),
    _p("Q12", "Q", "", -1e6, 1e6, "float", "controller.Q[0][1]", "CLF weight Q[0][1]", index=1, none_as=0.0),
    _p("PD_KP", "pd_kp", "", 0, 1e12, "float", "controller.pd.kp", "PD gain on the torque error (pd, pd_dob)"),
    _p("PD_KD", "pd_kd", "s", 0, 1e9, "float", "controller.pd.kd", "PD gain on its rate (pd, pd_dob)"),
    _p("DOB_CUTOFF", "dob_cutoff_hz", "Hz", 0.1, 1e4, "float", "controller.dob.cutoff_hz",
       "disturbance observer Q-filter cutoff (pd_dob)"),
    _p("CONTROLLER_KIND", "controller_kind", "", 0, len(CONTROLLER_KINDS) - 1, "int", "controller.kind",
       "controller: " + ", ".join(f"{i} {k}" for i, k in enumerate(CONTROLLER_KINDS)), choices=CONTROLLER_KINDS),
    _p("LOCKSTEP_PERIOD", "lockstep_period_ticks", "", 0, 100000, "int", "setpoint.rate_hz",
       "lockstep: ticks per setpoint (0: realtime, never waits)", read="setpoint_decimation"),
    _p("E2E_MAX_DELTA", "e2e_max_delta", "", 1, MAX_E2E_DELTA, "int", None, "largest E2E counter jump"),
)
PARAMS: Mapping[str, DriverParam] = {p.name: p for p in _ROWS}
#: what the bench sends, in order
SENT: tuple[str, ...] = tuple(p.name for p in _ROWS if p.profile_path is not None)


def wire_ids(codec: Any) -> dict[str, int]:
    """ParamSet name -> ParamId from the DBC value table (raises ConfigError if the two disagree)."""
    choices = codec.choices("ParamSet", "ParamId")
    ids = {label: raw for raw, label in choices.items()}
    missing, extra = sorted(set(PARAMS) - set(ids)), sorted(set(ids) - set(PARAMS))
    if missing or extra or codec.choices("ParamAck", "ParamId") != choices:
        raise ConfigError(f"the DBC's ParamId value table does not match the driver's parameter table "
                          f"(missing {missing}, unknown {extra}, or ParamSet and ParamAck differ)",
                          field="ParamId")
    return {name: ids[name] for name in PARAMS}


def f32(v: float) -> float:
    """``v`` as the float32 a ParamSet frame carries it (non-finite and huge values unchanged)."""
    return struct.unpack("<f", struct.pack("<f", v))[0] if math.isfinite(v) and abs(v) < 3.4e38 else v


def check_param(name: str, value: float) -> Any | None:
    """The typed value if ``value`` is in range for parameter ``name``, else None."""
    p = PARAMS[name]
    if not math.isfinite(value) or not p.lo <= value <= p.hi:
        return None
    if p.kind == "bool":
        return None if value not in (0.0, 1.0) else bool(value)
    if p.kind == "int":
        return int(value) if value == int(value) else None
    if p.kind == "pow2":
        n = int(value)
        return n if n == value and n & (n - 1) == 0 else None
    return float(value)


def param_value(cfg: Any, name: str) -> float:
    """The current value of a bus parameter in a driver configuration, as sent in ParamSet/ParamAck."""
    p = PARAMS[name]
    v = getattr(cfg, p.field)
    return float(v[p.index] if p.index is not None else v)


def with_param(cfg: Any, name: str, typed: Any) -> Any:
    """``cfg`` (a frozen dataclass) with parameter ``name`` set to ``typed``."""
    p = PARAMS[name]
    if p.index is not None:
        t = list(getattr(cfg, p.field))
        t[p.index] = typed
        typed = tuple(t)
    return replace(cfg, **{p.field: typed})


def _read(profile: Any, path: str) -> Any:
    v = profile
    for part in path.replace("[", ".[").split("."):
        if part.startswith("["):
            v = None if v is None else v[int(part[1:-1])]
        else:
            v = getattr(v, part)
    return v


def profile_value(profile: Any, name: str) -> float:
    """The value the bench sends for parameter ``name`` from ``profile`` (SI, before the float32 trip)."""
    p = PARAMS[name]
    if p.profile_path is None:
        raise ConfigError(f"parameter {name} does not come from a profile", field=name)
    v = _read(profile, p.read or p.profile_path)
    if v is None:
        v = p.none_as
    if p.choices is not None and isinstance(v, str):
        v = p.choices.index(v)
    v = float(v)
    if math.isinf(v) and p.inf_as is not None:
        v = p.inf_as
    return v


def profile_values(profile: Any, overrides: Mapping[str, float] | None = None) -> dict[str, float]:
    """Every parameter the bench sends for ``profile``, by name in sending order; ``overrides`` (by
    name) replace what the profile says (the runner's lockstep timeouts, realtime's LOCKSTEP_PERIOD 0)."""
    over = dict(overrides or {})
    unknown = sorted(set(over) - set(SENT))
    if unknown:
        raise ConfigError(f"not a parameter the bench sends: {', '.join(unknown)}", field="parameters")
    return {name: float(over[name]) if name in over else profile_value(profile, name) for name in SENT}


def range_problem(name: str, value: float) -> str | None:
    """Why the driver would refuse ``value`` for ``name`` once it is a float32, or None."""
    p = PARAMS[name]
    v = f32(value)
    if check_param(name, v) is not None:
        return None
    if not (math.isfinite(v) and p.lo <= v <= p.hi):
        return f"{value:g} is outside the driver's range {p.lo:g} .. {p.hi:g} (parameter {name})"
    what = {"bool": "0 or 1", "int": "an integer", "pow2": "a power of two"}.get(p.kind, "a number")
    return f"{value:g} is not {what} (parameter {name})"


def delivered(profile: Any, overrides: Mapping[str, float] | None = None) -> dict[str, Any]:
    """What the driver holds after the bench's ParamSet frames for ``profile``: each value after its
    float32 trip, typed as the driver types it.

    Raises:
        ConfigError: a value the driver would refuse (``field`` names the profile field).
    """
    out = {}
    for name, v in profile_values(profile, overrides).items():
        typed = check_param(name, f32(v))
        if typed is None:
            raise ConfigError(f"the driver refuses {name} = {f32(v)!r}: {range_problem(name, v)}",
                              field=PARAMS[name].profile_path)
        out[name] = typed
    return out


def configure(cfg: Any, values: Mapping[str, Any]) -> Any:
    """``cfg`` with every typed parameter of ``values`` applied, in table order (as the frames would)."""
    for name, typed in values.items():
        cfg = with_param(cfg, name, typed)
    return cfg
