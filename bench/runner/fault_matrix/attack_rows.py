"""The attack rows of the fault matrix (issue 12, docs/architecture.md "Safety rules"), as the keyword
arguments of :class:`bench.runner.fault_matrix.scenario.Scenario`, and the rule each one checks.

Fault times count from the run's first setpoint, like the other rows. Kinds judged in
:mod:`bench.runner.fault_matrix.attack_judge`: ``control`` (injected DriverControl frames: the ESTOP must be obeyed,
the replays refused, and the driver must stay in FAULT), ``unicast`` (the driver must never fault),
``plant_limit`` (the plant counts every command beyond its limit and never applies one); ``reject``
and ``loss`` as for the other rows. ``expect``: the driver heartbeat that must follow the first safe
frame (``FAULT <code>``), within ``safe_limit`` = (seconds, multiple of the setpoint timeout) of the
first injection; a missing, wrong or late reaction is a bad frame used.
"""

from __future__ import annotations

from typing import Any

from bench.protocol import Codec
from bench.runner.fault_matrix.scenario import SLACK_S, T_FAULT, setpoint_fault

__all__ = ["ATTACK_ROWS", "REPLAY_AGES"]

#: setpoint replay ages (frames): inside one 16-frame block, across one, exactly 16, 4 and 15 blocks back
REPLAY_AGES = [2, 3, 14, 15, 16, 17, 64, 250]


#: the largest torque a MotorCommand frame carries (from the DBC)
_TAU_M_MAX_NM = Codec.load().signal_range("MotorCommand", "TauM")[1]
_OLD = -1  # the session before this one: the likeliest recording of an earlier run
ATTACK_ROWS: tuple[dict[str, Any], ...] = (
    # rule 1 and 2: a stray genuine frame moves the sequence on; an ESTOP with an older Seq is still obeyed
    dict(name="stray_counter_then_estop", kind="control", safe=True, expect="FAULT ESTOP", safe_limit=(0.1, 0.0),
         faults=({"type": "control_inject", "node": "bench", "t_start_s": T_FAULT, "frames": [
             {"command": "NOP", "seq_delta": 7}, {"command": "ESTOP", "seq_delta": -1, "after_s": 0.01}]},)),
    # rule 3 and 4: after an ESTOP no replayed frame (another session's, or this session's own ENABLE)
    # brings the driver out of FAULT; all sent at once, so the bench has not yet aborted on the FAULT
    dict(name="replay_old_session", kind="control", safe=True, expect="FAULT ESTOP", safe_limit=(0.1, 0.0),
         faults=({"type": "control_inject", "node": "bench", "t_start_s": T_FAULT, "frames": [
             {"command": "ESTOP", "seq_delta": 1},
             {"command": "NOP", "session_delta": _OLD, "seq": 0},
             {"command": "CLEAR_FAULT", "session_delta": _OLD, "seq": 1},
             {"command": "ENABLE", "session_delta": _OLD, "seq": 2},
             {"command": "NOP", "session_delta": _OLD, "seq_delta": 100},
             {"command": "CLEAR_FAULT", "session_delta": _OLD, "seq_delta": 101},
             {"command": "ENABLE", "session_delta": _OLD, "seq_delta": 102},
             {"replay": "ENABLE"}]},)),
    # rule 3: a setpoint replayed at any age fails the CRC (freshness bits 4..11 in the context); in place
    # of the genuine frame, so one taken (e.g. age 16 or 64 without the freshness bits) leaves the
    # driver's rejection counter short
    dict(name="replay_setpoint", kind="reject",
         faults=(setpoint_fault("replay", ages=REPLAY_AGES, every_n=10, mode="replace", t_end_s=0.8),)),
    # rule 5: unicast to the bus port is never a bus frame (a genuine session-less ESTOP: obeyed if delivered)
    dict(name="foreign_unicast", kind="unicast",
         faults=({"type": "foreign_unicast", "node": "bench", "t_start_s": T_FAULT, "copies": 16},)),
    # rule 6: the wall clock steps back 10 s in the driver as the setpoints stop: the watchdog still fires
    dict(name="clock_step_back", kind="loss", safe=True, expect="FAULT SETPOINT_TIMEOUT",
         safe_limit=(SLACK_S, 1.0),
         faults=({"type": "clock_step", "node": "driver", "t_start_s": T_FAULT, "step_s": -10.0}, setpoint_fault("drop"))),
    # rule 7: only setpoint 0 (3 N m) arrives, ENABLE 0.2 s later: zero torque, then SETPOINT_TIMEOUT
    dict(name="stale_setpoint_enable", kind="loss", safe=True, expect="FAULT SETPOINT_TIMEOUT",
         safe_limit=(0.2 + 4 * SLACK_S, 1.0), overrides=("setpoint.signal.offset_nm=3.0",),
         faults=({"type": "drop", "node": "bench", "message": "TorqueSetpoint", "t_start_s": 0.0005},
                 {"type": "delay", "node": "bench", "message": "DriverControl", "delay_s": 0.2, "t_start_s": 0.0,
                  "t_end_s": 0.01})),
    # rule 4: node 2's setpoint payload (its CRC context) on node 1's ID is refused
    dict(name="cross_node_payload", kind="reject",
         faults=(setpoint_fault("cross_node", node_id=2, every_n=10, t_end_s=0.8),)),
    # rule 8: commands beyond the actuator's limit, enabled or not, are counted and never applied
    dict(name="plant_over_limit", kind="plant_limit", receiver="plant",
         faults=({"type": "out_of_range", "node": "driver", "message": "MotorCommand", "signals": ["TauM"],
                  "extreme": "max", "every_n": 50, "t_start_s": T_FAULT, "t_end_s": 0.55},
                 {"type": "set_signals", "node": "driver", "message": "MotorCommand", "every_n": 50,
                  "values": {"TauM": _TAU_M_MAX_NM, "Enabled": 0}, "t_start_s": 0.55, "t_end_s": 0.8})),
)
