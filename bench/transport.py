"""Transport: the one place that imports python-can.

A :class:`BusConfig` (:mod:`bench.busconfig`) is resolved once from CLI options, python-can's config
files and ``CAN_*`` environment variables (python-can's own precedence: explicit options first), and
falls back to the host-local bus: python-can ``udp_multicast`` on an interface-local IPv6 group
(``ff11::/16``) with ``hop_limit=0``, which crosses processes on one host and never leaves it. Each run gets its own group
and port so two runs on one host never hear each other. For the host-local bus this module refuses any
group outside ``ff11::/16``: python-can's default group and hop limit reach the LAN.

:class:`Bus` wraps a python-can bus with the two calls the roles need, ``send(id, data)`` and
``recv(timeout) -> Frame | None``, with frames as plain ``(timestamp_s, arbitration_id, data,
received_mono_s)``.

The host-local bus hears only its own group. python-can binds its socket to ``('::', port)``, so any
datagram in its format sent to the port on any local address (127.0.0.1, ::1, the LAN addresses) would
be a bus frame. Binding to the group is not workable (a socket bound to ``ff11::...%eth0`` cannot send:
"Network is unreachable"), so this module never calls python-can's own receive on the host-local bus: it
reads the socket itself with ``IPV6_RECVPKTINFO`` and delivers a datagram only when its destination is
the bus's group (others are dropped and counted, :attr:`Bus.foreign_datagrams`). Interface-local
multicast cannot come from the wire: Linux drops it on input (net/ipv6/ip6_input.c, ``ip6_rcv_core``:
"RFC4291 Errata ID: 3480 ... Packets with interface-local scope received from another node must be
discarded", a packet to an ``ff11::`` group that is neither ``PACKET_LOOPBACK`` nor received on a
loopback device), so a datagram addressed to the group was sent by a process on this host.
"""

from __future__ import annotations

import inspect
import ipaddress
import os
import select
import socket
import struct
import time
from collections import deque
from typing import Any, NamedTuple

import can
import msgpack

from bench.busconfig import HOST_LOCAL, BusConfig, check_host_local, host_local_channel  # noqa: F401 - re-exported
from bench.errors import ConfigError, TransportError
from bench.protocol.layout import MAX_STD_ID

RECEIVE_BUFFER_BYTES = 8 * 1024 * 1024
_IPV6_MULTICAST_ALL = 29  # linux/in6.h; not exported by the socket module
_SO_TIMESTAMPNS = 35  # asm-generic/socket.h; python-can enables it on its multicast socket
_IPV6_RECVPKTINFO = getattr(socket, "IPV6_RECVPKTINFO", 49)  # linux/in6.h
_IPV6_PKTINFO = getattr(socket, "IPV6_PKTINFO", 50)
_ANCILLARY_BYTES = socket.CMSG_SPACE(16) + socket.CMSG_SPACE(20)  # timespec + in6_pktinfo


class Frame(NamedTuple):
    """One received CAN frame.

    ``timestamp_s``: the receive time on the wall clock (``time.time`` epoch; the kernel's stamp where
    there is one): for recordings and log times only, never for a watchdog (the wall clock steps).
    ``received_mono_s``: the same instant on ``time.monotonic``: the wall stamp only measures how long
    the frame waited in the queue. Every age check and watchdog uses this one.
    """

    timestamp_s: float
    arbitration_id: int
    data: bytes
    received_mono_s: float


def _frame(wall_stamp: float, arbitration_id: int, data: bytes) -> Frame:
    """A frame stamped ``wall_stamp`` (wall clock) by the receiver, with its monotonic receive time.

    A wall-clock step between the stamp and this call changes the measured queueing age only: a step
    back counts as no wait; a step forward makes the frames queued across it look old (refused as stale
    once, never accepted late).
    """
    mono, wall = time.monotonic(), time.time()
    return Frame(wall_stamp, arbitration_id, data, mono - max(0.0, wall - wall_stamp))


def python_can_default_port() -> int:
    """The port python-can's ``udp_multicast`` bus uses when none is given (read from python-can)."""
    from can.interfaces.udp_multicast import UdpMulticastBus

    return int(inspect.signature(UdpMulticastBus.__init__).parameters["port"].default)


def _positive_int(name: str, val: Any) -> int | None:
    if val is None:
        return None
    try:
        out = int(val)
    except (TypeError, ValueError):
        out = 0
    if out <= 0:
        raise ConfigError(f"must be a positive integer, got {val!r}", field="--" + name.replace("_", "-"))
    return out


def resolve_bus_config(
    interface: str | None = None,
    channel: str | None = None,
    bitrate: int | None = None,
    fd: bool | None = None,
    data_bitrate: int | None = None,
    port: int | None = None,
    *,
    config_file: str | None = None,
    context: str | None = None,
) -> BusConfig:
    """Resolve the bus once: explicit options, then python-can config/env, then the host-local default."""
    given: dict[str, Any] = {}
    for key, val in (("interface", interface), ("channel", channel), ("bitrate", bitrate),
                     ("fd", fd), ("data_bitrate", data_bitrate)):
        if val is not None:
            given[key] = val
    try:
        merged = dict(can.util.load_config(path=config_file, config=given, context=context))
    except can.CanInterfaceNotImplementedError as exc:
        if "interface" in given or '"None"' not in str(exc):
            raise ConfigError(f"invalid CAN configuration: {exc}", field="--interface") from exc
        merged = dict(given)  # nothing configured anywhere: the host-local default below
    except (can.CanError, ValueError, KeyError) as exc:
        raise ConfigError(f"invalid CAN configuration: {exc}", field="--interface") from exc
    iface = merged.pop("interface", None) or HOST_LOCAL
    chan = merged.pop("channel", None)
    br = merged.pop("bitrate", None)
    use_fd = bool(merged.pop("fd", False))
    dbr = merged.pop("data_bitrate", None)
    merged.pop("auto_reset", None)
    if iface == HOST_LOCAL:
        if chan is None:
            chan, auto_port = host_local_channel()
            port = port if port is not None else auto_port
        check_host_local(str(chan))
        if port is None:  # a given group without a port: python-can's own default, so its tools meet the run
            port = python_can_default_port()
        if not 1024 <= port <= 65535:
            raise ConfigError(f"port {port} out of range 1024..65535", field="--port")
    elif chan is None:
        raise ConfigError(f"interface {iface!r} needs a channel (-c/--channel, e.g. vcan0)", field="--channel")
    br, dbr = _positive_int("bitrate", br), _positive_int("data_bitrate", dbr)
    return BusConfig(
        interface=str(iface),
        channel=str(chan),
        bitrate=br,
        fd=use_fd,
        data_bitrate=dbr,
        port=port if iface == HOST_LOCAL else None,
        extra=tuple(sorted((k, v) for k, v in merged.items() if v is not None)),
    )


def udp_datagram(arbitration_id: int, data: bytes, is_fd: bool = False) -> bytes:
    """A standard-ID data frame as python-can's ``udp_multicast`` puts it on the wire (its
    ``pack_message`` of ``can.Message(arbitration_id, data, is_extended_id=False, is_fd)``)."""
    return _packb({"timestamp": 0.0, "arbitration_id": arbitration_id, "is_extended_id": False,
                   "is_remote_frame": False, "is_error_frame": False, "channel": None, "dlc": len(data),
                   "data": data, "is_fd": is_fd, "bitrate_switch": False, "error_state_indicator": False},
                  use_bin_type=True)


_packb = msgpack.packb


class Bus:
    """A python-can bus behind the bench's two-call seam."""

    def __init__(self, bus: can.BusABC, config: BusConfig, *, receive_own: bool = False) -> None:
        self._bus = bus
        self.config = config
        # The host-local bus loops every sent frame back to its sender. The contract of this seam is
        # the SocketCAN one: a bus does not hear its own frames unless asked to, so drop the echoes
        # (they come back in send order).
        self._echoes: deque[tuple[int, bytes]] | None = (
            deque(maxlen=4096) if config.host_local and not receive_own else None)
        #: host-local bus: datagrams dropped because they were not sent to this bus's group
        self.foreign_datagrams = 0
        self._raw: socket.socket | None = None
        self._group = b""
        self._dest = (config.channel, config.port)  # python-can's own send destination (host-local)
        if config.host_local:
            # python-can's own receive is never called on this socket (it would deliver unicast from
            # any local address, and it refuses the destination-address control message)
            try:
                self._group = socket.inet_pton(socket.AF_INET6, config.channel.split("%", 1)[0])
                self._raw = socket.socket(fileno=os.dup(bus.fileno()))
                self._raw.setblocking(False)
                self._raw.setsockopt(socket.IPPROTO_IPV6, _IPV6_RECVPKTINFO, 1)
            except (OSError, NotImplementedError, AttributeError, ValueError) as exc:
                if self._raw is not None:
                    self._raw.close()
                raise TransportError(f"cannot filter {config.describe()} by destination group: {exc}") from exc

    def send(self, arbitration_id: int, data: bytes) -> None:
        """Send one standard-ID frame (classic CAN unless the bus is FD and the frame needs it).

        On the host-local bus the datagram goes straight onto python-can's socket, packed as its
        ``pack_message`` packs a ``can.Message`` (the same bytes: tests/test_transport_contract.py):
        building the Message and python-can's send path cost more than the ``sendto`` on a loop's tick."""
        fd = self.config.fd and len(data) > 8
        try:
            if self._raw is not None:
                self._raw.sendto(udp_datagram(arbitration_id, data, fd), self._dest)
            else:
                self._bus.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False, is_fd=fd))
        except Exception as exc:  # noqa: BLE001 - a backend may raise anything (CanError, OSError, NameError...)
            raise TransportError(f"send 0x{arbitration_id:03X} on {self.config.describe()}: {_why(exc)}") from exc
        if self._echoes is not None:
            self._echoes.append((arbitration_id, bytes(data)))

    def recv(self, timeout_s: float | None) -> Frame | None:
        """The next frame from another node, or None after ``timeout_s`` (None: block)."""
        if self._raw is not None:
            return self._recv_raw(timeout_s)
        while True:
            try:
                msg = self._bus.recv(timeout_s)
            except Exception as exc:  # noqa: BLE001 - see send
                raise TransportError(f"receive on {self.config.describe()}: {_why(exc)}") from exc
            if msg is None or msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
                return None
            frame = _frame(msg.timestamp, msg.arbitration_id, bytes(msg.data))
            echoes = self._echoes
            if echoes and echoes[0] == (frame.arbitration_id, frame.data):
                echoes.popleft()
                timeout_s = 0.0 if timeout_s is not None else None  # own echo: look for the next frame
                continue
            return frame

    def drain(self) -> list[Frame]:
        """Every frame already queued, without waiting (own echoes dropped as in :meth:`recv`).

        On the host-local bus this reads python-can's socket directly (one ``recvmsg`` and one msgpack
        unpack per frame, about a third of ``recv``'s cost): the recorder of a realtime run drains
        thousands of frames a second and every microsecond it spends is taken from the loop.
        """
        if self._raw is None:
            out = []
            while (fr := self.recv(0.0)) is not None:
                out.append(fr)
            return out
        out = []
        while (fr := self._next_queued()) is not None:
            out.append(fr)
        return out

    def _recv_raw(self, timeout_s: float | None) -> Frame | None:
        """:meth:`recv` on the host-local bus: wait on the socket, then take the next deliverable frame."""
        sock = self._raw
        assert sock is not None
        deadline = None if timeout_s is None else time.monotonic() + max(0.0, timeout_s)
        rlist = [sock]
        while True:
            fr = self._next_queued()
            if fr is not None:
                return fr
            left = None
            if deadline is not None:
                left = deadline - time.monotonic()
                if left <= 0.0:
                    return None
            try:
                select.select(rlist, [], [], left)  # microsecond timeout, as python-can's own receive
            except (OSError, ValueError) as exc:
                raise TransportError(f"receive on {self.config.describe()}: {exc}") from exc

    def _next_queued(self) -> Frame | None:
        """The next deliverable frame already queued on the host-local socket, or None.

        Dropped on the way: datagrams not addressed to this bus's group (counted in
        :attr:`foreign_datagrams`), datagrams that are not python-can classic/FD data frames with a
        standard ID, FD frames on a classic bus, and this bus's own echoes.
        """
        sock = self._raw
        if sock is None:
            return None
        group = self._group
        echoes = self._echoes
        unpack = msgpack.unpackb
        max_len = 64 if self.config.fd else 8
        while True:
            try:
                blob, ancdata, flags, _addr = sock.recvmsg(4096, _ANCILLARY_BYTES)
            except (BlockingIOError, InterruptedError):
                return None
            except OSError as exc:
                raise TransportError(f"receive on {self.config.describe()}: {exc}") from exc
            dst = None
            ts = None
            for level, kind, cdata in ancdata:
                if level == socket.IPPROTO_IPV6 and kind == _IPV6_PKTINFO and len(cdata) >= 16:
                    dst = cdata[:16]
                elif level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(cdata) >= 16:
                    sec, nsec = struct.unpack_from("@qq", cdata)
                    ts = sec + nsec * 1e-9
            if dst != group or flags & (socket.MSG_TRUNC | socket.MSG_CTRUNC):
                self.foreign_datagrams += 1  # unicast to the port, another group, or no destination known
                continue
            try:
                d = unpack(blob, raw=False)
                fid, data = d["arbitration_id"], d["data"]
                if (d.get("is_extended_id") or d.get("is_error_frame") or d.get("is_remote_frame")
                        or (d.get("is_fd") and not self.config.fd)):
                    continue
            except (ValueError, KeyError, TypeError, AttributeError, msgpack.UnpackException):
                continue  # not a python-can datagram: nothing for a CAN node
            if fid.__class__ is not int or not 0 <= fid <= MAX_STD_ID or not isinstance(data, bytes) \
                    or len(data) > max_len:
                continue
            if echoes and echoes[0] == (fid, data):
                echoes.popleft()
                continue
            return _frame(time.time() if ts is None else ts, fid, data)

    def close(self) -> None:
        """Shut the bus down (idempotent)."""
        if self._raw is not None:
            self._raw.close()
            self._raw = None
        try:
            self._bus.shutdown()
        except Exception:  # noqa: BLE001 - closing a broken backend must not hide the first error
            pass

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def send_unicast_datagram(address: str, port: int, arbitration_id: int, data: bytes) -> None:
    """Send one frame as a python-can ``udp_multicast`` datagram by *unicast* to ``address``:``port``.

    For fault injection only (``foreign_unicast``): the host-local bus must drop it. ``address`` must
    be a loopback literal (127.0.0.0/8 or ::1): nothing is ever sent off this host. Each call uses a
    fresh socket, so its source port differs (a port shared with SO_REUSEPORT picks its receiver by it).
    """
    try:
        ip = ipaddress.ip_address(address)
    except ValueError as exc:
        raise ConfigError(f"{address!r} is not an IP address literal", field="addresses") from exc
    if not ip.is_loopback:
        raise ConfigError(f"{address} is not a loopback address: unicast injection stays on this host",
                          field="addresses")
    blob = udp_datagram(arbitration_id, data)
    family = socket.AF_INET6 if ip.version == 6 else socket.AF_INET
    try:
        with socket.socket(family, socket.SOCK_DGRAM) as sock:
            sock.sendto(blob, (str(ip), port))
    except OSError as exc:
        raise TransportError(f"unicast datagram to [{ip}]:{port}: {exc}") from exc


def _why(exc: BaseException) -> str:
    """One line about a backend's exception: its text, or its type when it has none / is a bug."""
    text = " ".join(str(exc).split())
    if isinstance(exc, (can.CanError, OSError)) and text:
        return text
    hint = " (is the interface's vendor library installed?)" if isinstance(exc, (NameError, ImportError,
                                                                                  AttributeError)) else ""
    return f"{type(exc).__name__}: {text or 'no message'}{hint}"


def open_bus(config: BusConfig, *, receive_own: bool = False) -> Bus:
    """Open the bus described by ``config``.

    ``receive_own``: also receive the frames this bus sends (the recorder wants every frame). The
    host-local bus always loops its own frames back; other interfaces are asked to.
    """
    kwargs: dict[str, Any] = dict(config.extra)
    if config.host_local:
        check_host_local(config.channel)
        kwargs.update(port=config.port, hop_limit=0, fd=config.fd)
    else:
        if receive_own:
            kwargs["receive_own_messages"] = True
        if config.bitrate:
            kwargs["bitrate"] = config.bitrate
        if config.fd:
            kwargs["fd"] = True
            if config.data_bitrate:
                kwargs["data_bitrate"] = config.data_bitrate
    try:
        bus = can.Bus(interface=config.interface, channel=config.channel, **kwargs)
    except Exception as exc:  # noqa: BLE001 - e.g. NameError from a backend whose vendor library is missing
        raise TransportError(f"cannot open {config.describe()}: {_why(exc)}") from exc
    _tune_socket(bus, config)
    try:
        return Bus(bus, config, receive_own=receive_own)
    except TransportError:
        bus.shutdown()
        raise


def _tune_socket(bus: can.BusABC, config: BusConfig, size: int = RECEIVE_BUFFER_BYTES) -> int | None:
    """Enlarge the kernel receive buffer of a socket-based bus so bursts are not dropped, and keep a
    host-local bus to its own group.

    The default buffer (about 200 kB, a few hundred frames) overflows when a 5 kHz loop's receiver is
    descheduled for a few milliseconds. Linux delivers every joined group on a port to every socket
    bound to that port (``IPV6_MULTICAST_ALL``); turning that off keeps two runs on one port apart.
    Returns the buffer size obtained, or None (not a socket bus).
    """
    try:
        fd = bus.fileno()
    except (NotImplementedError, AttributeError, OSError):
        return None
    if not isinstance(fd, int) or fd < 0:
        return None
    try:
        sock = socket.socket(fileno=os.dup(fd))
    except OSError:
        return None
    try:
        for opt in (getattr(socket, "SO_RCVBUFFORCE", None), socket.SO_RCVBUF):
            if opt is None:
                continue
            try:
                sock.setsockopt(socket.SOL_SOCKET, opt, size)
                break
            except OSError:
                continue
        if config.host_local:
            try:
                sock.setsockopt(socket.IPPROTO_IPV6, _IPV6_MULTICAST_ALL, 0)
            except OSError:
                pass
        return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    finally:
        sock.close()
