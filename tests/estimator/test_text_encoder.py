"""The encoder built from the DBC's text alone (tests/support/dbc_text_encoder.py): the logs
of the independent model are only a test of the estimator if our receiver accepts what it
writes for the DBC's reasons, not because it shares our codec."""

from __future__ import annotations

import ast
import random
from pathlib import Path

import pytest

from bench.codec import Catalogue, Receiver
from bench.codec.receiver import Rejection

from ..support import dbc_text_encoder
from ..support.dbc_text_encoder import TextEncoder, crc8_h2f_bitwise


def test_crc_is_autosar_crc8h2f() -> None:
    """The check value of the AUTOSAR CRC library's CRC-8H2F (over "123456789") and its
    zero-data example."""
    assert crc8_h2f_bitwise(b"123456789") == 0xDF
    assert crc8_h2f_bitwise(bytes(4)) == 0x12


def test_it_imports_neither_our_codec_nor_cantools() -> None:
    tree = ast.parse(Path(dbc_text_encoder.__file__).read_text())
    nodes = list(ast.walk(tree))
    modules = {a.name for n in nodes if isinstance(n, ast.Import) for a in n.names}
    modules |= {n.module or "" for n in nodes if isinstance(n, ast.ImportFrom)}
    assert not {m for m in modules if m.startswith(("bench", "cantools"))}, modules


def test_it_reads_every_message_of_the_dbc(catalogue: Catalogue) -> None:
    encoder = TextEncoder()
    messages = encoder.messages
    assert {m.name for m in messages.values()} == set(catalogue.messages)
    for entry in ("Fill", "Hold", "Vent"):
        assert encoder.code("BrakeCylinderPressure3", "ValveState", entry) == catalogue.code(
            "BrakeCylinderPressure3", "ValveState", entry.upper()
        )
    for spec in catalogue:
        text = messages[spec.name]
        assert (text.frame_id, text.length, text.data_id) == (
            spec.frame_id,
            spec.length,
            spec.data_id,
        )


def test_every_frame_is_accepted_and_decodes_to_the_values_given(catalogue: Catalogue) -> None:
    """Random in-range values for every signal of every message, 40 frames each (the
    counter wraps twice), through our bus receiver: all accepted, each value back to within
    half a resolution step."""
    rng = random.Random(7)
    encoder = TextEncoder()
    receiver = Receiver(catalogue)
    count = 0
    for k in range(40):
        for message in encoder.messages.values():
            values = {}
            for sig in message.signals:
                if sig.name in ("CRC", "Counter"):
                    continue
                value = rng.uniform(sig.minimum, sig.maximum)
                if not sig.float_bits:  # a value the field can hold exactly
                    value = sig.offset + sig.factor * round((value - sig.offset) / sig.factor)
                    value = min(max(value, sig.minimum), sig.maximum)
                values[sig.name] = value
            frame_id, data = encoder.encode(message.name, values)
            frame = receiver.decode(frame_id, data, 0.001 * k)
            count += 1
            assert frame is not None, (message.name, receiver.counts())
            assert frame.counter == k % 16
            for name, value in values.items():
                step = next(s.factor for s in message.signals if s.name == name)
                tolerance = 0.5 * step if name != "Distance" else abs(value) * 1e-6
                assert frame.signals[name] == pytest.approx(value, abs=tolerance), name
    assert receiver.accepted == count == 40 * len(catalogue.messages)


def test_a_value_outside_the_dbc_range_is_rejected_by_the_receiver(catalogue: Catalogue) -> None:
    """Both read the same range from the DBC: a raw value the field holds but the range
    does not is encoded on request and rejected as out of range."""
    encoder = TextEncoder()
    receiver = Receiver(catalogue, ["AxleSpeed1"])
    with pytest.raises(ValueError, match="outside"):
        encoder.encode("AxleSpeed1", {"Omega": 400.0})
    frame_id, data = encoder.encode("AxleSpeed1", {"Omega": 400.0}, strict=False)
    assert receiver.decode(frame_id, data, 0.0) is None
    assert receiver.rejected[Rejection.OUT_OF_RANGE] == 1
