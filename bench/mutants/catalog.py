"""The catalogue of deliberately broken bench variants (mutants) that every shipped profile must reject.

A mutant breaks the *run*, never the judge: the shipped profile's limits, signal and duration stay as
they are, and the run is judged by them. It acts through one of two documented hooks:

- ``overrides(profile)``: ``--set``-style overrides of what the bench configures or the rig does
  (controller gains and limits the bench sends to the driver as ParamSet frames, the rate estimator,
  the transport delay). Only the fields in :data:`MUTABLE_FIELDS` may be touched; limits, the setpoint
  signal and the duration cannot (checked when a mutant is applied);
- ``stream(table, profile)``: a :data:`bench.sim.batch.SetpointTransform`, the setpoint stream the
  bench sends instead of its own (flat, late, half of it dropped, derivatives with the wrong sign).

``applies(profile)`` is structural: None when the mutant changes something on that profile, else the
reason it is the identity there (feedforward mutants on a profile without feedforward). A mutant that
applies but that a profile legitimately cannot catch is listed in that profile's reviewed
``mutant_exemptions`` (field ``mutant``, ``reason``); ``bench mutants`` reports both as EXEMPT.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the profile validator reads MUTANT_NAMES: no import back into bench.profiles
    from bench.profiles import Profile

#: profile fields a mutant may override (what the bench sends, the estimator, the link's latency)
MUTABLE_FIELDS: tuple[str, ...] = ("controller.eps_inv", "controller.tau_max", "controller.rate_cutoff_hz",
                                   "controller.transport_delay_ticks", "controller.feedforward")

Stream = Callable[[np.ndarray, "Profile"], tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class Mutant:
    """One broken variant: a name, what it breaks, and the hook that breaks it."""

    name: str
    description: str
    overrides: Callable[[Profile], tuple[str, ...]] | None = None
    stream: Stream | None = None
    applies: Callable[[Profile], str | None] = lambda p: None

    def override_strings(self, p: Profile) -> tuple[str, ...]:
        """The mutant's overrides on ``p`` (only :data:`MUTABLE_FIELDS`)."""
        ov = self.overrides(p) if self.overrides is not None else ()
        for o in ov:
            key = o.partition("=")[0]
            if key not in MUTABLE_FIELDS:
                raise ValueError(f"mutant {self.name}: may not override {key} (only {', '.join(MUTABLE_FIELDS)})")
        return tuple(ov)


def _all_received(table: np.ndarray) -> np.ndarray:
    return np.ones(table.shape[0], dtype=bool)


def _flat(table: np.ndarray, p: Profile) -> tuple[np.ndarray, np.ndarray]:
    out = np.empty_like(table)
    out[:] = (table[0, 0], 0.0, 0.0)
    return out, _all_received(table)


def _late_20ms(table: np.ndarray, p: Profile) -> tuple[np.ndarray, np.ndarray]:
    shift = int(round(0.020 * p.setpoint.rate_hz))
    idx = np.maximum(np.arange(table.shape[0]) - shift, 0)
    return table[idx], _all_received(table)


def _dropped_half(table: np.ndarray, p: Profile) -> tuple[np.ndarray, np.ndarray]:
    return table, np.arange(table.shape[0]) % 2 == 0


def _ff_flipped(table: np.ndarray, p: Profile) -> tuple[np.ndarray, np.ndarray]:
    out = table.copy()
    out[:, 1:] = -out[:, 1:]
    return out, _all_received(table)


def _needs_feedforward(p: Profile) -> str | None:
    return None if p.controller.feedforward else "feedforward is off: the driver ignores tau_d_dot and tau_d_ddot"


MUTANTS: tuple[Mutant, ...] = (
    Mutant("eps_halved", "the bench sends 1/eps halved (a slower CLF convergence rate)",
           overrides=lambda p: (f"controller.eps_inv={p.controller.eps_inv / 2!r}",)),
    Mutant("delay_5_ticks", "5 more control periods (1 ms) of transport delay between command and plant",
           overrides=lambda p: (f"controller.transport_delay_ticks={p.controller.transport_delay_ticks + 5}",)),
    Mutant("tau_max_one_third", "the bench sends a motor torque limit of a third of the profile's",
           overrides=lambda p: (f"controller.tau_max={p.controller.tau_max / 3!r}",)),
    Mutant("rate_estimator_cutoff_10hz", "the driver's rate estimate low-passed at 10 Hz instead of the profile's",
           overrides=lambda p: ("controller.rate_cutoff_hz=10.0",)),
    Mutant("setpoints_flat", "the bench streams setpoint 0 for the whole run (zero derivatives)", stream=_flat),
    Mutant("setpoints_late_20ms", "the bench streams each setpoint 20 ms late (tau_d(t - 20 ms))", stream=_late_20ms),
    Mutant("setpoints_dropped_half", "every other setpoint never reaches the driver (it holds the last one)",
           stream=_dropped_half),
    Mutant("feedforward_sign_flipped", "tau_d_dot and tau_d_ddot reach the controller with the wrong sign",
           stream=_ff_flipped, applies=_needs_feedforward),
)
MUTANT_NAMES: tuple[str, ...] = tuple(m.name for m in MUTANTS)
_BY_NAME = {m.name: m for m in MUTANTS}


def mutant(name: str) -> Mutant:
    """The mutant called ``name`` (KeyError if there is none)."""
    return _BY_NAME[name]
