"""Progress on long work (issue 9, item 5): a bar on a terminal's stderr, nothing in pipes or with --json."""

from __future__ import annotations

import os
import pty
import select
import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow

RUN = [sys.executable, "-m", "bench.cli", "run", "step", "--mode", "lockstep", "--set", "duration_s=2"]


def _stderr_on_a_terminal(cmd: list[str]) -> tuple[int, str]:
    master, slave = pty.openpty()
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=slave, stdin=subprocess.DEVNULL)
    os.close(slave)
    out = b""
    while True:
        r, _, _ = select.select([master], [], [], 120)
        if not r:
            break
        try:
            chunk = os.read(master, 65536)
        except OSError:  # the child closed the terminal
            break
        if not chunk:
            break
        out += chunk
    os.close(master)
    return p.wait(timeout=120), out.decode("utf-8", "replace")


def test_a_run_on_a_terminal_shows_a_bar_with_elapsed_time(tmp_path):
    rc, err = _stderr_on_a_terminal([*RUN, "-o", str(tmp_path / "a.mcap")])
    assert rc in (0, 1), err
    assert "step lockstep" in err and "100%" in err and "0:00:0" in err, err[-2000:]


def test_no_bar_in_a_pipe_nor_with_json(tmp_path):
    p = subprocess.run([*RUN, "-o", str(tmp_path / "b.mcap")], capture_output=True, text=True, timeout=120)
    assert p.returncode in (0, 1), p.stderr
    assert "%" not in p.stderr and "━" not in p.stderr, p.stderr
    rc, err = _stderr_on_a_terminal([*RUN, "--json", "-o", str(tmp_path / "c.mcap")])
    assert rc in (0, 1) and "100%" not in err, err[-2000:]
