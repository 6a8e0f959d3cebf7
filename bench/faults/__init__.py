"""Fault injection: fault specs (from a profile's ``faults:`` list, a JSON file or Python) and
:class:`FaultyBus`, the injector that wraps one node's bus.

Public API::

    parse_faults(ctx, "faults", data) / check_faults(list) -> tuple[Fault, ...]   # validated
    load_faults_file(path) / dump_faults_file(faults, path)                     # JSON for a child
    faults_for_node(faults, "driver")  /  process_faults(faults)                 # split the list
    FaultyBus(inner, faults, codec=..., clock=..., t0=..., log=..., node=..., arm_on=...)
    Injection (one logged event), read_log(path)

The orchestrator executes :class:`ProcessFault` (SIGSTOP / SIGCONT / SIGKILL); the bus does the rest.
"""

from bench.faults.bus import FaultyBus, Injection, read_log
from bench.faults.files import dump_faults_file, load_faults_file
from bench.faults.parse import check_faults, parse_fault, parse_faults
from bench.faults.spec import (
    CORRUPT_HOW,
    EXTREMES,
    FAULT_TYPES,
    FRAME_TYPES,
    GENERATOR_TYPES,
    NODES,
    NONFINITE_VALUES,
    PROCESS_TYPES,
    VALUE_TYPES,
    Corrupt,
    Delay,
    Drop,
    Duplicate,
    Fault,
    Flood,
    Foreign,
    FrameFault,
    NonFinite,
    OutOfRange,
    ProcessFault,
    Reorder,
    fault_to_dict,
    faults_for_node,
    faults_to_list,
    process_faults,
)

__all__ = [
    "CORRUPT_HOW", "EXTREMES", "FAULT_TYPES", "FRAME_TYPES", "GENERATOR_TYPES", "NODES",
    "NONFINITE_VALUES", "PROCESS_TYPES", "VALUE_TYPES",
    "Corrupt", "Delay", "Drop", "Duplicate", "Fault", "FaultyBus", "Flood", "Foreign", "FrameFault",
    "Injection", "NonFinite", "OutOfRange", "ProcessFault", "Reorder",
    "check_faults", "dump_faults_file", "fault_to_dict", "faults_for_node", "faults_to_list",
    "load_faults_file", "parse_fault", "parse_faults", "process_faults", "read_log",
]
