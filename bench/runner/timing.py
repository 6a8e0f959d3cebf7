"""Timing figures of a bus run: the recorded traffic's frame rates and the bus load they would cause."""

from __future__ import annotations

from collections import Counter
from typing import Any

from bench.protocol import bus_load
from bench.recording.frame import RawFrame


def traffic_figures(frames: list[RawFrame], t_from_ns: int, t_to_ns: int) -> dict[str, Any]:
    """Frames per second on the bus in [t_from, t_to) and the load on classic 1 Mbit/s and CAN FD 1/5 Mbit/s."""
    by_dlc: Counter[int] = Counter()
    for f in frames:
        if t_from_ns <= f.log_time_ns < t_to_ns:
            by_dlc[len(f.data)] += 1
    return traffic_from_counts(by_dlc, (t_to_ns - t_from_ns) * 1e-9)


def traffic_from_counts(by_dlc: dict[int, int], span_s: float) -> dict[str, Any]:
    """The same from frame counts per payload length over ``span_s`` seconds."""
    if span_s <= 0:
        return {}
    rates = {dlc: n / span_s for dlc, n in by_dlc.items()}
    out: dict[str, Any] = {"frames_per_s": sum(rates.values())}
    for name, kw in (("classic_1m", {"bitrate": 1e6}),
                     ("fd_1m_5m", {"bitrate": 1e6, "fd": True, "data_bitrate": 5e6})):
        out[f"bus_load_{name}_pct"] = 100.0 * bus_load(rates, stuffing=False, **kw)
        out[f"bus_load_{name}_worst_pct"] = 100.0 * bus_load(rates, stuffing=True, **kw)
    return out
