"""An encoder written from the DBC's text alone, to make logs that are not our codec's.

It reads ``dbc/bench.dbc`` as text (``BO_`` / ``SG_`` lines, the ``E2EDataID`` attributes,
``SIG_VALTYPE_``) and follows the E2E rule the catalogue's comment states: byte 0 is a
CRC-8-H2F (AUTOSAR: polynomial 0x2F, initial value 0xFF, final XOR 0xFF) over bytes 1..n-1
followed by the message's data ID, and ``Counter`` (the low nibble of byte 1) counts 0..15.
It imports neither ``bench.codec`` nor cantools on purpose: a log it writes tests the
estimator against the DBC, not against our own encoder's reading of it.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

DBC_PATH = Path(__file__).resolve().parents[2] / "dbc" / "bench.dbc"

_BO = re.compile(r"^BO_\s+(\d+)\s+(\w+)\s*:\s*(\d+)\s+(\w+)")
_SG = re.compile(
    r"^\s*SG_\s+(\w+)\s*:\s*(\d+)\|(\d+)@([01])([+-])\s*"
    r"\(([^,]+),([^)]+)\)\s*\[([^|]+)\|([^\]]+)\]"
)
_DATA_ID = re.compile(r'^BA_\s+"E2EDataID"\s+BO_\s+(\d+)\s+(\d+)\s*;')
_DATA_ID_DEFAULT = re.compile(r'^BA_DEF_DEF_\s+"E2EDataID"\s+(\d+)\s*;')
_VALTYPE = re.compile(r"^SIG_VALTYPE_\s+(\d+)\s+(\w+)\s*:\s*([12])\s*;")
_VAL = re.compile(r"^VAL_\s+(\d+)\s+(\w+)\s+(.*);")
_VAL_ENTRY = re.compile(r'(\d+)\s+"([^"]*)"')


@dataclass(frozen=True)
class TextSignal:
    name: str
    start: int
    length: int
    signed: bool
    factor: float
    offset: float
    minimum: float
    maximum: float
    float_bits: int = 0  # 32 or 64 for an IEEE float signal (SIG_VALTYPE_)


@dataclass(frozen=True)
class TextMessage:
    name: str
    frame_id: int
    length: int
    data_id: int
    signals: tuple[TextSignal, ...]
    values: dict[str, dict[str, int]]  # signal -> VAL_ entry name -> code


def crc8_h2f_bitwise(data: bytes) -> int:
    """CRC-8-H2F bit by bit (no table): poly 0x2F, init 0xFF, final XOR 0xFF."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x2F) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def parse_dbc_text(text: str) -> dict[str, TextMessage]:
    """The messages of a DBC text (little-endian signals only, as the bench uses)."""
    raw: dict[int, tuple[str, int, list[TextSignal]]] = {}
    data_ids: dict[int, int] = {}
    floats: dict[tuple[int, str], int] = {}
    tables: dict[int, dict[str, dict[str, int]]] = {}
    default_id = 0
    current: int | None = None
    for line in text.splitlines():
        if m := _BO.match(line):
            current = int(m.group(1))
            raw[current] = (m.group(2), int(m.group(3)), [])
        elif (m := _SG.match(line)) and current is not None:
            if m.group(4) != "1":
                raise ValueError(f"{m.group(1)}: only little-endian (@1) signals are supported")
            raw[current][2].append(
                TextSignal(
                    name=m.group(1),
                    start=int(m.group(2)),
                    length=int(m.group(3)),
                    signed=m.group(5) == "-",
                    factor=float(m.group(6)),
                    offset=float(m.group(7)),
                    minimum=float(m.group(8)),
                    maximum=float(m.group(9)),
                )
            )
        elif not line.strip():
            current = None
        elif m := _DATA_ID.match(line):
            data_ids[int(m.group(1))] = int(m.group(2))
        elif m := _DATA_ID_DEFAULT.match(line):
            default_id = int(m.group(1))
        elif m := _VALTYPE.match(line):
            floats[int(m.group(1)), m.group(2)] = 32 if m.group(3) == "1" else 64
        elif m := _VAL.match(line):
            entries = {name: int(code) for code, name in _VAL_ENTRY.findall(m.group(3))}
            tables.setdefault(int(m.group(1)), {})[m.group(2)] = entries
    out: dict[str, TextMessage] = {}
    for frame_id, (name, length, signals) in raw.items():
        sigs = tuple(
            TextSignal(**{**s.__dict__, "float_bits": floats.get((frame_id, s.name), 0)})
            for s in signals
        )
        data_id = data_ids.get(frame_id, default_id)
        out[name] = TextMessage(name, frame_id, length, data_id, sigs, tables.get(frame_id, {}))
    return out


class TextEncoder:
    """Encodes the DBC's messages: physical values in, (frame id, payload) out.

    Values must be inside the signal's DBC range (a ValueError otherwise) unless
    ``strict`` is False, which puts the raw value in the field as it comes (to make frames
    a receiver must reject)."""

    def __init__(self, dbc_path: str | Path = DBC_PATH) -> None:
        self.messages = parse_dbc_text(Path(dbc_path).read_text())
        self._counters: dict[str, int] = {}

    def code(self, message: str, signal: str, entry: str) -> int:
        """The code of a signal's VAL_ entry, by its name in the DBC (``"Vent"``)."""
        return self.messages[message].values[signal][entry]

    def encode(
        self, name: str, values: Mapping[str, float], *, strict: bool = True
    ) -> tuple[int, bytes]:
        message = self.messages[name]
        counter = (self._counters.get(name, -1) + 1) % 16
        self._counters[name] = counter
        word = 0
        for sig in message.signals:
            if sig.name == "CRC":
                continue
            value = counter if sig.name == "Counter" else float(values.get(sig.name, 0.0))
            if strict and not sig.minimum <= value <= sig.maximum:
                raise ValueError(
                    f"{name}.{sig.name} = {value} outside [{sig.minimum}, {sig.maximum}]"
                )
            mask = (1 << sig.length) - 1
            if sig.float_bits:
                fmt = "<f" if sig.float_bits == 32 else "<d"
                raw = int.from_bytes(struct.pack(fmt, value), "little")
            else:
                raw = round((value - sig.offset) / sig.factor)
                if sig.signed and raw < 0:
                    raw += 1 << sig.length
            word |= (raw & mask) << sig.start
        payload = bytearray(word.to_bytes(message.length, "little"))
        payload[0] = crc8_h2f_bitwise(bytes(payload[1:]) + bytes([message.data_id & 0xFF]))
        return message.frame_id, bytes(payload)
