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

import math
import struct
from collections.abc import Callable, Mapping

import cantools.database
from cantools.database.conversion import (
    IdentityConversion,
    LinearConversion,
    LinearIntegerConversion,
    NamedSignalConversion,
)

from bench.errors import BenchError


class LayoutError(BenchError, ValueError):
    """A signal the layout does not support, or a value that does not fit its field."""


_FLOAT_FORMATS = {32: struct.Struct("<f"), 64: struct.Struct("<d")}


class Layout:
    """Pack and unpack one message's signals (raw fields, physical values)."""

    __slots__ = ("_fields", "_message", "length", "name", "unpack")

    def __init__(self, message: cantools.database.can.Message) -> None:
        self.name = message.name
        self.length = message.length
        self._message = message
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
        #: ``unpack(payload) -> {signal: physical value}``, compiled (:func:`compile_unpacker`)
        self.unpack: Callable[[bytes], dict[str, float]] = compile_unpacker(self)


#: ``packer(values, counter, saturated, auth) -> payload``: see :func:`compile_packer`
Packer = Callable[[Mapping[str, float], int, "dict[str, int] | None", float], bytes]


def _to_raw_expression(conversion: object, value: str, j: int) -> str | None:
    """Python source of cantools' ``numeric_scaled_to_raw`` of ``conversion`` applied to
    ``value``, its constants named ``S{j}`` / ``O{j}``; None for a conversion this does not
    know (the caller then calls cantools' method itself)."""
    if type(conversion) is IdentityConversion:
        return value if conversion.is_float else f"round({value})"
    if type(conversion) is LinearConversion:
        raw = f"({value} - O{j}) / S{j}"
        return raw if conversion.is_float else f"round({raw})"
    if type(conversion) is LinearIntegerConversion:
        return f"_linear_integer({value}, S{j}, O{j})"
    return None


def _linear_integer(value: float, scale: int, offset: int) -> int:
    """cantools' LinearIntegerConversion.numeric_scaled_to_raw, step for step."""
    raw = value - offset
    quotient, remainder = divmod(raw, scale)
    return round(quotient if remainder == 0 else raw / scale)


def compile_packer(
    layout: Layout,
    signals: tuple,
    *,
    crc: str,
    counter: str,
    auth: str,
    error: type[Exception],
) -> Packer:
    """One message's whole encode as straight-line Python, generated once: read, check and
    saturate every signal of ``signals`` (the catalogue's, in their order), then pack every
    field of ``layout`` (``crc`` as 0, ``counter``, ``auth``). The same values, the same
    bytes and the same errors (``error`` for a value that cannot be sent, LayoutError for a
    raw value that does not fit) as the generic path, in a quarter of its time: the codec is
    what the lock-step spends most on after the physics. tests/test_codec.py holds every
    message to cantools' bytes."""
    namespace: dict[str, object] = {
        "isfinite": math.isfinite,
        "LayoutError": LayoutError,
        "EncodeError": error,
        "_linear_integer": _linear_integer,
        "M": layout.name,
    }
    conversions = {sig.name: sig.conversion for sig in layout._message.signals}
    message = layout.name
    lines = ["def pack(values, counter, saturated, auth):"]
    for i, sig in enumerate(signals):
        name = sig.name
        namespace[f"N{i}"] = name
        namespace[f"LO{i}"], namespace[f"HI{i}"] = sig.minimum, sig.maximum
        namespace[f"K{i}"] = f"{message}.{name}"
        lines += [
            "    try:",
            f"        v{i} = float(values[N{i}])",
            "    except KeyError:",
            f"        raise EncodeError(M + ': signal ' + N{i} + ' missing') from None",
            f"    if not isfinite(v{i}):",
            f"        raise EncodeError(K{i} + ': non-finite value ' + str(v{i}))",
            f"    if v{i} < LO{i}:",
            f"        c{i} = LO{i}",
            f"    elif v{i} > HI{i}:",
            f"        c{i} = HI{i}",
            "    else:",
            f"        c{i} = v{i}",
            f"    if c{i} != v{i} and saturated is not None:",
            f"        saturated[K{i}] = saturated.get(K{i}, 0) + 1",
        ]
    names = {sig.name: i for i, sig in enumerate(signals)}
    lines += [
        f"    if len(values) > {len(signals)}:",
        "        _unknown(values)",
        "    word = 0",
    ]
    for j, (name, start, mask, _bits, _signed, low, high, float_format, to_raw, _) in enumerate(
        layout._fields
    ):
        conversion = conversions[name]
        if isinstance(conversion, NamedSignalConversion):
            conversion = conversion._conversion  # what cantools itself delegates to
        plain = type(conversion) is IdentityConversion and not conversion.is_float
        if name in names:
            source = f"c{names[name]}"
        elif name == crc and plain:
            continue  # a raw 0: the CRC goes in once the rest is packed
        elif name == counter and plain and mask == 0x0F:
            lines.append(f"    word |= (counter & 15) << {start}")
            continue
        elif name in (crc, counter):
            source = "0" if name == crc else "(counter & 0x0F)"
        elif name == auth:
            source = "auth"
        else:
            raise LayoutError(f"{message}.{name}: a field the catalogue does not know")
        namespace[f"S{j}"] = getattr(conversion, "scale", 1)
        namespace[f"O{j}"] = getattr(conversion, "offset", 0)
        expression = _to_raw_expression(conversion, source, j)
        if expression is None:
            namespace[f"R{j}"] = to_raw
            expression = f"R{j}({source})"
        lines.append(f"    r = {expression}")
        if float_format is not None:
            namespace[f"F{j}"] = float_format.pack
            lines.append(f"    r = int.from_bytes(F{j}(r), 'little')")
        else:
            namespace[f"FN{j}"] = f"{message}.{name}"
            lines += [
                f"    if not {low} <= r <= {high}:",
                f"        raise LayoutError(FN{j} + ': raw value ' + str(r) + "
                "' does not fit the field')",
            ]
        lines.append(f"    word |= (r & {mask}) << {start}")
    lines.append(f"    return word.to_bytes({layout.length}, 'little')")
    known = {sig.name for sig in signals} | {crc, counter, auth}

    def _unknown(values: Mapping[str, float]) -> None:
        unknown = set(values) - known
        if unknown:
            raise error(f"{message}: unknown signals {sorted(unknown)}")

    namespace["_unknown"] = _unknown
    exec("\n".join(lines), namespace)
    return namespace["pack"]  # type: ignore[return-value]


def _to_scaled_expression(conversion: object, raw: str, j: int) -> str | None:
    """Python source of cantools' ``raw_to_scaled(raw, False)`` of ``conversion``, its
    constants named ``S{j}`` / ``O{j}``; None for a conversion this does not know."""
    if type(conversion) is IdentityConversion:
        return raw
    if type(conversion) in (LinearConversion, LinearIntegerConversion):
        return f"{raw} * S{j} + O{j}"
    return None


def compile_unpacker(layout: Layout) -> Callable[[bytes], dict[str, float]]:
    """One message's decode as straight-line Python: every field shifted out of the
    payload as one integer, sign-extended or read as IEEE, scaled as cantools scales it
    (tests/test_codec.py holds it to cantools' decoder on random payloads)."""
    namespace: dict[str, object] = {}
    conversions = {sig.name: sig.conversion for sig in layout._message.signals}
    lines = ["def unpack(data):", "    word = int.from_bytes(data, 'little')"]
    names = []
    for j, (name, start, mask, bits, signed, _lo, _hi, float_format, _, to_scaled) in enumerate(
        layout._fields
    ):
        lines.append(f"    r = (word >> {start}) & {mask}")
        if float_format is not None:
            namespace[f"F{j}"] = float_format.unpack
            lines.append(f"    r = F{j}(r.to_bytes({bits // 8}, 'little'))[0]")
        elif signed:
            lines += [f"    if r >> {bits - 1}:", f"        r -= {1 << bits}"]
        conversion = conversions[name]
        if isinstance(conversion, NamedSignalConversion):
            conversion = conversion._conversion  # decode_choices=False: the number
        namespace[f"S{j}"] = getattr(conversion, "scale", 1)
        namespace[f"O{j}"] = getattr(conversion, "offset", 0)
        expression = _to_scaled_expression(conversion, "r", j)
        if expression is None:
            namespace[f"T{j}"] = to_scaled
            expression = f"T{j}(r, False)"
        lines.append(f"    x{j} = {expression}")
        namespace[f"N{j}"] = name
        names.append(f"N{j}: x{j}")
    lines.append("    return {" + ", ".join(names) + "}")
    exec("\n".join(lines), namespace)
    return namespace["unpack"]  # type: ignore[return-value]
