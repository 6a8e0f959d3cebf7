"""What a bus is, apart from opening it: :class:`BusConfig` (resolved and validated once, by
:func:`bench.transport.resolve_bus_config`) and the host-local bus's groups. No python-can here: the
transport (:mod:`bench.transport`) is the one place that imports it."""

from __future__ import annotations

import ipaddress
import secrets
from dataclasses import dataclass, field
from typing import Any

from bench.errors import ConfigError

HOST_LOCAL = "udp_multicast"
_HOST_LOCAL_NET = ipaddress.ip_network("ff11::/16")
_GROUP_PREFIX = "ff11::5ea"  # 'SEA'; the run token fills the low 32 bits
_PORT_BASE = 43200
_PORT_SPAN = 2000


@dataclass(frozen=True)
class BusConfig:
    """A resolved, validated bus configuration (hand it to :func:`bench.transport.open_bus`)."""

    interface: str
    channel: str
    bitrate: int | None = None
    fd: bool = False
    data_bitrate: int | None = None
    port: int | None = None
    extra: tuple[tuple[str, Any], ...] = field(default=())

    @property
    def host_local(self) -> bool:
        """True for the host-local multicast bus."""
        return self.interface == HOST_LOCAL

    def describe(self) -> str:
        """One line for logs and recordings."""
        s = f"{self.interface}:{self.channel}"
        if self.port is not None:
            s += f" port {self.port}"
        if self.bitrate:
            s += f" {self.bitrate} bit/s"
        if self.fd:
            s += f" FD (data {self.data_bitrate or '?'} bit/s)"
        return s

    def listen_command(self) -> str:
        """The python-can command that records this bus beside a run (``python -m can.logger ...``)."""
        args = ["python", "-m", "can.logger", "-i", self.interface, "-c", self.channel]
        if self.bitrate:
            args += ["-b", str(self.bitrate)]
        if self.fd:
            args += ["--fd"]
        if self.data_bitrate:
            args += ["--data_bitrate", str(self.data_bitrate)]
        if self.port is not None:  # python-can's bus options; hop_limit 0 keeps anything it sends on this host
            args += ["--bus-kwargs", f"port={self.port}", "hop_limit=0"]
        return " ".join(args)

    def cli_args(self) -> list[str]:
        """The options that make a child process open the same bus."""
        args = ["--interface", self.interface, "--channel", self.channel]
        if self.port is not None:
            args += ["--port", str(self.port)]
        if self.bitrate:
            args += ["--bitrate", str(self.bitrate)]
        if self.fd:
            args += ["--fd"]
        if self.data_bitrate:
            args += ["--data-bitrate", str(self.data_bitrate)]
        return args


def host_local_channel(token: int | None = None) -> tuple[str, int]:
    """A fresh interface-local group and port for one run (random unless ``token`` is given)."""
    tok = secrets.randbits(32) if token is None else token & 0xFFFFFFFF
    group = f"{_GROUP_PREFIX}:{tok >> 16:x}:{tok & 0xFFFF:x}"
    return group, _PORT_BASE + tok % _PORT_SPAN


def check_host_local(channel: str) -> None:
    """ConfigError unless ``channel`` is an interface-local (``ff11::/16``) multicast group."""
    try:
        addr = ipaddress.ip_address(channel)
    except ValueError as exc:
        raise ConfigError(f"{channel!r} is not an IPv6 multicast group", field="--channel") from exc
    if addr not in _HOST_LOCAL_NET:
        raise ConfigError(
            f"{channel} is outside ff11::/16: the host-local bus only uses interface-local groups "
            "(hop_limit=0), so its traffic never leaves this host",
            field="--channel",
        )
