"""Bus load of a segment computed from the catalogue (classic CAN, 11-bit identifiers).

Frame length uses the worst-case bit-stuffing bound of Davis et al. (2007), interframe space
included: 34 + 8n + 13 + floor((34 + 8n - 1) / 4) bits for n data bytes.
"""

from __future__ import annotations

from dataclasses import dataclass

from bench.codec.catalogue import Catalogue, MessageSpec

DEFAULT_BITRATE = 500_000


def frame_bits_worst_case(data_bytes: int) -> int:
    """Bits on the wire of a standard-ID data frame with worst-case stuffing, IFS included."""
    if not 0 <= data_bytes <= 8:
        raise ValueError(f"classic CAN carries 0..8 data bytes, not {data_bytes}")
    payload = 34 + 8 * data_bytes
    return payload + 13 + (payload - 1) // 4


def frame_bits_nominal(data_bytes: int) -> int:
    """Bits of the same frame without any stuff bits (the lower bound)."""
    return 47 + 8 * data_bytes


@dataclass(frozen=True)
class SegmentLoad:
    segment: str
    frames_per_second: float
    bits_per_second: float
    bitrate: int
    messages: tuple[MessageSpec, ...]

    @property
    def load(self) -> float:
        """Fraction of the bitrate used (worst-case stuffing)."""
        return self.bits_per_second / self.bitrate


def segment_load(catalogue: Catalogue, segment: str, bitrate: int = DEFAULT_BITRATE) -> SegmentLoad:
    """Worst-case load of ``segment``: every message sent or forwarded there, at its period."""
    messages = tuple(catalogue.on_segment(segment))
    fps = sum(1.0 / m.cycle_time for m in messages)
    bps = sum(frame_bits_worst_case(m.length) / m.cycle_time for m in messages)
    return SegmentLoad(segment, fps, bps, bitrate, messages)
