"""Encoding with E2E protection filled in: alive counter per message, CRC in byte 0."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from bench.codec.catalogue import AUTH_SIGNAL, COUNTER_SIGNAL, CRC_SIGNAL, Catalogue, MessageSpec
from bench.codec.e2e import COUNTER_MODULO
from bench.codec.kernels import (
    PACK_DOES_NOT_FIT,
    PACK_NON_FINITE,
    LayoutError,
    pack_payload,
    profile2_crc_of,
)
from bench.codec.secoc import Signer
from bench.errors import BenchError
from bench.jit import COMPILED

#: a message's values: by signal name, or a row of its application signals in the
#: catalogue's order (``spec.codec.signal_names``, float64), as compiled nodes make them
Values = Mapping[str, float] | np.ndarray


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
        self._messages: dict[str, _Message] = {}
        self.saturated: dict[str, int] = {}

    def encode(self, name: str, values: Values, counter: int | None = None) -> tuple[int, bytes]:
        """Return ``(frame_id, payload)``; ``counter`` overrides the alive counter."""
        message = self._messages.get(name)
        if message is None:
            message = self._messages[name] = _Message(self.catalogue[name])
        spec = message.spec
        signer = self.signer
        if signer is not None and spec.auth_byte is not None:
            fv = signer.next_fv(name)
            return spec.frame_id, encode_payload(spec, values, fv, self.saturated, signer)
        if counter is None:
            counter = message.counter = (message.counter + 1) % COUNTER_MODULO
        if spec.auth_byte is not None:  # secured, no key: the MAC as given
            return spec.frame_id, encode_payload(spec, values, counter, self.saturated)
        return spec.frame_id, message.pack(values, counter, self.saturated)


class _Message:
    """One message as an encoder sends it: its tables looked up once, buffers to pack
    from and into, its alive counter (the last one sent)."""

    __slots__ = ("counter", "names", "out", "row", "spec", "tables")

    def __init__(self, spec: MessageSpec) -> None:
        codec = spec.codec
        self.spec = spec
        self.names = codec.signal_names
        self.tables = (codec.fields_i, codec.fields_f, codec.signals, codec.data_id)
        # arrays for the compiled kernel; plain Python objects for it as Python (BENCH_JIT=off)
        self.row = np.empty(len(self.names)) if COMPILED else [0.0] * len(self.names)
        self.out = np.empty(codec.length, np.uint8) if COMPILED else bytearray(codec.length)
        self.counter = -1

    def pack(self, values: Values, counter: int, saturated: dict[str, int]) -> bytes:
        """:func:`encode_payload` of an unsecured message, the lookups done (the values
        set into a buffer one by one: half the time of an array made of them; a row is
        packed as it is)."""
        row = as_row(self.spec, values) if type(values) is np.ndarray else self._filled(values)
        out = self.out
        status, where, mask = pack_payload(*self.tables, row, counter, 0, True, out)
        if status or mask:
            check_packed(self.spec, status, where, mask, list(row), saturated)
        return out.tobytes() if COMPILED else bytes(out)

    def _filled(self, values: Mapping[str, float]) -> np.ndarray | list[float]:
        return filled_row(self.spec, values, self.row)


def filled_row(
    spec: MessageSpec, values: Mapping[str, float], row: np.ndarray | list[float] | None = None
) -> np.ndarray | list[float]:
    """``row`` (a new one if None) filled from ``values``, signal by signal, in the
    catalogue's order; an EncodeError names a signal missing, unknown or not a number."""
    names = spec.codec.signal_names
    if row is None:
        row = np.empty(len(names)) if COMPILED else [0.0] * len(names)
    try:
        i = 0
        for name in names:
            row[i] = float(values[name])
            i += 1
    except KeyError as exc:
        raise EncodeError(f"{spec.name}: signal {exc.args[0]} missing") from None
    except (TypeError, ValueError) as exc:
        raise EncodeError(f"{spec.name}.{names[i]}: {exc}") from None
    if len(values) > len(names):
        _refuse_unknown(spec, values)
    return row


def as_row(spec: MessageSpec, values: np.ndarray) -> np.ndarray | list[float]:
    """A row of ``spec``'s application signals as the packing kernel takes it (a list of
    floats when the kernels run as Python); a row of another length is an EncodeError."""
    names = spec.codec.signal_names
    if values.shape != (len(names),) or values.dtype != np.float64:
        raise EncodeError(
            f"{spec.name}: a row of {len(names)} float64 values ({', '.join(names)}) "
            f"expected, got {values.dtype} of shape {values.shape}"
        )
    return values if COMPILED else values.tolist()


def _refuse_unknown(spec: MessageSpec, values: Mapping[str, float]) -> None:
    unknown = set(values) - set(spec.codec.signal_names) - set(_E2E_FIELDS)
    if unknown:
        raise EncodeError(f"{spec.name}: unknown signals {sorted(unknown)}")


def check_packed(
    spec: MessageSpec,
    status: int,
    where: int,
    mask: int,
    row: list[float],
    saturated: dict[str, int] | None,
) -> None:
    """What the kernel's status says: an error for a value it could not pack, the
    saturated signals counted."""
    names = spec.codec.signal_names
    if status == PACK_NON_FINITE:
        raise EncodeError(f"{spec.name}.{names[where]}: non-finite value {row[where]}")
    if status == PACK_DOES_NOT_FIT:
        raise LayoutError(
            f"{spec.name}.{spec.codec.field_names[where]}: raw value does not fit the field"
        )
    if mask and saturated is not None:
        for g, name in enumerate(names):
            if mask >> g & 1:
                key = f"{spec.name}.{name}"
                saturated[key] = saturated.get(key, 0) + 1


_E2E_FIELDS = (CRC_SIGNAL, COUNTER_SIGNAL, AUTH_SIGNAL)


def encode_payload(
    spec: MessageSpec,
    values: Values,
    counter: int,
    saturated: dict[str, int] | None = None,
    signer: Signer | None = None,
) -> bytes:
    """Pack ``values`` into ``spec``'s payload with ``counter`` and a valid CRC (and, with a
    ``signer``, the MAC of freshness value ``counter``), by the codec's kernel
    (bench.codec.kernels.pack_payload)."""
    codec = spec.codec
    names = codec.signal_names
    secured = spec.auth_byte is not None
    if type(values) is np.ndarray:
        row = [float(v) for v in as_row(spec, values)]
        auth = 0
    else:
        try:
            row = [float(values[name]) for name in names]
        except KeyError as exc:
            raise EncodeError(f"{spec.name}: signal {exc.args[0]} missing") from None
        if len(values) > len(names):
            _refuse_unknown(spec, values)
        auth = int(values.get(AUTH_SIGNAL, 0)) if secured else 0  # kept on re-encode
    signed = signer is not None and secured
    # arrays for the compiled kernel; plain Python objects for it run as Python (BENCH_JIT=off)
    out = np.empty(codec.length, np.uint8) if COMPILED else bytearray(codec.length)
    status, where, mask = pack_payload(
        codec.fields_i,
        codec.fields_f,
        codec.signals,
        codec.data_id,
        np.array(row) if COMPILED else row,
        counter,
        auth,
        not signed,
        out,
    )
    if status or mask:
        check_packed(spec, status, where, mask, row, saturated)
    if not signed:
        return out.tobytes() if COMPILED else bytes(out)
    payload = bytearray(out)
    signer.sign(payload, spec.data_id, spec.auth_byte, counter)
    payload[0] = profile2_crc_of(bytes(payload), len(payload), spec.data_id)
    return bytes(payload)
