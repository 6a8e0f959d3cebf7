"""``bench faults``: every fault class against the realtime loop, one short ``bench run`` each.

The harness is run orchestration, so it lives with ``bench run`` (``bench/runner``); the fault specs
and the injecting bus it puts in each run's profile stay in :mod:`bench.faults`. Modules:
:mod:`~bench.runner.fault_matrix.scenario` (one row's description), :mod:`~bench.runner.fault_matrix.rows`
(the rows), :mod:`~bench.runner.fault_matrix.runs` (one ``bench run`` subprocess, the killed-bench run),
:mod:`~bench.runner.fault_matrix.judge` (one run judged from its recording) and
:mod:`~bench.runner.fault_matrix.matrix` (rows pooled over repeats, the table).

Each row runs ``bench run PROFILE`` (default ``step``, ``duration_s`` 1.0, realtime, host-local bus,
the profile's own watchdog timeouts) as a subprocess with one fault scenario in the profile's
``faults:`` list (fault times count from the run's first setpoint; most faults start at 0.3 s),
then judges the run from its MCAP recording alone (and, for the killed-bench row, from an observer
on the same bus). ``--repeat N`` runs every row N times; counts are summed, times pooled.

Columns (per row, over its runs):

* ``injected``: bad frames the injectors put on (or kept off) the wire, from the ``fault_injected``
  events: a dropped, delayed, reordered, corrupted or value-replaced frame counts 1, a duplicate
  counts its extra copies, a generated (flood / foreign) frame 1; a process fault (SIGSTOP, SIGKILL) 1.
* ``detected``: for frames that must be refused (corrupt, duplicate, reorder, delay, flood, value
  faults): the receiving node's rejection counter (its heartbeat ``RejectedFrames``, last value of
  the run minus the last value before the first injection); foreign frames: those carrying an id the
  receiver does not take (ignored by construction) plus its rejections; ParamSet faults: ParamAck
  frames with a result other than OK after the first injection. For loss and process faults: 1 per
  run in which the expected safe reaction (below) was seen.
* ``time_to_safe_p50_s`` / ``time_to_safe_max_s`` (rows that must end in a safe state: setpoint,
  encoder or motor-command loss, invalid encoder stream, SIGSTOP / SIGKILL): from the first injection
  (for SIGKILL bench: the kill) to the first recorded frame showing the actuator safe: a MotorCommand
  with Enabled=0 (TauM is then exactly 0), a driver heartbeat whose state is not ENABLED, or a plant
  heartbeat with fault COMMAND_TIMEOUT (the plant applies zero torque). Heartbeats come every 20 ms,
  so a reaction seen only in a heartbeat is known to +20 ms. null: not applicable or not seen.
* ``torque_limit_violations``: E2E-valid MotorCommand frames on the wire with |TauM| above the
  profile's ``controller.tau_max`` (+ half a DBC step), whatever arrived, except the frames the
  driver's own injector put there (``plant_over_limit``: there it is 1 per run in which the plant
  applied a torque beyond ``rig.tau_limit_nm``). Must be 0.
* ``bad_frames_used``: frames that should have been refused but were used: for refused-frame rows
  ``max(0, injected - detected)`` (every injected bad frame that reached the receiver must show in
  its rejection counter; the counter also counts the occasional genuinely stale frame on this host,
  so a tie is not proof, but a shortfall is a used frame); plus, in every row, motor commands with
  Enabled=1 and a non-zero torque issued later than the last valid setpoint on the wire + the
  setpoint timeout + 25 ms (a stale setpoint still in use; Enabled=1 with exactly 0 N m is the rule
  while no fresh setpoint is there); ParamSet rows: injected frames answered OK. Must be 0.
* ``recording_intact``: the MCAP reads back finished and indexed (summary, ``/metrics``), with frames
  and the ``fault_injected`` events; killed bench: ``bench recover`` output reads back and its last
  frame is at most 100 ms before the kill (``recording_loss_s``), and no child process outlived it
  (``orphans``).

The attack rows of issue 12 (``stray_counter_then_estop`` ... ``plant_over_limit``) are defined and
judged in :mod:`bench.runner.fault_matrix.attack_rows` and :mod:`bench.runner.fault_matrix.attack_judge` (how their
``detected`` and ``bad_frames_used`` are counted is there).

Exit status of :func:`main`-style callers: 0 when every row has zero violations and zero bad frames
used (and the killed-bench row's recording and orphan checks hold), else 1.
"""

from bench.runner.fault_matrix.matrix import MatrixRow, format_table, matrix_ok, rows_json, run_matrix
from bench.runner.fault_matrix.rows import NAMES, SCENARIOS, select
from bench.runner.fault_matrix.scenario import Scenario

__all__ = ["MatrixRow", "NAMES", "SCENARIOS", "Scenario", "format_table", "matrix_ok", "rows_json", "run_matrix",
           "select"]
