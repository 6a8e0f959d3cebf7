"""One valid fault spec per fault type, with every optional key written out somewhere.

The JSON Schema generator (:mod:`bench.profiles.json_schema`) runs the validator on these to learn each
field; a test checks that every type and every allowed key of it appears here.
"""

from __future__ import annotations

from typing import Any

__all__ = ["FAULT_EXAMPLES"]

_SP = {"node": "bench", "message": "TorqueSetpoint", "t_start_s": 0.3, "t_end_s": 0.8}
_SEL = {"every_n": 10, "seed": 0}

_EXAMPLES: tuple[dict[str, Any], ...] = (
    {"type": "drop", **_SP, **_SEL},
    {"type": "delay", **_SP, **_SEL, "delay_s": 0.01},
    {"type": "duplicate", **_SP, **_SEL, "copies": 1},
    {"type": "reorder", **_SP, **_SEL, "max_hold_s": 1.0},
    {"type": "corrupt", **_SP, **_SEL, "how": "bit_flip", "bit": 3},
    {"type": "corrupt", **_SP, **_SEL, "how": "wrong_dlc", "dlc": 4},
    {"type": "out_of_range", **_SP, **_SEL, "signals": ["TauD"], "extreme": "max"},
    {"type": "out_of_range", **_SP, "signals": ["TauD"], "extreme": "min", "rate_hz": 100.0, "node_id": 1},
    {"type": "nonfinite", "node": "bench", "message": "ParamSet", "t_start_s": 0.0, "t_end_s": 0.0005,
     "signals": ["Value"], "value": "nan", **_SEL},
    {"type": "nonfinite", "node": "bench", "message": "ParamSet", "t_start_s": 0.0, "t_end_s": 0.0005,
     "signals": ["Value"], "value": "inf", "rate_hz": 100.0, "node_id": 1},
    {"type": "flood", "node": "bench", "t_start_s": 0.3, "t_end_s": 0.6, "rate_hz": 2000.0, "id": 0x041,
     "payload": "ff" * 8},
    {"type": "foreign", "node": "bench", "t_start_s": 0.3, "t_end_s": 0.6, "rate_hz": 2000.0,
     "message": "TorqueSetpoint", "node_ids": [2, 3], "unknown_ids": True, "seed": 0},
    {"type": "stop_process", "target": "driver", "t_start_s": 0.3, "duration_s": 1.0},
    {"type": "kill_process", "target": "plant", "t_start_s": 0.3},
    {"type": "control_inject", "node": "bench", "t_start_s": 0.3, "frames": [
        {"command": "NOP", "seq_delta": 7, "session_delta": 0, "after_s": 0.0},
        {"command": "ESTOP", "seq": 5, "after_s": 0.01}, {"replay": "ENABLE", "after_s": 0.02}]},
    {"type": "replay", **_SP, **_SEL, "ages": [2, 16], "mode": "replace"},
    {"type": "cross_node", **_SP, **_SEL, "node_id": 2},
    {"type": "set_signals", "node": "driver", "message": "MotorCommand", "t_start_s": 0.55, "t_end_s": 0.8,
     **_SEL, "values": {"TauM": 1.0, "Enabled": 0}},
    {"type": "clock_step", "node": "driver", "t_start_s": 0.3, "t_end_s": 0.8, "step_s": -10.0},
    {"type": "foreign_unicast", "node": "bench", "t_start_s": 0.3, "command": "ESTOP", "node_id": 1,
     "addresses": ["127.0.0.1", "::1"], "copies": 16},
)
#: every example with a frame selector once more with ``probability`` in place of ``every_n``
FAULT_EXAMPLES: tuple[dict[str, Any], ...] = _EXAMPLES + tuple(
    {**{k: v for k, v in f.items() if k != "every_n"}, "probability": 0.5} for f in _EXAMPLES if "every_n" in f)
