"""CAN bus load from frame counts: bit lengths of classic CAN and CAN FD frames, worst-case stuffing.

Classic CAN (ISO 11898-1), data field of n bytes (n <= 8), including the 3-bit intermission:
  without stuffing: 47 + 8n bits (standard ID), 67 + 8n bits (extended ID);
  worst case (Davis, Burns, Bril, Lukkien, "Controller Area Network (CAN) schedulability analysis:
  refuted, revisited and revised", Real-Time Systems 35, 2007, eq. (1)):
      C = g + 8n + 13 + floor((g + 8n - 1) / 4),   g = 34 (standard) or 54 (extended)
  where g + 8n are the bits from SOF to the end of the CRC that are subject to stuffing and 13 =
  CRC delimiter, ACK slot, ACK delimiter, 7 bit EOF, 3 bit intermission. 8-byte standard frame:
  111 bits without, 135 with worst-case stuffing.

CAN FD (ISO 11898-1:2015 FD frames, with stuff count), payload padded to the next valid length
(0..8, 12, 16, 20, 24, 32, 48, 64):
  arbitration phase (nominal bit rate): SOF, ID 11, RRS, IDE, FDF, res, BRS = 17 bits (standard;
  extended: SOF, ID 11, SRR, IDE, ID 18, RRS, FDF, res, BRS = 36), plus CRC delimiter, ACK slot,
  ACK delimiter, EOF 7, intermission 3 = 13 bits (the bit rate switches back at the CRC delimiter);
  data phase (data bit rate if BRS): ESI, DLC 4, data 8n, stuff count 4, CRC 17 (n <= 16) or 21,
  and the fixed stuff bits of the CRC field (one before the stuff count and one after every 4 bits:
  6 for CRC-17, 7 for CRC-21);
  dynamic stuffing covers SOF to the end of the data field, worst case floor((m - 1) / 4) stuff bits
  for m bits; those falling within the first arbitration bits are counted at the nominal rate
  (floor((a - 1) / 4) for the a arbitration bits), the rest at the data rate.
  Without BRS everything runs at the nominal bit rate.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

from bench.errors import ProtocolError

__all__ = ["FD_LENGTHS", "FrameBits", "bus_load", "fd_padded_length", "frame_bits", "frame_time_s"]

FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


class FrameBits(NamedTuple):
    """Bits of one frame sent at the nominal bit rate and at the data bit rate (0 unless FD + BRS)."""

    nominal: int
    data: int

    @property
    def total(self) -> int:
        return self.nominal + self.data

    def time_s(self, nominal_bitrate: float, data_bitrate: float | None = None) -> float:
        if self.data and not data_bitrate:
            raise ProtocolError("CAN FD frame with bit rate switch needs a data bit rate")
        return self.nominal / nominal_bitrate + (self.data / data_bitrate if self.data else 0.0)


def fd_padded_length(n: int) -> int:
    for length in FD_LENGTHS:
        if n <= length:
            return length
    raise ProtocolError(f"CAN FD frame: payload of {n} bytes exceeds 64")


def _stuff(m: int) -> int:
    return (m - 1) // 4 if m > 0 else 0


def frame_bits(dlc: int, *, extended: bool = False, fd: bool = False, brs: bool = True,
               stuffing: bool = True) -> FrameBits:
    """Bit length of one data frame with ``dlc`` payload bytes (worst-case stuffing if ``stuffing``)."""
    if not isinstance(dlc, int) or dlc < 0:
        raise ProtocolError(f"CAN frame: payload length must be an int >= 0, got {dlc!r}")
    if not fd:
        if dlc > 8:
            raise ProtocolError(f"classic CAN frame: payload of {dlc} bytes exceeds 8")
        g = 54 if extended else 34
        bits = g + 8 * dlc + 13 + (_stuff(g + 8 * dlc) if stuffing else 0)
        return FrameBits(bits, 0)
    n = fd_padded_length(dlc)
    arb = 36 if extended else 17
    tail = 13
    crc_bits = 17 if n <= 16 else 21
    fixed_stuff = 6 if n <= 16 else 7
    data = 1 + 4 + 8 * n + 4 + crc_bits + fixed_stuff
    dyn_total = _stuff(arb + 1 + 4 + 8 * n) if stuffing else 0
    dyn_arb = _stuff(arb) if stuffing else 0
    nominal = arb + dyn_arb + tail
    data += dyn_total - dyn_arb
    if not brs:
        return FrameBits(nominal + data, 0)
    return FrameBits(nominal, data)


def frame_time_s(dlc: int, nominal_bitrate: float, data_bitrate: float | None = None, *,
                 extended: bool = False, fd: bool = False, brs: bool = True,
                 stuffing: bool = True) -> float:
    return frame_bits(dlc, extended=extended, fd=fd, brs=brs, stuffing=stuffing).time_s(
        nominal_bitrate, data_bitrate)


def bus_load(frames_per_s_by_dlc: Mapping[int, float], bitrate: float, fd: bool = False,
             data_bitrate: float | None = None, *, extended: bool = False, brs: bool = True,
             stuffing: bool = True) -> float:
    """Fraction of bus time used by the given traffic (``{dlc: frames per second}``)."""
    if not bitrate > 0:
        raise ProtocolError(f"bus load: bit rate must be > 0, got {bitrate!r}")
    if fd and brs and data_bitrate is None:
        data_bitrate = bitrate
    busy = 0.0
    for dlc, rate in frames_per_s_by_dlc.items():
        if not rate >= 0:
            raise ProtocolError(f"bus load: frame rate for DLC {dlc} must be >= 0, got {rate!r}")
        busy += rate * frame_time_s(dlc, bitrate, data_bitrate, extended=extended, fd=fd, brs=brs,
                                    stuffing=stuffing)
    return busy
