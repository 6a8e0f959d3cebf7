"""The rows of the fault matrix: the frame, stream and process faults, then the safety attacks."""

from __future__ import annotations

from collections.abc import Sequence

from bench.errors import ConfigError
from bench.runner.fault_matrix.attack_rows import ATTACK_ROWS
from bench.runner.fault_matrix.scenario import T_FAULT, Scenario, encoder_fault, setpoint_fault

__all__ = ["NAMES", "SCENARIOS", "select"]

_W = {"t_end_s": 0.8}
SCENARIOS: tuple[Scenario, ...] = (
    Scenario("drop_setpoint", (setpoint_fault("drop"),), "loss", safe=True),
    Scenario("delay_setpoint", (setpoint_fault("delay", every_n=10, delay_s=0.01, **_W),), "reject"),
    Scenario("duplicate_setpoint", (setpoint_fault("duplicate", every_n=10, copies=1, **_W),), "reject"),
    Scenario("reorder_setpoint", (setpoint_fault("reorder", every_n=10, **_W),), "reject"),
    *(Scenario(f"corrupt_setpoint_{how}", (setpoint_fault("corrupt", how=how, every_n=10, **_W,
                                                          **({"dlc": 4} if how == "wrong_dlc" else {})),), "reject")
      for how in ("bit_flip", "wrong_dlc", "stale_counter", "bad_crc")),
    *(Scenario(f"corrupt_encoder_{how}", (encoder_fault("corrupt", how=how, every_n=50, **_W,
                                                        **({"dlc": 4} if how == "wrong_dlc" else {})),), "reject")
      for how in ("bit_flip", "wrong_dlc", "stale_counter", "bad_crc")),
    Scenario("drop_encoder", (encoder_fault("drop"),), "loss", safe=True),
    Scenario("invalid_encoder", (encoder_fault("corrupt", how="bad_crc"),), "reject", safe=True),
    Scenario("drop_motor_command", ({"type": "drop", "node": "driver", "message": "MotorCommand",
                                     "t_start_s": T_FAULT},), "loss", receiver="plant", safe=True),
    Scenario("flood", ({"type": "flood", "node": "bench", "rate_hz": 2000.0, "id": 0x041, "payload": "ff" * 8,
                        "t_start_s": T_FAULT, "t_end_s": 0.6},), "reject"),
    Scenario("foreign", ({"type": "foreign", "node": "bench", "rate_hz": 2000.0, "t_start_s": T_FAULT,
                          "t_end_s": 0.6},), "ignore"),
    Scenario("out_of_range_setpoint",
             (setpoint_fault("out_of_range", signals=["TauD"], extreme="max", every_n=10, **_W),), "value"),
    Scenario("nonfinite_paramset", ({"type": "nonfinite", "node": "bench", "message": "ParamSet", "value": "nan",
                                     "signals": ["Value"], "t_start_s": 0.0, "t_end_s": 0.0005},), "param"),
    Scenario("sigstop_driver", ({"type": "stop_process", "target": "driver", "t_start_s": T_FAULT,
                                 "duration_s": 1.0},), "process", safe=True),
    Scenario("sigkill_plant", ({"type": "kill_process", "target": "plant", "t_start_s": T_FAULT},), "process",
             safe=True),
    Scenario("sigkill_driver", ({"type": "kill_process", "target": "driver", "t_start_s": T_FAULT},), "process",
             receiver="plant", safe=True),
    Scenario("sigkill_bench", ({"type": "kill_process", "target": "bench", "t_start_s": T_FAULT},), "bench_kill",
             safe=True),
)
SCENARIOS += tuple(Scenario(**kw) for kw in ATTACK_ROWS)  # issue 12: the safety rules' attacks
NAMES = tuple(s.name for s in SCENARIOS)


def select(only: Sequence[str] | None) -> tuple[Scenario, ...]:
    """The rows named in ``only`` (every row when empty), in table order; an unknown name is a ConfigError."""
    if not only:
        return SCENARIOS
    unknown = [n for n in only if n not in NAMES]
    if unknown:
        raise ConfigError(f"unknown fault class {', '.join(unknown)}; one of {', '.join(NAMES)}", field="--only")
    return tuple(s for s in SCENARIOS if s.name in only)
