"""How the bench reads the rig's status while it decides (bench/runner/rigstream.py): a plant in the
middle of rewriting its header is running, not stopped; a lockstep rig that stops advancing ends the run.

Real files and a real child process; no timing asserted."""

from __future__ import annotations

import pytest

from bench.errors import RunError
from bench.recording.rigcapture import _BODY_AT, _SEQ, _SEQ_AT, RigCaptureWriter
from bench.runner import rigstream
from bench.runner.benchstream import LOCKSTEP_TIMEOUT_S
from bench.runner.children import Children


class _Bench:
    """What plant_stopped_recording reads of the bench: its children."""

    def __init__(self, children: Children) -> None:
        self.children = children


@pytest.fixture
def plant_child(tmp_path):
    children = Children(tmp_path)
    # a live process standing in for the plant emulator (the watch asks only whether it has exited)
    children.start("plant-emulator", ["-c", "import sys, time; time.sleep(60)"])
    yield _Bench(children)
    children.stop()


def _capture(tmp_path, loop_ns: int):
    cap = RigCaptureWriter(tmp_path / "run.rig", loop_ids=frozenset({0x11}), size_hint=1 << 16)
    cap.loop_ns, cap.tick = loop_ns, 10
    cap.commit()
    return cap


def test_a_header_being_rewritten_is_a_running_plant_not_a_stopped_one(tmp_path, plant_child):
    import time

    cap = _capture(tmp_path, time.monotonic_ns())
    path = tmp_path / "run.rig"
    assert rigstream.plant_stopped_recording(path, plant_child) is False
    # the plant descheduled in the middle of its write: the sequence number stays odd
    seq = _SEQ.unpack(cap._mm[_SEQ_AT:_BODY_AT])[0]  # noqa: SLF001 - the writer's own map of its header
    cap._mm[_SEQ_AT:_BODY_AT] = _SEQ.pack(seq + 1)  # noqa: SLF001
    assert rigstream.plant_stopped_recording(path, plant_child) is False
    cap.loop_ns = time.monotonic_ns() - 10**9  # written in full now, and its loop long past
    cap.commit()
    assert rigstream.plant_stopped_recording(path, plant_child) is True
    cap.close()


def test_a_gone_plant_has_stopped_recording(tmp_path, plant_child):
    import time

    cap = _capture(tmp_path, time.monotonic_ns())
    plant_child.children.stop()
    assert rigstream.plant_stopped_recording(tmp_path / "run.rig", plant_child) is True
    cap.close()


def test_a_lockstep_rig_that_stops_advancing_ends_the_run():
    last = rigstream._lockstep_progress(5, (0, 0.0), 1.0)  # noqa: SLF001
    assert last == (5, 1.0)
    assert rigstream._lockstep_progress(5, last, 1.0 + LOCKSTEP_TIMEOUT_S) == last  # noqa: SLF001 - at the limit
    assert rigstream._lockstep_progress(6, last, 1.0 + 2 * LOCKSTEP_TIMEOUT_S) == (6, 1.0 + 2 * LOCKSTEP_TIMEOUT_S)
    with pytest.raises(RunError, match=r"lockstep stalled at tick 5: no motor command"):
        rigstream._lockstep_progress(5, last, 1.0 + LOCKSTEP_TIMEOUT_S + 0.01)  # noqa: SLF001
