"""Transport seam: bus config resolution (host-local default, env, explicit options) and real buses.

Host-local buses are python-can ``udp_multicast`` on ff11:: groups with hop_limit=0 (set by open_bus);
no other group is ever opened here.
"""

from __future__ import annotations

import argparse
import ipaddress
import select
import socket
import time

import can
import pytest

from bench.errors import ConfigError
from bench.protocol import Codec, frames
from bench.transport import HOST_LOCAL, BusConfig, host_local_channel, open_bus, resolve_bus_config

CODEC = Codec.load()
FF11 = ipaddress.ip_network("ff11::/16")


@pytest.fixture(autouse=True)
def clean_can_env(monkeypatch, tmp_path):
    """No python-can config from the developer's environment or home directory."""
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.chdir(tmp_path)


# ------------------------------------------------------------------ resolution
def test_default_is_host_local_ff11_group_with_port():
    c = resolve_bus_config()
    assert c.interface == HOST_LOCAL == "udp_multicast" and c.host_local
    assert ipaddress.ip_address(c.channel) in FF11
    assert isinstance(c.port, int) and 1024 <= c.port <= 65535
    assert c.bitrate is None and c.fd is False


def test_two_resolutions_give_different_groups():
    a, b = resolve_bus_config(), resolve_bus_config()
    assert a.channel != b.channel


def test_host_local_channel_is_deterministic_for_a_token():
    assert host_local_channel(0x1234ABCD) == host_local_channel(0x1234ABCD)
    g, port = host_local_channel(7)
    assert ipaddress.ip_address(g) in FF11 and 1024 <= port <= 65535


@pytest.mark.parametrize("group", ["ff02::1", "239.1.1.1", "ff15::1", "ff12::5ea:1", "not-an-address"])
def test_host_local_refuses_groups_outside_ff11(group):
    with pytest.raises(ConfigError) as info:
        resolve_bus_config(interface="udp_multicast", channel=group)
    assert info.value.field == "--channel"
    with pytest.raises(ConfigError):
        resolve_bus_config(channel=group)  # the default interface is host-local too


def test_open_bus_refuses_a_non_ff11_config_built_by_hand():
    bad = BusConfig(interface=HOST_LOCAL, channel="ff02::1", port=43210)
    with pytest.raises(ConfigError):
        open_bus(bad)


def test_port_out_of_range_refused():
    with pytest.raises(ConfigError):
        resolve_bus_config(channel="ff11::5ea:1:1", port=80)


def test_environment_is_honoured(monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "bench_env_chan")
    monkeypatch.setenv("CAN_BITRATE", "500000")
    c = resolve_bus_config()
    assert (c.interface, c.channel, c.bitrate, c.port) == ("virtual", "bench_env_chan", 500000, None)
    assert not c.host_local


def test_environment_host_local_group_is_checked(monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "udp_multicast")
    monkeypatch.setenv("CAN_CHANNEL", "ff02::1")
    with pytest.raises(ConfigError):
        resolve_bus_config()
    monkeypatch.setenv("CAN_CHANNEL", "ff11::5ea:77:1")
    assert resolve_bus_config().channel == "ff11::5ea:77:1"


def test_explicit_options_win_over_environment(monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "from_env")
    monkeypatch.setenv("CAN_BITRATE", "250000")
    c = resolve_bus_config(interface="virtual", channel="from_cli", bitrate=1000000)
    assert (c.channel, c.bitrate) == ("from_cli", 1000000)
    c = resolve_bus_config(channel="from_cli2")
    assert (c.interface, c.channel) == ("virtual", "from_cli2")


def test_unknown_interface_and_missing_channel_are_config_errors():
    with pytest.raises(ConfigError):
        resolve_bus_config(interface="no_such_can_interface", channel="x")
    with pytest.raises(ConfigError):
        resolve_bus_config(interface="socketcan")  # needs a channel
    with pytest.raises(ConfigError):
        resolve_bus_config(interface="virtual", channel="x", bitrate=-5)


# ------------------------------------------------------------------ cli_args round trip
def _parse(args: list[str]) -> dict:
    p = argparse.ArgumentParser()
    p.add_argument("--interface")
    p.add_argument("--channel")
    p.add_argument("--port", type=int)
    p.add_argument("--bitrate", type=int)
    p.add_argument("--fd", action="store_true", default=None)
    p.add_argument("--data-bitrate", type=int, dest="data_bitrate")
    return vars(p.parse_args(args))


@pytest.mark.parametrize("kw", [
    {},
    {"interface": "virtual", "channel": "vc", "bitrate": 500000},
    {"interface": "virtual", "channel": "vc", "bitrate": 1000000, "fd": True, "data_bitrate": 4000000},
    {"channel": "ff11::5ea:12:34", "port": 50000},
])
def test_cli_args_round_trip(kw):
    c = resolve_bus_config(**kw)
    again = resolve_bus_config(**_parse(c.cli_args()))
    assert again == c
    assert "--port" in c.cli_args() if c.host_local else "--port" not in c.cli_args()


# ------------------------------------------------------------------ real buses
def _enc_frame(n: int = 3):
    return frames.encoder_feedback(CODEC, n, 1234, 5678, n % 16)


def test_two_host_local_buses_in_one_process_exchange_frames():
    cfg = resolve_bus_config()
    other_cfg = resolve_bus_config()
    while other_cfg.port == cfg.port:  # (1 in 2000) see the same-port test below for why this matters
        other_cfg = resolve_bus_config()
    fid, data = _enc_frame()
    with open_bus(cfg) as tx, open_bus(cfg) as rx, open_bus(other_cfg) as other:
        tx.send(fid, data)
        got = rx.recv(5.0)
        assert got is not None
        assert (got.arbitration_id, got.data) == (fid, data)
        assert frames.parse_encoder_feedback(CODEC, got.data).seq == 3
        assert other.recv(0.3) is None  # another run's group and port: never heard


def test_different_groups_on_the_same_port_do_not_hear_each_other():
    a = resolve_bus_config(channel=host_local_channel(1)[0])
    b = resolve_bus_config(channel=host_local_channel(2)[0])
    assert a.channel != b.channel
    fid, data = _enc_frame()
    with open_bus(a) as tx, open_bus(a) as rx, open_bus(b) as other:
        tx.send(fid, data)
        assert rx.recv(5.0) is not None  # the frame was on the wire
        assert other.recv(0.3) is None


def test_virtual_interface_buses_exchange_frames():
    cfg = resolve_bus_config(interface="virtual", channel="sea_bench_test_virtual")
    fid, data = _enc_frame(9)
    with open_bus(cfg) as tx, open_bus(cfg) as rx:
        tx.send(fid, data)
        got = rx.recv(2.0)
        assert got is not None and (got.arbitration_id, got.data) == (fid, data)
        assert tx.recv(0.05) is None  # virtual does not echo to the sender by default


# ------------------------------------------------------------------ only the group is heard (issue 12, item 4)
def _python_can_datagram(fid: int, data: bytes) -> bytes:
    """A datagram in python-can's udp_multicast wire format, packed by python-can's own sender code."""
    from can.interfaces.udp_multicast.utils import pack_message

    return pack_message(can.Message(arbitration_id=fid, data=data, is_extended_id=False, is_fd=False))


def _unicast(port: int, blob: bytes) -> None:
    """Send ``blob`` by unicast to ``port`` on 127.0.0.1 and on ::1 (loopback only)."""
    for family, addr in ((socket.AF_INET, "127.0.0.1"), (socket.AF_INET6, "::1")):
        with socket.socket(family, socket.SOCK_DGRAM) as s:
            s.sendto(blob, (addr, port))


@pytest.mark.parametrize("path", ["recv", "drain"])
def test_host_local_bus_ignores_unicast_to_its_port(path):
    """A python-can-format ENABLE sent by unicast to the bus port (loopback v4 and v6) is never delivered;
    a genuine frame sent on the group right after it is (the positive control the test waits for)."""
    cfg = resolve_bus_config()
    forged = frames.driver_control(CODEC, "ENABLE", 1, node_id=1)
    genuine = _enc_frame(5)
    # one socket on the port (receive_own: the bus hears its own group frame): with two, SO_REUSEPORT
    # would hand each unicast datagram to only one of them
    with open_bus(cfg, receive_own=True) as bus:
        _unicast(cfg.port, _python_can_datagram(*forged))
        bus.send(*genuine)
        got = []
        deadline = time.monotonic() + 5.0
        while genuine not in got and time.monotonic() < deadline:
            if path == "recv":
                fr = bus.recv(0.5)
                got += [] if fr is None else [(fr.arbitration_id, fr.data)]
            else:
                select.select([bus._raw], [], [], 0.5)
                got += [(fr.arbitration_id, fr.data) for fr in bus.drain()]
        assert genuine in got, "the genuine group frame never arrived (positive control)"
        assert forged not in got, "a unicast datagram to the bus port was delivered as a bus frame"
        assert got == [genuine]
        assert bus.foreign_datagrams == 2  # the IPv4 and the IPv6 one, counted and dropped


def test_host_local_bus_still_drops_its_own_echoes():
    cfg = resolve_bus_config()
    a_fid, a_data = _enc_frame(1)
    b_fid, b_data = _enc_frame(2)
    with open_bus(cfg) as tx, open_bus(cfg) as rx:
        tx.send(a_fid, a_data)
        got = rx.recv(5.0)
        assert got is not None and (got.arbitration_id, got.data) == (a_fid, a_data)
        # the echo reached tx in the same delivery as rx's copy: recv() drops it and finds nothing else
        assert tx.recv(0.0) is None
        tx.send(b_fid, b_data)
        got = rx.recv(5.0)
        assert got is not None and (got.arbitration_id, got.data) == (b_fid, b_data)
        assert tx.drain() == []
        assert tx.foreign_datagrams == 0 and rx.foreign_datagrams == 0


@pytest.mark.parametrize("kind", ["host-local", "virtual"])
def test_frames_carry_a_monotonic_receive_time(kind, monkeypatch):
    """``received_mono_s`` is on ``time.monotonic`` between send and receive, even when the wall clock
    steps back 10 s while the frame waits (a step back is no queueing time, never a time in the future)."""
    cfg = resolve_bus_config() if kind == "host-local" else resolve_bus_config("virtual", "sea_bench_test_mono")
    fid, data = _enc_frame(4)
    real_time = time.time
    with open_bus(cfg) as tx, open_bus(cfg) as rx:
        wall_before, before = real_time(), time.monotonic()
        tx.send(fid, data)
        monkeypatch.setattr(time, "time", lambda: real_time() - 10.0)
        got = rx.recv(5.0)
        after, wall_after = time.monotonic(), real_time()
    assert got is not None and (got.arbitration_id, got.data) == (fid, data)
    assert before <= got.received_mono_s <= after
    assert wall_before <= got.timestamp_s <= wall_after  # the wall stamp stays the wall stamp (recordings)


# ------------------------------------------------------------------ the host-local send path
@pytest.mark.parametrize("length", [0, 1, 5, 8])
def test_the_host_local_datagram_is_python_cans_own_bytes(length):
    """The bus packs its datagrams itself (the loops' send path): byte for byte what python-can's
    ``pack_message`` makes of the same ``can.Message``, classic and FD."""
    from can.interfaces.udp_multicast.utils import pack_message

    from bench.transport import udp_datagram

    for fid in (0x000, 0x011, 0x7FF):
        data = bytes(range(length))
        assert udp_datagram(fid, data) == _python_can_datagram(fid, data)
    for n in (12, 16, 64):
        data = bytes(range(n))
        msg = can.Message(arbitration_id=0x123, data=data, is_extended_id=False, is_fd=True)
        assert udp_datagram(0x123, data, True) == pack_message(msg)


def test_a_plain_python_can_bus_hears_what_the_host_local_bus_sends():
    """A python-can node (can.logger, a user's script) on the run's group decodes every field."""
    cfg = resolve_bus_config()
    fid, data = _enc_frame(7)
    with can.Bus(interface="udp_multicast", channel=cfg.channel, port=cfg.port, hop_limit=0) as plain, \
            open_bus(cfg) as tx:
        tx.send(fid, data)
        msg = plain.recv(5.0)
    assert msg is not None
    assert (msg.arbitration_id, bytes(msg.data), msg.dlc) == (fid, data, len(data))
    assert not (msg.is_extended_id or msg.is_fd or msg.is_remote_frame or msg.is_error_frame)
