"""Fault injection in the processes of a bench run: the child side and the log format.

A child (``motor-driver`` / ``plant-emulator``) started with ``--faults FILE --fault-log FILE`` wraps
its bus in :class:`~bench.faults.FaultyBus` (its own node's faults only, ``clock=time.time``,
``arm_on="TorqueSetpoint"``: fault times count from the first setpoint it sees, i.e. the run's
first setpoint) and writes its injections at exit as JSON lines (:func:`write_run_log`): each line is
:meth:`Injection.as_dict` plus ``t0`` (the injector's epoch, Unix seconds) and ``t_abs_s``
(``t0 + t_s``), so the bench can put every injection into the run's MCAP at its wall-clock time.
:func:`bench.faults.read_log` reads the file.
"""

from __future__ import annotations

import json
import os
import time
from typing import Any

from bench.faults.bus import FaultyBus, Injection
from bench.faults.files import load_faults_file
from bench.faults.spec import faults_for_node

__all__ = ["ARM_ON", "injection_record", "wrap_child_bus", "write_run_log"]

#: the message whose first frame starts every injector's fault clock in a bench run
ARM_ON = "TorqueSetpoint"


def wrap_child_bus(bus: Any, faults_path: str | os.PathLike[str] | None, *, node: str, codec: Any,
                   driver_node_id: int = 1) -> Any:
    """``bus`` wrapped in a FaultyBus with ``node``'s faults from ``faults_path`` (None: ``bus``)."""
    if faults_path is None:
        return bus
    faults = faults_for_node(load_faults_file(faults_path, codec), node)
    return FaultyBus(bus, faults, codec=codec, clock=time.time, node=node, arm_on=ARM_ON,
                     driver_node_id=driver_node_id)


def injection_record(inj: Injection, t0: float | None) -> dict[str, Any]:
    """One log line: the injection with its absolute time."""
    d = inj.as_dict()
    d["t0"] = t0
    d["t_abs_s"] = None if t0 is None else t0 + inj.t_s
    return d


def write_run_log(bus: Any, path: str | os.PathLike[str] | None) -> None:
    """Write ``bus``'s injections (if it is a FaultyBus) to ``path`` as JSON lines (always creates it)."""
    if path is None:
        return
    injections = getattr(bus, "injections", None) if isinstance(bus, FaultyBus) else None
    t0 = bus.t0 if isinstance(bus, FaultyBus) else None
    tmp = f"{os.fspath(path)}.tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        for inj in injections or ():
            fh.write(json.dumps(injection_record(inj, t0)) + "\n")
    os.replace(tmp, path)
