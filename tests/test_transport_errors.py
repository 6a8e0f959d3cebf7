"""Any exception a python-can backend raises becomes one clear TransportError line (issue 9, item 3).

Kvaser's backend without its vendor library raises ``NameError`` from inside python-can on open; the
bench must turn that into a one-line error naming the interface and channel, exit 3, and still
finish the run's recording.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

from bench.errors import TransportError
from bench.recording import read_recording
from bench.transport import open_bus, resolve_bus_config


def _kvaser_missing() -> bool:
    try:
        open_bus(resolve_bus_config("kvaser", "0")).close()
    except TransportError:
        return True
    return False


pytestmark = pytest.mark.skipif(not _kvaser_missing(), reason="a Kvaser library is installed here: no missing-vendor backend to test")


def test_open_of_a_backend_without_its_vendor_library_is_a_transport_error():
    with pytest.raises(TransportError, match=r"cannot open kvaser:0: NameError: .*vendor library"):
        open_bus(resolve_bus_config("kvaser", "0"))


def test_bench_run_on_it_is_one_line_exit_3_and_a_finished_recording(tmp_path):
    out = tmp_path / "k.mcap"
    p = subprocess.run([sys.executable, "-m", "bench.cli", "run", "step", "-i", "kvaser", "-c", "0", "-o", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 3, p.stderr
    assert "Traceback" not in p.stderr
    errors = [line for line in p.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "kvaser:0" in errors[0] and "NameError" in errors[0], p.stderr
    rec = read_recording(out)
    assert any(ev.get("kind") == "run_aborted" for _t, ev in rec.events)
