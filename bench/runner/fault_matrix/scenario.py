"""One row of the fault matrix: the faults of its runs and how they are judged."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["MAX_LOSS_S", "SLACK_S", "T_FAULT", "Scenario", "encoder_fault", "setpoint_fault"]

T_FAULT = 0.3  # s after the first setpoint
SLACK_S = 0.025
MAX_LOSS_S = 0.1


@dataclass(frozen=True)
class Scenario:
    """One fault class: the faults, what must refuse them, whether the run must end safe."""

    name: str
    faults: tuple[dict[str, Any], ...]
    kind: str  # reject | ignore | loss | param | value | process | bench_kill | control | unicast | plant_limit
    receiver: str = "driver"  # the node whose counters judge the row
    safe: bool = False  # the actuator must reach a safe state after the fault
    #: the driver heartbeat that must follow the first safe frame ("FAULT ESTOP"), see attack_judge
    expect: str | None = None
    #: the safe frame must come within c + m * setpoint timeout of the first injection: (c, m)
    safe_limit: tuple[float, float] | None = None
    overrides: tuple[str, ...] = ()  # profile overrides of this row (--set syntax)


def setpoint_fault(kind: str, **kw: Any) -> dict[str, Any]:
    """A ``kind`` fault on the bench's TorqueSetpoint stream from :data:`T_FAULT` on."""
    return {"type": kind, "node": "bench", "message": "TorqueSetpoint", "t_start_s": T_FAULT, **kw}


def encoder_fault(kind: str, **kw: Any) -> dict[str, Any]:
    """A ``kind`` fault on the plant's EncoderFeedback stream from :data:`T_FAULT` on."""
    return {"type": kind, "node": "plant", "message": "EncoderFeedback", "t_start_s": T_FAULT, **kw}
