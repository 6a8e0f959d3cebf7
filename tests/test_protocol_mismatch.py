"""A node speaking another protocol, or a recording made with another DBC (issue 4, section 3).

- A driver whose heartbeats carry another ProtocolVersion is refused at start: ``bench run --attach``
  aborts with a message naming the protocol versions, and the driver is never sent ENABLE.
- A node sending undecodable (but CRC-valid) frames does not crash the bench: the run ends with a
  clear abort and a finished recording.
- A recording made with a different DBC is re-judged with its own DBC; a broken DBC is refused with a
  ProtocolError naming where it came from.

The fake driver is a thread with its own host-local bus on the run's resolved config.
"""

from __future__ import annotations

import re
import threading
from pathlib import Path

import pytest
from typer.testing import CliRunner

from bench.cli import app
from bench.errors import ProtocolError, RecordingError
from bench.profiles import load_profile
from bench.protocol import Codec, frames
from bench.recording import read_recording
from bench.report.judge import DBC_ATTACHMENT, PROFILE_ATTACHMENT, judge_recording
from bench.runner.run import RunOptions, run_on_bus
from bench.recording.metadata import recording_metadata
from bench.sim.offline import simulate
from bench.transport import open_bus, resolve_bus_config

CODEC = Codec.load()
NODE = 1
ID_CTL = CODEC.frame_id("DriverControl", NODE)
ID_PARAM = CODEC.frame_id("ParamSet", NODE)


class FakeDriver(threading.Thread):
    """A 'driver' on the bus: sends heartbeats every 20 ms (built by ``make_heartbeat``), records
    every frame it hears."""

    def __init__(self, cfg, make_heartbeat, extra=()) -> None:
        super().__init__(daemon=True)
        self.bus = open_bus(cfg)  # opened before the run starts: its heartbeats are on the bus
        self.make_heartbeat = make_heartbeat
        self.extra = list(extra)
        self.heard: list[tuple[int, bytes]] = []
        self.sent = 0
        self.stop = threading.Event()
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            ctr = 0
            while not self.stop.is_set():
                self.bus.send(*self.make_heartbeat(ctr))
                for fr in self.extra:
                    self.bus.send(*fr)
                ctr = (ctr + 1) % 16
                self.sent += 1
                fr = self.bus.recv(0.02)  # the heartbeat period; also listens
                while fr is not None:
                    self.heard.append((fr.arbitration_id, fr.data))
                    self._grant(fr)
                    fr = self.bus.recv(0.0)
        except BaseException as exc:  # noqa: BLE001 - reported by the test
            self.error = exc
        finally:
            self.bus.close()

    def _grant(self, fr) -> None:
        """Answer OPEN_SESSION as a driver does (so the bench goes on to its ParamSets)."""
        if fr.arbitration_id != ID_CTL or len(fr.data) != 8:
            return
        ctl = frames.parse_driver_control(CODEC, fr.data)
        if ctl.command == "OPEN_SESSION":
            self.bus.send(*frames.session_grant(CODEC, 0x0101, ctl.session, 0))

    def __enter__(self) -> FakeDriver:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self.join(5.0)
        assert not self.is_alive()


def _controls(frames_: list[tuple[int, bytes]]) -> list[str]:
    return [frames.parse_driver_control(CODEC, d).command for fid, d in frames_ if fid == ID_CTL]


def _recorded(path: Path) -> list[tuple[int, bytes]]:
    return [(f.arbitration_id, f.data) for f in read_recording(path).frames]


@pytest.mark.parametrize("delta", [1, -1])
def test_driver_with_other_protocol_version_is_refused_and_never_enabled(tmp_path, delta):
    version = CODEC.protocol_version + delta
    cfg = resolve_bus_config()
    prof = load_profile("step", ["duration_s=0.2"])
    out = tmp_path / "mismatch.mcap"

    def hb(ctr: int):
        return frames.heartbeat(CODEC, NODE, "DISABLED", "NONE", ctr, protocol_version=version)

    with FakeDriver(cfg, hb) as fake:
        outcome = run_on_bus(prof, RunOptions(bus=cfg, output=out, attach=True, startup_timeout_s=10.0))
    assert fake.error is None, fake.error
    assert fake.sent > 0
    assert outcome.aborted is not None
    msg = outcome.aborted
    assert "protocol version" in msg and str(version) in msg and str(CODEC.protocol_version) in msg, msg
    assert "driver" in msg and "refus" in msg, msg
    # the recording is finished, holds the driver's heartbeats and the abort, and no ENABLE
    rec = read_recording(out)
    assert any(ev.get("kind") == "run_aborted" for _t, ev in rec.events)
    recorded = _recorded(out)
    hbs = [frames.parse_heartbeat(CODEC, d) for fid, d in recorded if fid == CODEC.frame_id("Heartbeat", NODE)]
    assert hbs and all(h.protocol_version == version for h in hbs)
    assert "ENABLE" not in _controls(recorded)
    assert "ENABLE" not in _controls(fake.heard)
    # refused before configuring: no parameter was written to a driver of another protocol
    assert not any(fid == ID_PARAM for fid, _d in recorded + fake.heard)


def test_driver_with_same_protocol_version_gets_configured(tmp_path):
    """Control for the test above: the same fake with the right version is talked to (ParamSet sent)."""
    cfg = resolve_bus_config()
    prof = load_profile("step", ["duration_s=0.2"])
    out = tmp_path / "same.mcap"

    def hb(ctr: int):
        return frames.heartbeat(CODEC, NODE, "DISABLED", "NONE", ctr)

    with FakeDriver(cfg, hb) as fake:  # never answers a ParamSet: the run aborts waiting for the ack
        outcome = run_on_bus(prof, RunOptions(bus=cfg, output=out, attach=True, startup_timeout_s=10.0,
                                              reply_timeout_s=0.3))
    assert fake.error is None
    assert outcome.aborted is not None and "ParamAck" in outcome.aborted, outcome.aborted
    assert "protocol version" not in outcome.aborted
    assert any(fid == ID_PARAM for fid, _d in _recorded(out))


def _forge(name: str, node_id: int, body7: bytes) -> tuple[int, bytes]:
    data = b"\x00" + body7
    return CODEC.frame_id(name, node_id), bytes((CODEC.compute_crc(name, data),)) + body7


def _bad_state_heartbeat(ctr: int):  # valid CRC and protocol version, State raw 7 (not in the value table)
    return _forge("Heartbeat", NODE, bytes([0x70 | ctr, 0, CODEC.protocol_version, 0, 0, 0, 0]))


def _good_heartbeat(ctr: int):
    return frames.heartbeat(CODEC, NODE, "DISABLED", "NONE", ctr)


_BAD_ACK = (CODEC.frame_id("ParamAck", NODE), b"\x01\x02")


@pytest.mark.parametrize("make_hb, extra, bad_id, parse, waited_for", [
    pytest.param(_bad_state_heartbeat, [], CODEC.frame_id("Heartbeat", NODE), frames.parse_heartbeat,
                 "no heartbeat from driver within 1 s", id="heartbeat-state-outside-value-table"),
    pytest.param(_good_heartbeat, [_BAD_ACK], _BAD_ACK[0], frames.parse_param_ack, "no ParamAck for ",
                 id="paramack-wrong-length"),
])
def test_undecodable_frames_are_recorded_never_used(tmp_path, make_hb, extra, bad_id, parse, waited_for):
    """CRC-valid frames the DBC cannot decode are recorded and ignored: the bench goes on waiting for a
    usable answer and aborts on that wait's own timeout (not on a decode error), recording finished."""
    cfg = resolve_bus_config()
    prof = load_profile("step", ["duration_s=0.2"])
    out = tmp_path / "garbage.mcap"
    with FakeDriver(cfg, make_hb, extra=extra) as fake:
        outcome = run_on_bus(prof, RunOptions(bus=cfg, output=out, attach=True, startup_timeout_s=1.0,
                                              reply_timeout_s=0.3))
    assert fake.error is None
    assert outcome.aborted is not None and outcome.aborted.startswith(waited_for), outcome.aborted
    rec = read_recording(out)
    assert any(ev.get("kind") == "run_aborted" for _t, ev in rec.events)
    bad = [f.data for f in rec.frames if f.arbitration_id == bad_id]
    assert len(bad) >= 2  # heard (more than once) while it waited
    with pytest.raises(ProtocolError):  # and really undecodable
        parse(CODEC, bad[0])


# ------------------------------------------------------------------ DBC mismatch
def _other_dbc() -> str:
    """The repo DBC with PlantTruth moved to another ID (message class 0x12) and another version string."""
    text = CODEC.dbc_text
    old = CODEC.spec("PlantTruth").frame_id
    new = (0x12 << 4) | 1
    assert new not in {s.frame_id for s in CODEC.messages.values()}
    text = re.sub(rf"\b{old}\b", str(new), text)
    text = text.replace('VERSION "sea_bench protocol 2"', 'VERSION "sea_bench protocol 2 (moved truth)"')
    assert text != CODEC.dbc_text
    return text


def test_recording_with_other_dbc_is_judged_with_its_own_dbc(tmp_path):
    other = Codec.from_string(_other_dbc(), source="other.dbc")
    moved = other.frame_id("PlantTruth")
    assert moved != CODEC.frame_id("PlantTruth")
    prof = load_profile("step", ["duration_s=0.1"])
    path = tmp_path / "other_dbc.mcap"
    sim = simulate(prof, path, codec=other)
    rec = read_recording(path)
    assert rec.attachments[DBC_ATTACHMENT].decode() == other.dbc_text
    ids = {f.arbitration_id for f in rec.frames}
    assert moved in ids and CODEC.frame_id("PlantTruth") not in ids
    with pytest.raises(ProtocolError):  # the repo's DBC does not know the truth frames of this run
        CODEC.identify(moved)
    again = judge_recording(path)
    assert again.metrics["samples"] > 0
    for key, val in sim.report.metrics.items():
        if isinstance(val, (int, float)):
            assert again.metrics[key] == pytest.approx(val, nan_ok=True), key
    assert again.passed == sim.report.passed
    # and through the CLI
    res = CliRunner().invoke(app, ["report", str(path), "--json"])
    assert res.exit_code in (0, 1), res.output
    assert res.exit_code == (0 if sim.report.passed else 1)


@pytest.mark.parametrize("text", ["this is not a DBC", 'VERSION "x"\nBO_ 17 Broken: 8 PLANT\n SG_ X : 0|99@1+ (1,0) [0|1] "" A\n',
                                  CODEC.dbc_text.replace('BA_ "ProtocolVersion" 2;', "")])
def test_broken_dbc_text_is_refused_naming_its_source(text):
    with pytest.raises(ProtocolError) as err:
        Codec.from_string(text, source="/some/where/broken.dbc")
    assert "/some/where/broken.dbc" in str(err.value)


def _recording_with_attachments(path: Path, dbc: bytes) -> None:
    from bench.recording.writer import RunWriter

    prof = load_profile("step", ["duration_s=0.05"])
    meta, att = recording_metadata(prof, CODEC, mode="offline", transport="in-process")
    att = {PROFILE_ATTACHMENT: att[PROFILE_ATTACHMENT], DBC_ATTACHMENT: ("text/plain", dbc)}
    w = RunWriter(path, codec=CODEC, metadata=meta, attachments=att)
    w.close()


def test_recording_with_broken_dbc_is_refused_naming_the_recording(tmp_path):
    path = tmp_path / "broken_dbc.mcap"
    _recording_with_attachments(path, b"this is not a DBC")
    with pytest.raises(ProtocolError) as err:
        judge_recording(path)
    assert str(path) in str(err.value)


def test_recording_with_non_utf8_dbc_is_refused_with_a_bench_error(tmp_path):
    path = tmp_path / "binary_dbc.mcap"
    _recording_with_attachments(path, b"\xff\xfe\x00garbage")
    with pytest.raises((ProtocolError, RecordingError)):
        judge_recording(path)
