"""Live view (issue 9, item 4): a real WebSocket client speaking the Foxglove protocol subscribes to
a running `bench run --live-at` and receives messages it can decode."""

from __future__ import annotations

import asyncio
import json
import socket
import struct
import subprocess
import sys
import time

import pytest

from bench.live import parse_address

websockets = pytest.importorskip("websockets")
pytest.importorskip("foxglove")

SUBPROTOCOL = "foxglove.sdk.v1"  # what foxglove-sdk serves (the successor of foxglove.websocket.v1)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_parse_address():
    assert parse_address(None) == ("127.0.0.1", 8765)
    assert parse_address("9000") == ("127.0.0.1", 9000)
    assert parse_address("0.0.0.0:9001") == ("0.0.0.0", 9001)
    assert parse_address("[::1]:9002") == ("::1", 9002)


async def _watch(port: int, topics: tuple[str, ...], want: int, deadline: float) -> dict[str, list[dict]]:
    got: dict[str, list[dict]] = {t: [] for t in topics}
    while True:  # the server comes up once the bench has started: connect when it accepts
        try:
            ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL])
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.05)
    async with ws:
        by_id: dict[int, str] = {}
        sub: dict[int, str] = {}
        while any(len(v) < want for v in got.values()) and time.monotonic() < deadline:
            try:
                raw = await asyncio.wait_for(ws.recv(), timeout=max(0.1, deadline - time.monotonic()))
            except (asyncio.TimeoutError, websockets.ConnectionClosed):
                break
            if isinstance(raw, str):
                msg = json.loads(raw)
                if msg.get("op") == "advertise":
                    new = []
                    for ch in msg["channels"]:
                        by_id[ch["id"]] = ch["topic"]
                        if ch["topic"] in topics and ch["id"] not in sub.values():
                            sid = len(sub) + 1
                            sub[sid] = ch["topic"]
                            new.append({"id": sid, "channelId": ch["id"]})
                    if new:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                continue
            if raw[0] == 0x01:  # message data: opcode, subscription id, log time, payload
                sid, _t = struct.unpack_from("<IQ", raw, 1)
                got[sub[sid]].append(json.loads(raw[13:]))
    return got


@pytest.mark.slow
def test_a_foxglove_client_receives_the_run_live(tmp_path):
    port = _free_port()
    cmd = [sys.executable, "-m", "bench.cli", "run", "sine", "--mode", "lockstep", "--set", "duration_s=3",
           "--live-at", f"127.0.0.1:{port}", "-o", str(tmp_path / "live.mcap")]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        got = asyncio.run(_watch(port, ("/bench/live", "/can/TorqueSetpoint"), 5, time.monotonic() + 60))
    finally:
        _out, err = proc.communicate(timeout=120)
    assert proc.returncode in (0, 1), err
    live, sp = got["/bench/live"], got["/can/TorqueSetpoint"]
    assert len(live) >= 5 and len(sp) >= 5, (len(live), len(sp))
    assert any("tau_d_nm" in m and "error_nm" in m for m in live)
    assert all(set(m) >= {"TauD", "node_id"} for m in sp)
    tau = [m["TauD"] for m in sp]
    assert len(set(tau)) > 1 and max(abs(t) for t in tau) <= 32.767  # a moving sine, decoded


@pytest.mark.slow
def test_a_realtime_run_watched_live_is_sequenced_by_the_rig_and_the_view_reads_its_capture(tmp_path):
    """--live no longer puts the bench back on the bus: the plant sends the setpoints and records, and
    the live view is fed from the blocks it closed (a moving tau_d and the error reach the client)."""
    from bench.recording import read_recording

    port = _free_port()
    out = tmp_path / "live-rt.mcap"
    cmd = [sys.executable, "-m", "bench.cli", "run", "sine", "--set", "duration_s=3", "--retries", "0",
           "--live-at", f"127.0.0.1:{port}", "-o", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        got = asyncio.run(_watch(port, ("/bench/live",), 10_000, time.monotonic() + 60))  # until the run ends
    finally:
        _out, err = proc.communicate(timeout=120)
    assert proc.returncode in (0, 1, 4), err  # PASS, FAIL or INVALID (a host that broke real time)
    kinds = {ev.get("kind") for _t, ev in read_recording(out).events}
    assert "rig_capture_imported" in kinds  # the rig sequenced and recorded the run
    moving = [m for m in got["/bench/live"] if "tau_d_nm" in m and "error_nm" in m]
    assert len(moving) >= 3 and len({m["tau_d_nm"] for m in moving}) > 1, got["/bench/live"][:3]


# ------------------------------------------------------------------ the shipped layout and the recordings
def test_the_shipped_layout_is_current():
    from pathlib import Path

    from bench.live import LAYOUT_PATH, layout_json

    repo = Path(__file__).resolve().parents[1]
    assert (repo / LAYOUT_PATH).read_text() == layout_json(), "regenerate: python -c 'from bench.live import ...'"


def test_recordings_are_valid_mcap_with_plottable_json_topics_the_layout_finds(tmp_path):
    """Every channel is JSON with a JSON Schema (what Foxglove plots), the file reads back with CRC
    checks, and every path of the layout but the live-only one names a field the recording has."""
    import re

    from mcap.reader import make_reader

    from bench.live import LAYOUT_PATH, LIVE_TOPIC
    from bench.profiles import load_profile
    from bench.sim.offline import simulate

    out = tmp_path / "run.mcap"
    simulate(load_profile("step"), out)
    fields: dict[str, set[str]] = {}
    with out.open("rb") as fh:
        reader = make_reader(fh, validate_crcs=True)
        summary = reader.get_summary()
        for ch in summary.channels.values():
            assert ch.message_encoding == "json", ch.topic
            assert summary.schemas[ch.schema_id].encoding == "jsonschema", ch.topic
        for _s, ch, msg in reader.iter_messages():
            fields.setdefault(ch.topic, set()).update(json.loads(msg.data))
    from pathlib import Path

    layout = (Path(__file__).resolve().parents[1] / LAYOUT_PATH).read_text()
    paths = re.findall(r'"value": "([^"]+)"', layout)
    assert len(paths) >= 6
    for p in paths:
        topic, field = re.match(r"(/[^{.]+)(?:\{[^}]*\})?\.(\w+)$", p).groups()
        if topic == LIVE_TOPIC:
            continue
        assert field in fields.get(topic, set()), (p, sorted(fields.get(topic, ())))
