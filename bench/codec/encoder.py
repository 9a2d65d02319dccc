"""Encoding with E2E protection filled in: alive counter per message, CRC in byte 0."""

from __future__ import annotations

import math
from collections.abc import Mapping

from bench.codec.catalogue import AUTH_SIGNAL, COUNTER_SIGNAL, CRC_SIGNAL, Catalogue, MessageSpec
from bench.codec.e2e import COUNTER_MODULO, profile2_crc
from bench.codec.secoc import Signer
from bench.errors import BenchError


class EncodeError(BenchError, ValueError):
    """A value cannot be put on the bus (unknown signal, missing signal, NaN or infinity)."""


class Encoder:
    """Encodes the messages of one sender; owns their alive counters.

    Finite values outside a signal's DBC range are saturated to it and counted in
    ``saturated`` (a sensor at the end of its range); NaN and infinities are refused.
    With a ``signer``, secured messages carry its MAC and their counter is the low bits of
    its freshness value (bench.codec.secoc).
    """

    def __init__(self, catalogue: Catalogue, signer: Signer | None = None) -> None:
        self.catalogue = catalogue
        self.signer = signer
        self._counters: dict[str, int] = {}
        self.saturated: dict[str, int] = {}

    def encode(
        self, name: str, values: Mapping[str, float], counter: int | None = None
    ) -> tuple[int, bytes]:
        """Return ``(frame_id, payload)``; ``counter`` overrides the alive counter."""
        spec = self.catalogue[name]
        signer = self.signer
        if signer is not None and spec.auth_byte is not None:
            fv = signer.next_fv(name)
            return spec.frame_id, encode_payload(spec, values, fv, self.saturated, signer)
        if counter is None:
            counter = self._counters.get(name, -1) + 1
            counter %= COUNTER_MODULO
            self._counters[name] = counter
        return spec.frame_id, encode_payload(spec, values, counter, self.saturated)


def encode_payload(
    spec: MessageSpec,
    values: Mapping[str, float],
    counter: int,
    saturated: dict[str, int] | None = None,
    signer: Signer | None = None,
) -> bytes:
    """Pack ``values`` into ``spec``'s payload with ``counter`` and a valid CRC (and, with a
    ``signer``, the MAC of freshness value ``counter``)."""
    data: dict[str, float] = {CRC_SIGNAL: 0, COUNTER_SIGNAL: counter & 0x0F}
    if spec.auth_byte is not None:
        data[AUTH_SIGNAL] = values.get(AUTH_SIGNAL, 0)  # kept when re-encoding a frame
    for sig in spec.signals:
        try:
            value = values[sig.name]
        except KeyError:
            raise EncodeError(f"{spec.name}: signal {sig.name} missing") from None
        value = float(value)
        if not math.isfinite(value):
            raise EncodeError(f"{spec.name}.{sig.name}: non-finite value {value}")
        clamped = sig.clamp(value)
        if clamped != value and saturated is not None:
            key = f"{spec.name}.{sig.name}"
            saturated[key] = saturated.get(key, 0) + 1
        data[sig.name] = clamped
    if len(values) > len(spec.signals):
        protocol = {CRC_SIGNAL, COUNTER_SIGNAL, AUTH_SIGNAL}
        unknown = set(values) - {s.name for s in spec.signals} - protocol
        if unknown:
            raise EncodeError(f"{spec.name}: unknown signals {sorted(unknown)}")
    payload = bytearray(spec.layout.pack(data))
    if signer is not None and spec.auth_byte is not None:
        signer.sign(payload, spec.data_id, spec.auth_byte, counter)
    payload[0] = profile2_crc(payload, spec.data_id)
    return bytes(payload)
