"""Transport seam: bus config resolution (host-local default, env, explicit options) and real buses.

Host-local buses are python-can ``udp_multicast`` on ff11:: groups with hop_limit=0 (set by open_bus);
no other group is ever opened here.
"""

from __future__ import annotations

import argparse
import ipaddress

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
