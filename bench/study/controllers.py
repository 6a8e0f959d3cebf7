"""Which controllers a study runs (``--controllers res_clf_qp,pd,pd_dob``), as per-controller profiles.

A controller is the profile field ``controller.kind`` (:data:`bench.control.CONTROLLER_KINDS`: the
RES-CLF QP, PD and PD + disturbance observer of :mod:`bench.control.baseline`); a study runs the
same profile once per kind, with ``controller.kind`` overridden.
"""

from __future__ import annotations

from collections.abc import Sequence

from bench.control import CONTROLLER_KINDS
from bench.errors import ConfigError
from bench.profiles import Profile
from bench.sim.batch import build_run_profiles
from bench.study.errors import StudyConfigError

__all__ = ["available_controllers", "controller_profiles", "parse_controllers"]


def available_controllers() -> tuple[str, ...]:
    """Every controller this bench has (the default of ``bench compare``)."""
    return tuple(CONTROLLER_KINDS)


def parse_controllers(specs: Sequence[str] | None, profile: Profile | None = None) -> tuple[str, ...]:
    """``["res_clf_qp,pd", "pd_dob"]`` -> ``("res_clf_qp", "pd", "pd_dob")``; None or empty: the
    profile's own controller. Raises StudyConfigError (``--controllers``) on an empty or unknown name."""
    if not specs:
        return (profile.controller.kind if profile is not None else CONTROLLER_KINDS[0],)
    names: list[str] = []
    for spec in specs:
        for name in (s.strip() for s in spec.split(",")):
            if not name:
                raise StudyConfigError(f"{spec!r}: empty controller name (expected e.g. res_clf_qp,pd,pd_dob)",
                                       field="--controllers")
            if name not in CONTROLLER_KINDS:
                raise StudyConfigError(f"unknown controller {name!r} (one of {', '.join(CONTROLLER_KINDS)})",
                                       field="--controllers")
            if name not in names:
                names.append(name)
    return tuple(names)


def controller_profiles(profile: Profile, names: Sequence[str]) -> dict[str, Profile]:
    """``{name: profile running that controller}`` (``profile`` itself for its own controller).

    Raises:
        StudyConfigError: a controller the profile refuses (e.g. its gains out of range).
    """
    out: dict[str, Profile] = {}
    for name in names:
        if name == profile.controller.kind:
            out[name] = profile
            continue
        try:
            out[name] = build_run_profiles(profile, [{"controller.kind": name}])[0][0]
        except ConfigError as exc:
            raise StudyConfigError(f"{name}: {exc}", field="--controllers") from None
    return out
