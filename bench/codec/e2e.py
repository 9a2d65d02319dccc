"""AUTOSAR E2E profile 2 style protection: CRC-8-H2F and a 4-bit alive counter.

Layout used by every bench message: byte 0 is the CRC, the low nibble of byte 1 the counter.
The CRC covers bytes 1..n-1 followed by the message's data ID (one data ID per message, where
profile 2 proper would look it up in a 16-entry list by counter value).
"""

from __future__ import annotations

CRC_POLY = 0x2F
COUNTER_MODULO = 16


def _make_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ CRC_POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


#: CRC-8-H2F of every byte value
CRC_TABLE = _make_table()


def crc8_h2f(data: bytes | bytearray, start: int = 0) -> int:
    """CRC-8-H2F (poly 0x2F, init 0xFF, final xor 0xFF) of ``data[start:]``."""
    table = CRC_TABLE
    crc = 0xFF
    for i in range(start, len(data)):
        crc = table[crc ^ data[i]]
    return crc ^ 0xFF


def profile2_crc(payload: bytes | bytearray, data_id: int) -> int:
    """The CRC to put in byte 0 of ``payload``: bytes 1.. followed by the data ID."""
    table = CRC_TABLE
    crc = 0xFF
    for i in range(1, len(payload)):
        crc = table[crc ^ payload[i]]
    crc = table[crc ^ (data_id & 0xFF)]
    return crc ^ 0xFF
