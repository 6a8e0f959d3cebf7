"""Bench experiment profiles: schema, loader and tau_d signal generators.

Public API::

    load_profile(name_or_path, overrides=()) -> Profile
    load_profile_text(text, source="<string>", overrides=()) -> Profile
    build_from_data(data, source="<data>", overrides=()) -> Profile   # already parsed data
    profile_to_dict(profile) -> dict      # plain, YAML-dumpable, loads back equal
    list_profiles() -> list[str]

Errors are :class:`bench.errors.ConfigError` (source = file path or '<override>', field = dotted path).
"""

from bench.profiles.loader import (
    OVERRIDE_SOURCE,
    apply_override,
    build_from_data,
    list_profiles,
    load_profile,
    load_profile_text,
    profile_dirs,
)
from bench.profiles.schema import (
    BUDGET_METRICS,
    DEFAULT_REALTIME_BUDGET,
    METRICS,
    Controller,
    ControllerModel,
    Disturbance,
    Encoders,
    Grab,
    Limit,
    Profile,
    Push,
    RandomPushes,
    Rig,
    Setpoint,
    Timeouts,
    Wobble,
    profile_to_dict,
)
from bench.profiles.signals import (
    TAU_D_FRAME_LIMIT_NM,
    Chirp,
    Constant,
    Ramp,
    Segment,
    Sequence,
    Signal,
    Sine,
    Square,
    Step,
    Sum,
    parse_signal,
    signal_to_dict,
)

__all__ = [
    "build_from_data",
    "BUDGET_METRICS", "DEFAULT_REALTIME_BUDGET", "METRICS", "OVERRIDE_SOURCE", "TAU_D_FRAME_LIMIT_NM",
    "Chirp", "Constant", "Controller", "ControllerModel", "Disturbance", "Encoders", "Grab", "Limit",
    "Profile", "Push", "RandomPushes", "Ramp", "Rig", "Segment", "Sequence", "Setpoint", "Signal",
    "Sine", "Square", "Step", "Sum", "Timeouts", "Wobble",
    "apply_override", "list_profiles", "load_profile", "load_profile_text", "parse_signal",
    "profile_dirs", "profile_to_dict", "signal_to_dict",
]
