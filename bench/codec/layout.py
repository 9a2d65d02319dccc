"""Bit layouts of the bench's messages, built once from cantools' signal definitions.

cantools' generic ``Message.encode`` / ``decode`` cost about 6 us a frame here (dictionary
checks, two bitstruct passes, byte reversal). The bench encodes and decodes a few thousand
frames per simulated second in one process, which made the codec a quarter of a lock-step
run. Our messages only use little-endian integer and IEEE float signals, so a payload is one
little-endian integer and each signal a shifted bit field of it. The raw <-> physical
conversions are cantools' own (``Signal.conversion``), so the bytes are the same as cantools
would give; tests/test_codec.py checks that for every message against cantools itself.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping

import cantools.database

from bench.errors import BenchError


class LayoutError(BenchError, ValueError):
    """A signal the layout does not support, or a value that does not fit its field."""


_FLOAT_FORMATS = {32: struct.Struct("<f"), 64: struct.Struct("<d")}


class Layout:
    """Pack and unpack one message's signals (raw fields, physical values)."""

    __slots__ = ("_fields", "length", "name")

    def __init__(self, message: cantools.database.can.Message) -> None:
        self.name = message.name
        self.length = message.length
        fields = []
        for sig in message.signals:
            if sig.byte_order != "little_endian" or sig.multiplexer_ids or sig.is_multiplexer:
                raise LayoutError(
                    f"{message.name}.{sig.name}: only plain little-endian signals are supported"
                )
            float_format = None
            if sig.is_float:
                float_format = _FLOAT_FORMATS.get(sig.length)
                if float_format is None:
                    raise LayoutError(f"{message.name}.{sig.name}: float of {sig.length} bits")
            mask = (1 << sig.length) - 1
            low, high = (-(1 << (sig.length - 1)), mask >> 1) if sig.is_signed else (0, mask)
            conversion = sig.conversion
            fields.append(
                (
                    sig.name,
                    sig.start,
                    mask,
                    sig.length,
                    sig.is_signed,
                    low,
                    high,
                    float_format,
                    conversion.numeric_scaled_to_raw,
                    conversion.raw_to_scaled,
                )
            )
        self._fields = tuple(fields)

    def pack(self, values: Mapping[str, float]) -> bytes:
        """Physical values (every signal) to the payload."""
        word = 0
        for name, start, mask, _bits, _signed, low, high, float_format, to_raw, _ in self._fields:
            raw = to_raw(values[name])
            if float_format is not None:
                raw = int.from_bytes(float_format.pack(raw), "little")
            elif not low <= raw <= high:
                raise LayoutError(f"{self.name}.{name}: raw value {raw} does not fit the field")
            word |= (raw & mask) << start
        return word.to_bytes(self.length, "little")

    def unpack(self, data: bytes) -> dict[str, float]:
        """The payload (of the message's length) to physical values."""
        word = int.from_bytes(data, "little")
        out: dict[str, float] = {}
        for name, start, mask, bits, signed, _, _, float_format, _, to_scaled in self._fields:
            raw = (word >> start) & mask
            if float_format is not None:
                raw = float_format.unpack(raw.to_bytes(bits // 8, "little"))[0]
            elif signed and raw >> (bits - 1):
                raw -= 1 << bits
            out[name] = to_scaled(raw, False)
        return out
