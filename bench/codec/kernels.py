"""The codec of one message as tables generated from the DBC and compiled kernels over them.

One implementation of pack, unpack, the E2E CRC and the range checks, for every caller: the
encoders and receivers of the node processes, the gateway's impairment kernel, the log
decode of the analysis. A message's :class:`MessageCodec` holds its bit fields (start, width,
sign, conversion, as cantools reads them from the DBC) and its signals' ranges as arrays; the
kernels (``bench.jit``) read nothing else. tests/test_codec.py holds every message's bytes and
values to cantools' own.

Conversions: cantools' identity, linear and linear-integer conversions (choices are numbers
here), and IEEE floats of 32 and 64 bits; little-endian fields of at most 63 bits (64 for a
double). Fields are addressed byte by byte from their first bit, so any payload length works (CAN FD
too).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cantools.database
import numpy as np
from cantools.database.conversion import (
    IdentityConversion,
    LinearConversion,
    LinearIntegerConversion,
    NamedSignalConversion,
)

from bench.codec.e2e import CRC_TABLE
from bench.errors import BenchError
from bench.jit import COMPILED, kernel


class LayoutError(BenchError, ValueError):
    """A signal the codec does not support, or a value that does not fit its field."""


# a field's conversion
KIND_INTEGER, KIND_LINEAR, KIND_LINEAR_INTEGER, KIND_FLOAT32, KIND_FLOAT64 = range(5)
# integer columns of a field: first bit, width, signed, kind, what fills it on encode
FI_START, FI_BITS, FI_SIGNED, FI_KIND, FI_SOURCE = range(5)
#: FI_SOURCE of the E2E and SecOC fields (else the index of the signal in the message's
#: application signals)
SOURCE_CRC, SOURCE_COUNTER, SOURCE_AUTH = -1, -2, -3
# float columns of a field: scale, offset, lowest and highest raw value
FF_SCALE, FF_OFFSET, FF_RAW_LOW, FF_RAW_HIGH = range(4)
# columns of an application signal: physical range, accepted range (half a step wider),
# whether it is a float, its field
SG_MIN, SG_MAX, SG_LOW, SG_HIGH, SG_IS_FLOAT, SG_FIELD = range(6)

# check_payload's verdicts
PAYLOAD_OK, PAYLOAD_CRC_FAILURE, PAYLOAD_NON_FINITE, PAYLOAD_OUT_OF_RANGE = range(4)
# pack_payload's status: packed, a non-finite value, a raw value beyond its field
PACKED, PACK_NON_FINITE, PACK_DOES_NOT_FIT = range(3)

#: the CRC of every byte value: an array for the compiled kernels, Python ints for the
#: kernels run as Python (BENCH_JIT=off), where numpy scalars would make each step slow
CRC_BYTES = np.array(CRC_TABLE, dtype=np.uint8) if COMPILED else CRC_TABLE


def _table(rows: np.ndarray) -> np.ndarray:
    """A table as the kernels read it (``table[row][column]``): the array when compiled,
    nested lists of Python numbers when they run as Python (the same code, at the speed of
    plain Python)."""
    return rows if COMPILED else rows.tolist()


@dataclass(frozen=True, eq=False)
class MessageCodec:
    """One message's tables (see the module's docstring)."""

    name: str
    length: int
    data_id: int
    fields_i: np.ndarray  # int64 [fields, 5] (nested lists under BENCH_JIT=off)
    fields_f: np.ndarray  # float64 [fields, 4] (the same)
    signals: np.ndarray  # float64 [application signals, 6] (the same)
    field_names: tuple[str, ...]
    integer_fields: tuple[bool, ...]  # decoded as a Python int (cantools gives an int)
    signal_names: tuple[str, ...]
    auth_field: int  # index of the SecOC MAC field, -1 if none

    def unpack(self, data: bytes) -> dict[str, float]:
        """Every field of ``data`` as cantools decodes it (choices as numbers)."""
        out = np.empty(len(self.field_names))
        unpack_fields(self.fields_i, self.fields_f, bytes(data), out)
        return self.as_dict(out)

    def warm(self) -> None:
        """Load the kernels, as the encoders and receivers call them, from numba's cache now
        (a node process calls this before its first tick, where each load would cost a
        deadline): a payload of this message packed both ways, checked and unpacked, and
        its CRC computed over bytes (as a signer re-seals a secured payload)."""
        out = np.zeros(self.length, np.uint8)
        values = np.zeros(len(self.signals))
        for with_crc in (True, False):
            pack_payload(
                self.fields_i, self.fields_f, self.signals, self.data_id, values, 0, 0,
                with_crc, out,
            )  # fmt: skip
        scratch = np.empty(len(self.field_names))
        check_payload(
            self.fields_i, self.fields_f, self.signals, self.data_id, out.tobytes(), scratch
        )
        unpack_fields(self.fields_i, self.fields_f, out.tobytes(), scratch)
        profile2_crc_of(out.tobytes(), self.length, self.data_id)

    def as_dict(self, values: np.ndarray) -> dict[str, float]:
        """Decoded field values as a dict, integers where cantools gives integers."""
        row = values.tolist()
        for i in self._integer_indices:
            row[i] = int(row[i])
        # the lengths match by construction; zip's strict= keyword costs a receiver more
        # than the rest of this function (0.9 of 1.4 µs a frame)
        return dict(zip(self.field_names, row))  # noqa: B905

    @functools.cached_property
    def _integer_indices(self) -> tuple[int, ...]:
        return tuple(i for i, integer in enumerate(self.integer_fields) if integer)


def message_codec(
    message: cantools.database.can.Message,
    signals: tuple,
    data_id: int,
    *,
    crc: str,
    counter: str,
    auth: str,
) -> MessageCodec:
    """The tables of ``message``; ``signals`` are the catalogue's application signals (with
    ``minimum``, ``maximum``, ``scale``, ``is_float``), in their order."""
    app = {s.name: k for k, s in enumerate(signals)}
    fields_i, fields_f, names, integers = [], [], [], []
    auth_field = -1
    for sig in message.signals:
        where = f"{message.name}.{sig.name}"
        if sig.byte_order != "little_endian" or sig.multiplexer_ids or sig.is_multiplexer:
            raise LayoutError(f"{where}: only plain little-endian signals are supported")
        conversion = sig.conversion
        if isinstance(conversion, NamedSignalConversion):
            conversion = conversion._conversion  # the number, as cantools delegates it
        kind = _kind(where, sig, conversion)
        bits = sig.length
        if kind in (KIND_FLOAT32, KIND_FLOAT64):
            low = high = 0.0
        else:
            if bits > 63:
                raise LayoutError(f"{where}: integer of {bits} bits (at most 63)")
            mask = (1 << bits) - 1
            low, high = (-(1 << (bits - 1)), mask >> 1) if sig.is_signed else (0, mask)
        if sig.name == crc:
            source = SOURCE_CRC
        elif sig.name == counter:
            source = SOURCE_COUNTER
        elif sig.name == auth:
            source = SOURCE_AUTH
            auth_field = len(names)
        elif sig.name in app:
            source = app[sig.name]
        else:
            raise LayoutError(f"{where}: a field the catalogue does not know")
        fields_i.append((sig.start, bits, int(sig.is_signed), kind, source))
        fields_f.append(
            (
                float(getattr(conversion, "scale", 1)),
                float(getattr(conversion, "offset", 0)),
                float(low),
                float(high),
            )
        )
        names.append(sig.name)
        integers.append(kind in (KIND_INTEGER, KIND_LINEAR_INTEGER))
    rows = []
    for s in signals:
        field = names.index(s.name)
        rows.append(
            (
                s.minimum,
                s.maximum,
                s.minimum - 0.5 * s.scale,
                s.maximum + 0.5 * s.scale,
                float(s.is_float),
                float(field),
            )
        )
    return MessageCodec(
        name=message.name,
        length=message.length,
        data_id=data_id,
        fields_i=_table(np.array(fields_i, np.int64).reshape(-1, 5)),
        fields_f=_table(np.array(fields_f, np.float64).reshape(-1, 4)),
        signals=_table(np.array(rows, np.float64).reshape(-1, 6)),
        field_names=tuple(names),
        integer_fields=tuple(integers),
        signal_names=tuple(s.name for s in signals),
        auth_field=auth_field,
    )


def _kind(where: str, sig: object, conversion: object) -> int:
    if sig.is_float:
        if type(conversion) is not IdentityConversion or sig.length not in (32, 64):
            raise LayoutError(f"{where}: float of {sig.length} bits with a scale")
        return KIND_FLOAT32 if sig.length == 32 else KIND_FLOAT64
    if type(conversion) is IdentityConversion:
        return KIND_INTEGER
    if type(conversion) is LinearConversion:
        return KIND_LINEAR
    if type(conversion) is LinearIntegerConversion:
        return KIND_LINEAR_INTEGER
    raise LayoutError(f"{where}: conversion {type(conversion).__name__} is not supported")


# -- kernels ------------------------------------------------------------------------------


@kernel
def profile2_crc_of(data, length: int, data_id: int) -> int:
    """The E2E CRC of byte 0 (bench.codec.e2e.profile2_crc) of ``data[:length]``."""
    crc = 0xFF
    for i in range(1, length):
        crc = CRC_BYTES[crc ^ int(data[i])]
    crc = CRC_BYTES[crc ^ (data_id & 0xFF)]
    return crc ^ 0xFF


@kernel
def _raw_of(data, start: int, bits: int) -> int:
    """The ``bits`` bits of ``data`` from bit ``start`` (little-endian), a byte at a time."""
    raw = 0
    done = 0
    while done < bits:
        position = start + done
        shift = position & 7
        take = min(8 - shift, bits - done)
        byte = int(data[position >> 3])  # a byte array's uint8 would not widen as Python
        raw |= ((byte >> shift) & ((1 << take) - 1)) << done
        done += take
    return raw


@kernel
def field_value(fields_i, fields_f, data, j: int) -> float:
    """The physical value of field ``j`` of ``data``."""
    start = fields_i[j][FI_START]
    bits = fields_i[j][FI_BITS]
    kind = fields_i[j][FI_KIND]
    if kind in (KIND_FLOAT32, KIND_FLOAT64):
        # the IEEE bits as 32-bit words (a double's in two: plain Python ints as well)
        words = np.empty(bits // 32, np.uint32)
        for w in range(bits // 32):
            words[w] = _raw_of(data, start + 32 * w, 32)
        if kind == KIND_FLOAT32:
            return float(words.view(np.float32)[0])
        return words.view(np.float64)[0]
    raw = _raw_of(data, start, bits)
    if fields_i[j][FI_SIGNED] and (raw >> (bits - 1)) & 1:
        raw -= 1 << bits
    if kind == KIND_INTEGER:
        return float(raw)
    return raw * fields_f[j][FF_SCALE] + fields_f[j][FF_OFFSET]


@kernel
def _put(out, start: int, bits: int, raw: int) -> None:
    """OR the low ``bits`` bits of ``raw`` into ``out`` from bit ``start``, a byte at a time."""
    done = 0
    while done < bits:
        position = start + done
        shift = position & 7
        take = min(8 - shift, bits - done)
        out[position >> 3] |= ((raw >> done) & ((1 << take) - 1)) << shift
        done += take


@kernel
def unpack_fields(fields_i, fields_f, data, out) -> None:
    """Every field's physical value of ``data`` into ``out``."""
    for j in range(len(fields_i)):
        out[j] = field_value(fields_i, fields_f, data, j)


@kernel
def check_payload(fields_i, fields_f, signals, data_id: int, data, out) -> int:
    """A frame of the right length: its CRC, its values into ``out``, their ranges. The
    verdict (PAYLOAD_*): the first signal that fails decides between non-finite and out of
    range, as a receiver reports it."""
    if data[0] != profile2_crc_of(data, len(data), data_id):
        return PAYLOAD_CRC_FAILURE
    unpack_fields(fields_i, fields_f, data, out)
    for g in range(len(signals)):
        value = out[int(signals[g][SG_FIELD])]
        if signals[g][SG_IS_FLOAT] != 0.0 and not math.isfinite(value):
            return PAYLOAD_NON_FINITE
        if not signals[g][SG_LOW] <= value <= signals[g][SG_HIGH]:
            return PAYLOAD_OUT_OF_RANGE
    return PAYLOAD_OK


@kernel
def _linear_integer(value: float, scale: float, offset: float) -> float:
    """cantools' LinearIntegerConversion.numeric_scaled_to_raw, step for step."""
    raw = value - offset
    quotient, remainder = divmod(raw, scale)
    return quotient if remainder == 0.0 else raw / scale


@kernel
def pack_payload(
    fields_i,
    fields_f,
    signals,
    data_id: int,
    values,
    counter: int,
    auth: int,
    with_crc: bool,
    out,
) -> tuple[int, int, int]:
    """Saturate ``values`` (the application signals, in order) to their ranges and pack them
    with ``counter`` and ``auth`` into ``out`` (zeroed here), then the CRC if ``with_crc``.
    Returns (status, the signal or field it concerns, a bit mask of saturated signals)."""
    length = len(out)
    for i in range(length):
        out[i] = 0
    saturated = 0
    n = len(signals)
    clamped = np.empty(n)
    for g in range(n):
        v = values[g]
        if not math.isfinite(v):
            return PACK_NON_FINITE, g, saturated
        c = v
        if v < signals[g][SG_MIN]:
            c = signals[g][SG_MIN]
        elif v > signals[g][SG_MAX]:
            c = signals[g][SG_MAX]
        if c != v:
            saturated |= 1 << g
        clamped[g] = c
    for j in range(len(fields_i)):
        source = fields_i[j][FI_SOURCE]
        kind = fields_i[j][FI_KIND]
        bits = fields_i[j][FI_BITS]
        if source >= 0:
            value = clamped[source]
        elif source == SOURCE_COUNTER:
            value = float(counter & 0x0F)
        elif source == SOURCE_AUTH:
            value = float(auth)
        else:
            value = 0.0  # the CRC, filled in last
        start = fields_i[j][FI_START]
        if kind == KIND_FLOAT32:
            single = np.empty(1, np.float32)
            single[0] = value
            _put(out, start, 32, int(single.view(np.uint32)[0]))
            continue
        if kind == KIND_FLOAT64:
            double = np.empty(1, np.float64)
            double[0] = value
            halves = double.view(np.uint32)
            _put(out, start, 32, int(halves[0]))
            _put(out, start + 32, 32, int(halves[1]))
            continue
        if kind == KIND_INTEGER:
            exact = value
        elif kind == KIND_LINEAR:
            exact = (value - fields_f[j][FF_OFFSET]) / fields_f[j][FF_SCALE]
        else:
            exact = _linear_integer(value, fields_f[j][FF_SCALE], fields_f[j][FF_OFFSET])
        rounded = round(exact)
        if not fields_f[j][FF_RAW_LOW] <= rounded <= fields_f[j][FF_RAW_HIGH]:
            return PACK_DOES_NOT_FIT, j, saturated
        _put(out, start, bits, int(rounded))
    if with_crc:
        out[0] = profile2_crc_of(out, length, data_id)
    return PACKED, 0, saturated


# a message's columns in tables joined one after the other (joined_tables): its fields'
# rows, its signals' rows, its E2E data id, its payload length
SPAN_FIELDS_FROM, SPAN_FIELDS_TO, SPAN_SIGNALS_FROM, SPAN_SIGNALS_TO, SPAN_DATA_ID, SPAN_LENGTH = (
    range(6)
)


def joined_tables(codecs: list[MessageCodec]) -> tuple[object, object, object, object]:
    """The tables of several messages one after the other, for a kernel that handles any of
    them in one call: ``(fields_i, fields_f, signals, spans)``, message ``m``'s rows given by
    ``spans[m]`` (the SPAN_* columns)."""
    spans = np.zeros((len(codecs), 6), np.int64)
    fields = signals = 0
    for m, codec in enumerate(codecs):
        spans[m] = (
            fields, fields + len(codec.field_names), signals, signals + len(codec.signal_names),
            codec.data_id, codec.length,
        )  # fmt: skip
        fields += len(codec.field_names)
        signals += len(codec.signal_names)
    if not COMPILED:
        rows = [
            [r for c in codecs for r in getattr(c, t)] for t in ("fields_i", "fields_f", "signals")
        ]
        return (*rows, spans.tolist())
    if not codecs:  # (a node that sends nothing)
        return np.zeros((0, 5), np.int64), np.zeros((0, 4)), np.zeros((0, 6)), spans
    joined = [
        np.ascontiguousarray(np.concatenate([getattr(c, t) for c in codecs]))
        for t in ("fields_i", "fields_f", "signals")
    ]
    return (*joined, spans)
