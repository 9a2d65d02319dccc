"""Encoding with E2E protection filled in: alive counter per message, CRC in byte 0."""

from __future__ import annotations

from collections.abc import Mapping

from bench.codec.catalogue import AUTH_SIGNAL, COUNTER_SIGNAL, CRC_SIGNAL, Catalogue, MessageSpec
from bench.codec.e2e import COUNTER_MODULO, profile2_crc
from bench.codec.layout import Packer, compile_packer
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


#: message name -> (its spec, its compiled packer): built on first use, per catalogue spec
_PACKERS: dict[str, tuple[MessageSpec, Packer]] = {}


def packer_for(spec: MessageSpec) -> Packer:
    """The compiled encode of ``spec`` (bench.codec.layout.compile_packer), built once."""
    known = _PACKERS.get(spec.name)
    if known is not None and known[0] is spec:
        return known[1]
    packer = compile_packer(
        spec.layout,
        spec.signals,
        crc=CRC_SIGNAL,
        counter=COUNTER_SIGNAL,
        auth=AUTH_SIGNAL,
        error=EncodeError,
    )
    _PACKERS[spec.name] = (spec, packer)
    return packer


def encode_payload(
    spec: MessageSpec,
    values: Mapping[str, float],
    counter: int,
    saturated: dict[str, int] | None = None,
    signer: Signer | None = None,
) -> bytes:
    """Pack ``values`` into ``spec``'s payload with ``counter`` and a valid CRC (and, with a
    ``signer``, the MAC of freshness value ``counter``)."""
    auth = values.get(AUTH_SIGNAL, 0) if spec.auth_byte is not None else 0  # kept on re-encode
    payload = bytearray(packer_for(spec)(values, counter, saturated, auth))
    if signer is not None and spec.auth_byte is not None:
        signer.sign(payload, spec.data_id, spec.auth_byte, counter)
    payload[0] = profile2_crc(payload, spec.data_id)
    return bytes(payload)
