"""python-can's own tools meet a bench run given the same -i/-c (issue 9, item 2).

With ``-i udp_multicast -c GROUP`` and no ``--port``, the bench uses python-can's default port, so a
real ``python -m can.logger`` started with the command the bench prints hears the run.
"""

from __future__ import annotations

import re
import subprocess
import sys

import pytest

from bench.protocol import Codec
from bench.transport import host_local_channel, python_can_default_port, resolve_bus_config
from tests.test_can_mcap import _stop as stop_logger

CODEC = Codec.load()


def test_a_given_group_without_a_port_gets_python_cans_default_port():
    group, auto_port = host_local_channel()
    cfg = resolve_bus_config("udp_multicast", group)
    assert cfg.port == python_can_default_port() == 43113
    assert resolve_bus_config("udp_multicast", group, port=auto_port).port == auto_port
    assert cfg.listen_command().endswith(f"--bus-kwargs port={cfg.port} hop_limit=0")


@pytest.mark.slow
def test_can_logger_with_the_printed_command_hears_a_lockstep_run(tmp_path):
    group, _port = host_local_channel()
    log = tmp_path / "capture.asc"
    run = [sys.executable, "-m", "bench.cli", "run", "step", "--mode", "lockstep",
           "-i", "udp_multicast", "-c", group, "-o", str(tmp_path / "run.mcap")]
    cmd = resolve_bus_config("udp_multicast", group).listen_command().split()
    assert cmd[:3] == ["python", "-m", "can.logger"]
    logger = subprocess.Popen([sys.executable, *cmd[1:], "-f", str(log)], stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True)
    try:
        line = logger.stdout.readline()  # python-can prints the bus it connected to once it listens
        assert "Connected to" in line, line
        p = subprocess.run(run, capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stderr
        printed = re.search(r"listen with: (.*)", p.stderr).group(1)
        assert printed.split() == cmd  # the run printed exactly the command used here
    finally:
        stop_logger(logger)
    ids = re.findall(r"^\s*\S+\s+\d+\s+([0-9A-Fa-f]+)\s+Rx", log.read_text(), re.M)
    heard = {int(i, 16) for i in ids}
    assert CODEC.frame_id("EncoderFeedback", 1) in heard and CODEC.frame_id("TorqueSetpoint", 1) in heard
    assert len(ids) > 500
