"""Timing figures of a bus run: the recorded traffic's frame rates and the bus load they would cause."""

from __future__ import annotations

from typing import Any

from bench.protocol import bus_load


def traffic_from_counts(by_dlc: dict[int, int], span_s: float) -> dict[str, Any]:
    """Frames per second from frame counts per payload length over ``span_s`` seconds, and the load they
    cause on classic 1 Mbit/s and CAN FD 1/5 Mbit/s."""
    if span_s <= 0:
        return {}
    rates = {dlc: n / span_s for dlc, n in by_dlc.items()}
    out: dict[str, Any] = {"frames_per_s": sum(rates.values())}
    for name, kw in (("classic_1m", {"bitrate": 1e6}),
                     ("fd_1m_5m", {"bitrate": 1e6, "fd": True, "data_bitrate": 5e6})):
        out[f"bus_load_{name}_pct"] = 100.0 * bus_load(rates, stuffing=False, **kw)
        out[f"bus_load_{name}_worst_pct"] = 100.0 * bus_load(rates, stuffing=True, **kw)
    return out
