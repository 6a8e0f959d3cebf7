"""Which controllers a study runs (``--controllers res_clf_qp,pd,pd_dob``), as per-controller profiles.

A controller is chosen by the profile field ``controller.kind`` (issue 10, item 1). Until the
profile schema has that field only the bench's own RES-CLF QP (``res_clf_qp``) exists, and naming
another controller is refused with a message naming the option; once the field exists every kind the
schema accepts is available, with no change here.
"""

from __future__ import annotations

from collections.abc import Sequence

from bench.errors import ConfigError
from bench.profiles import Profile
from bench.profiles.schema import Controller
from bench.sim.batch import build_run_profiles
from bench.study.errors import StudyConfigError

__all__ = ["DEFAULT_KIND", "KNOWN_KINDS", "available_controllers", "controller_kind", "controller_profiles", "kind_supported",
           "parse_controllers"]

DEFAULT_KIND = "res_clf_qp"
#: the controllers issue 10 names (the schema decides which exist)
KNOWN_KINDS: tuple[str, ...] = ("res_clf_qp", "pd", "pd_dob")


def kind_supported() -> bool:
    """True when the profile schema has ``controller.kind``."""
    return "kind" in getattr(Controller, "__dataclass_fields__", {})


def controller_kind(profile: Profile) -> str:
    """The controller a profile runs (``res_clf_qp`` on a schema without ``controller.kind``)."""
    return str(getattr(profile.controller, "kind", DEFAULT_KIND))


def parse_controllers(specs: Sequence[str] | None, profile: Profile | None = None) -> tuple[str, ...]:
    """``["res_clf_qp,pd", "pd_dob"]`` -> ``("res_clf_qp", "pd", "pd_dob")``; None or empty: the
    profile's own controller. Raises StudyConfigError (``--controllers``) on an empty or unknown name."""
    if not specs:
        return (controller_kind(profile) if profile is not None else DEFAULT_KIND,)
    names: list[str] = []
    for spec in specs:
        for name in (s.strip() for s in spec.split(",")):
            if not name:
                raise StudyConfigError(f"{spec!r}: empty controller name (expected e.g. res_clf_qp,pd,pd_dob)",
                                       field="--controllers")
            if name not in KNOWN_KINDS:
                raise StudyConfigError(f"unknown controller {name!r} (one of {', '.join(KNOWN_KINDS)})",
                                       field="--controllers")
            if name not in names:
                names.append(name)
    return tuple(names)


def controller_profiles(profile: Profile, names: Sequence[str]) -> dict[str, Profile]:
    """``{name: profile running that controller}`` (``profile`` itself for its own controller).

    Raises:
        StudyConfigError: a controller this bench does not have yet, or one the profile refuses.
    """
    out: dict[str, Profile] = {}
    for name in names:
        if name == controller_kind(profile):
            out[name] = profile
            continue
        if not kind_supported():
            raise StudyConfigError(f"{name} is not available on this bench yet: only {DEFAULT_KIND} (the profile "
                                   "schema has no controller.kind)", field="--controllers")
        try:
            out[name] = build_run_profiles(profile, [{"controller.kind": name}])[0][0]
        except ConfigError as exc:
            raise StudyConfigError(f"{name}: {exc}", field="--controllers") from None
    return out


def available_controllers() -> tuple[str, ...]:
    """The controllers this bench has now: every known kind once ``controller.kind`` exists."""
    if not kind_supported():
        return (DEFAULT_KIND,)
    from bench.profiles import schema

    kinds = getattr(schema, "CONTROLLER_KINDS", None)
    return tuple(k for k in KNOWN_KINDS if kinds is None or k in kinds)
