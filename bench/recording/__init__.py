"""MCAP recording of bench runs: writer, reader, recovery."""

from bench.recording.frame import RawFrame
from bench.recording.reader import Recording, read_recording
from bench.recording.writer import EVENTS_TOPIC, METRICS_TOPIC, RAW_TOPIC, RunWriter

__all__ = ["EVENTS_TOPIC", "METRICS_TOPIC", "RAW_TOPIC", "RawFrame", "Recording", "RunWriter", "read_recording"]
