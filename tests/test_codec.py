"""Encode / supervised decode: every rejection reason provoked by a crafted frame."""

from __future__ import annotations

import math
import struct

import cantools.autosar.end_to_end as cantools_e2e
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bench.codec import Catalogue, EncodeError, Encoder, Receiver, Rejection
from bench.codec.e2e import crc8_h2f, profile2_crc
from bench.codec.encoder import encode_payload
from bench.codec.kernels import LayoutError


def axle(catalogue: Catalogue, omega: float = 123.45) -> dict[str, float]:
    """AxleSpeed values of a working sensor."""
    return {"SensorStatus": catalogue.code("AxleSpeed", "SensorStatus", "OK"), "Omega": omega}


def test_crc_matches_cantools_profile2_reference(catalogue: Catalogue) -> None:
    encoder = Encoder(catalogue)
    for spec in catalogue:
        values = {s.name: s.minimum for s in spec.signals}
        _, payload = encoder.encode(spec.name, values)
        assert payload[0] == cantools_e2e.compute_profile2_crc(payload, spec.data_id)


def test_crc8_h2f_check_value() -> None:
    # AUTOSAR SWS CRC library: CRC-8-H2F of "123456789" is 0xDF
    assert crc8_h2f(b"123456789") == 0xDF


def test_round_trip_and_counter_sequence(catalogue: Catalogue) -> None:
    encoder, receiver = Encoder(catalogue), Receiver(catalogue)
    counters = []
    for i in range(20):
        frame_id, payload = encoder.encode("AxleSpeed1", axle(catalogue))
        frame = receiver.decode(frame_id, payload, i * 0.01)
        assert frame is not None
        assert frame.signals["Omega"] == pytest.approx(123.45, abs=0.005)
        counters.append(frame.counter)
    assert counters == [i % 16 for i in range(20)]
    assert receiver.accepted == 20 and receiver.rejected_total == 0


def _fresh(catalogue: Catalogue) -> tuple[Encoder, Receiver]:
    encoder, receiver = Encoder(catalogue), Receiver(catalogue)
    frame_id, payload = encoder.encode("AxleSpeed1", axle(catalogue))
    assert receiver.decode(frame_id, payload, 0.0) is not None
    return encoder, receiver


def _with_crc(payload: bytes | bytearray, data_id: int) -> bytes:
    out = bytearray(payload)
    out[0] = profile2_crc(out, data_id)
    return bytes(out)


def test_unknown_id(catalogue: Catalogue) -> None:
    _, receiver = _fresh(catalogue)
    assert receiver.decode(0x7FF, b"\x00" * 8, 0.01) is None
    assert receiver.rejected[Rejection.UNKNOWN_ID] == 1


@pytest.mark.parametrize("length", [0, 3, 5, 8])
def test_wrong_dlc(catalogue: Catalogue, length: int) -> None:
    _, receiver = _fresh(catalogue)
    assert receiver.decode(0x110, bytes(length), 0.01) is None
    assert receiver.rejected[Rejection.WRONG_DLC] == 1


def test_crc_failure(catalogue: Catalogue) -> None:
    encoder, receiver = _fresh(catalogue)
    frame_id, payload = encoder.encode("AxleSpeed1", axle(catalogue))
    corrupt = bytearray(payload)
    corrupt[2] ^= 0x01
    assert receiver.decode(frame_id, bytes(corrupt), 0.01) is None
    assert receiver.rejected[Rejection.CRC_FAILURE] == 1


def test_crc_with_wrong_data_id_fails(catalogue: Catalogue) -> None:
    # a frame protected with another message's data ID (masquerading) fails the check
    encoder, receiver = _fresh(catalogue)
    frame_id, payload = encoder.encode("AxleSpeed1", axle(catalogue))
    assert receiver.decode(frame_id, _with_crc(payload, 18), 0.01) is None
    assert receiver.rejected[Rejection.CRC_FAILURE] == 1


def test_counter_repeat(catalogue: Catalogue) -> None:
    encoder, receiver = _fresh(catalogue)
    frame_id, payload = encoder.encode("AxleSpeed1", axle(catalogue))
    assert receiver.decode(frame_id, payload, 0.01) is not None
    assert receiver.decode(frame_id, payload, 0.02) is None
    assert receiver.rejected[Rejection.COUNTER_REPEAT] == 1


def test_small_counter_gap_counts_lost_frames_but_accepts(catalogue: Catalogue) -> None:
    encoder, receiver = _fresh(catalogue)
    encoder.encode("AxleSpeed1", axle(catalogue))  # lost on the way
    frame_id, payload = encoder.encode("AxleSpeed1", axle(catalogue))
    assert receiver.decode(frame_id, payload, 0.02) is not None
    assert receiver.lost("AxleSpeed1") == 1


def test_counter_jump_rejected_then_resynchronised(catalogue: Catalogue) -> None:
    encoder, receiver = _fresh(catalogue)
    frame_id, payload = encoder.encode("AxleSpeed1", axle(catalogue), counter=7)  # last was 0
    assert receiver.decode(frame_id, payload, 0.01) is None
    assert receiver.rejected[Rejection.COUNTER_JUMP] == 1
    frame_id, payload = encoder.encode("AxleSpeed1", axle(catalogue), counter=8)
    assert receiver.decode(frame_id, payload, 0.02) is not None


def test_counter_backwards_is_a_jump(catalogue: Catalogue) -> None:
    encoder, receiver = _fresh(catalogue)  # counter 0 seen
    frame_id, payload = encoder.encode("AxleSpeed1", axle(catalogue), counter=15)
    assert receiver.decode(frame_id, payload, 0.01) is None
    assert receiver.rejected[Rejection.COUNTER_JUMP] == 1


def test_out_of_range_raw_value(catalogue: Catalogue) -> None:
    _, receiver = _fresh(catalogue)
    spec = catalogue["AxleSpeed1"]
    raw = bytearray(4)
    raw[1] = 1  # next counter
    struct.pack_into("<H", raw, 2, 40000)  # 400 rad/s, DBC range ends at 300
    assert receiver.decode(spec.frame_id, _with_crc(raw, spec.data_id), 0.01) is None
    assert receiver.rejected[Rejection.OUT_OF_RANGE] == 1


def test_non_finite_float_signal(catalogue: Catalogue) -> None:
    encoder, receiver = Encoder(catalogue), Receiver(catalogue)
    frame_id, payload = encoder.encode("GroundTruthTrain", {"Speed": 10.0, "Distance": 5.0})
    assert receiver.decode(frame_id, payload, 0.0) is not None
    spec = catalogue["GroundTruthTrain"]
    for i, bad in enumerate((math.nan, math.inf, -math.inf), start=1):
        raw = bytearray(payload)
        raw[1] = (raw[1] & 0xF0) | i
        struct.pack_into("<f", raw, 4, bad)
        assert receiver.decode(frame_id, _with_crc(raw, spec.data_id), 0.01 * i) is None
    assert receiver.rejected[Rejection.NON_FINITE] == 3


def test_timeout_counted_once_per_outage_and_validity(catalogue: Catalogue) -> None:
    encoder, receiver = _fresh(catalogue)  # frame at t = 0, cycle 10 ms, timeout 3 cycles
    assert receiver.valid("AxleSpeed1", 0.025)
    assert receiver.signal_valid("AxleSpeed1", "Omega", 0.025)
    assert receiver.check_timeouts(0.025) == []
    assert receiver.check_timeouts(0.031) == ["AxleSpeed1"]
    assert receiver.check_timeouts(0.5) == []  # same outage
    assert not receiver.valid("AxleSpeed1", 0.031)
    assert receiver.rejected[Rejection.TIMEOUT] == 1
    # the sender comes back (restarted: counter starts afresh) -> accepted, valid again
    frame_id, payload = encoder.encode("AxleSpeed1", axle(catalogue), counter=9)
    assert receiver.decode(frame_id, payload, 0.6) is not None
    assert receiver.valid("AxleSpeed1", 0.6)


def test_never_received_is_invalid_not_a_timeout(catalogue: Catalogue) -> None:
    receiver = Receiver(catalogue, ["BrakeCommand"])
    assert not receiver.valid("BrakeCommand", 10.0)
    assert receiver.age("BrakeCommand", 10.0) == math.inf
    assert receiver.check_timeouts(10.0) == []


def test_unsubscribed_known_frames_are_ignored_not_rejected(catalogue: Catalogue) -> None:
    encoder, receiver = Encoder(catalogue), Receiver(catalogue, ["AxleSpeed1"])
    frame_id, payload = encoder.encode("AxleSpeed2", axle(catalogue))
    assert receiver.decode(frame_id, payload, 0.0) is None
    assert receiver.ignored == 1 and receiver.rejected_total == 0


def test_every_frame_lands_in_exactly_one_bucket(catalogue: Catalogue) -> None:
    encoder, receiver = Encoder(catalogue), Receiver(catalogue, ["AxleSpeed1"])
    frames = [encoder.encode("AxleSpeed1", axle(catalogue)) for _ in range(3)]
    frames += [
        encoder.encode("AxleSpeed2", axle(catalogue)),
        (0x7FE, b"\x01"),
        (0x110, b"\x00\x00"),
    ]
    frames.append(frames[0])  # repeat
    for i, (frame_id, payload) in enumerate(frames):
        receiver.decode(frame_id, payload, i * 0.01)
    counts = receiver.counts()
    assert counts["received"] == len(frames)
    assert counts["accepted"] + counts["ignored"] + receiver.rejected_total == len(frames)


def test_encoder_refuses_non_finite_and_unknown(catalogue: Catalogue) -> None:
    encoder = Encoder(catalogue)
    with pytest.raises(EncodeError, match="non-finite"):
        encoder.encode("AxleSpeed1", axle(catalogue, math.nan))
    with pytest.raises(EncodeError, match="missing"):
        encoder.encode("AxleSpeed1", {"Omega": 1.0})
    with pytest.raises(EncodeError, match="unknown"):
        encoder.encode("AxleSpeed1", {**axle(catalogue, 1.0), "Speed": 2.0})
    with pytest.raises(KeyError):
        encoder.encode("NoSuchMessage", {})


def test_encoder_saturates_to_range_and_counts(catalogue: Catalogue) -> None:
    encoder, receiver = Encoder(catalogue), Receiver(catalogue)
    frame_id, payload = encoder.encode("AxleSpeed1", axle(catalogue, 1e6))
    frame = receiver.decode(frame_id, payload, 0.0)
    assert frame is not None and frame.signals["Omega"] == pytest.approx(300.0)
    assert encoder.saturated == {"AxleSpeed1.Omega": 1}


def _message_values(catalogue: Catalogue):
    specs = list(catalogue)

    @st.composite
    def strategy(draw):
        spec = draw(st.sampled_from(specs))
        values = {
            s.name: draw(st.floats(s.minimum, s.maximum, allow_nan=False, width=64))
            for s in spec.signals
        }
        return spec, values

    return strategy()


@settings(max_examples=400, deadline=None)
@given(data=st.data())
def test_decode_encode_round_trip_within_one_step(catalogue: Catalogue, data) -> None:
    spec, values = data.draw(_message_values(catalogue))
    encoder, receiver = Encoder(catalogue), Receiver(catalogue)
    frame_id, payload = encoder.encode(spec.name, values)
    assert len(payload) == spec.length
    frame = receiver.decode(frame_id, payload, 0.0)
    assert frame is not None, receiver.counts()
    for sig in spec.signals:
        got, want = frame.signals[sig.name], values[sig.name]
        tolerance = abs(want) * 1e-6 + 1e-3 if sig.is_float else sig.scale
        assert abs(got - want) <= tolerance, (spec.name, sig.name, want, got)


@settings(max_examples=400, deadline=None)
@given(data=st.data())
def test_a_row_packs_the_bytes_cantools_packs(catalogue: Catalogue, data) -> None:
    """A message's values given as a row (its application signals in the catalogue's
    order, as the compiled nodes publish them) against cantools' encoder of the same
    values by name; a secured message's MAC is then 0 (no signer)."""
    spec, values = data.draw(_message_values(catalogue))
    counter = data.draw(st.integers(0, 15))
    row = np.array([values[name] for name in spec.codec.signal_names])
    _, ours = Encoder(catalogue).encode(spec.name, row, counter=counter)
    extra = {"CRC": 0, "Counter": counter}
    if spec.auth_byte is not None:
        extra["Authenticator"] = 0
    theirs = spec.dbc.encode(values | extra, scaling=True, padding=False, strict=False)
    assert ours[1:] == theirs[1:], (spec.name, values)
    assert ours[0] == cantools_e2e.compute_profile2_crc(ours, spec.data_id)


def test_a_bad_row_is_an_encode_error(catalogue: Catalogue) -> None:
    """A row of the wrong length or type, or with a NaN, is refused naming the message
    (and the signal); a value beyond the range is saturated and counted as from a dict."""
    encoder = Encoder(catalogue)
    ok = catalogue.code("AxleSpeed", "SensorStatus", "OK")
    names = catalogue["AxleSpeed1"].codec.signal_names
    good = {"SensorStatus": float(ok), "Omega": 12.5}
    with pytest.raises(EncodeError, match=r"AxleSpeed1: a row of 2 float64 values"):
        encoder.encode("AxleSpeed1", np.zeros(3))
    with pytest.raises(EncodeError, match="got int64"):
        encoder.encode("AxleSpeed1", np.zeros(2, np.int64))

    def row(omega: float) -> np.ndarray:
        return np.array([good[n] if n != "Omega" else omega for n in names])

    with pytest.raises(EncodeError, match=r"AxleSpeed1\.Omega: non-finite"):
        encoder.encode("AxleSpeed1", row(math.nan))
    _, payload = encoder.encode("AxleSpeed1", row(1e6))
    frame = Receiver(catalogue).decode(catalogue["AxleSpeed1"].frame_id, payload, 0.0)
    assert frame is not None and frame.signals["Omega"] == pytest.approx(300.0)
    assert encoder.saturated == {"AxleSpeed1.Omega": 1}
    # a secured message's row, through the signer's path, is checked the same way
    with pytest.raises(EncodeError, match="BrakeCommand: a row of"):
        encode_payload(catalogue["BrakeCommand"], np.zeros(1), 0)


@settings(max_examples=600, deadline=None)
@given(data=st.data())
def test_compiled_packer_packs_the_bytes_cantools_packs(catalogue: Catalogue, data) -> None:
    """The codec's pack kernel of every message against cantools' own encoder, and the
    CRC against cantools' AUTOSAR profile 2."""
    spec, values = data.draw(_message_values(catalogue))
    counter = data.draw(st.integers(0, 15))
    auth = data.draw(st.integers(0, (1 << 24) - 1)) if spec.auth_byte is not None else None
    given = values if auth is None else values | {"Authenticator": auth}
    ours = encode_payload(spec, given, counter)
    extra = {"CRC": 0, "Counter": counter}
    if auth is not None:
        extra["Authenticator"] = auth
    theirs = spec.dbc.encode(values | extra, scaling=True, padding=False, strict=False)
    assert ours[1:] == theirs[1:], (spec.name, values)
    assert ours[0] == cantools_e2e.compute_profile2_crc(ours, spec.data_id)


@settings(max_examples=600, deadline=None)
@given(data=st.data())
def test_codec_unpacks_what_cantools_unpacks(catalogue: Catalogue, data) -> None:
    """Any payload of the right length, random bits included (NaN floats, raw values out
    of the DBC range): the same physical values as cantools' decoder."""
    spec = data.draw(st.sampled_from(list(catalogue)))
    payload = data.draw(st.binary(min_size=spec.length, max_size=spec.length))
    ours = spec.codec.unpack(payload)
    theirs = spec.dbc.decode(payload, decode_choices=False, scaling=True)
    assert ours.keys() == theirs.keys()
    for name, value in theirs.items():
        both_nan = isinstance(value, float) and math.isnan(value) and math.isnan(ours[name])
        assert both_nan or ours[name] == value, (spec.name, name, payload.hex())


def test_packer_refuses_a_raw_value_beyond_its_field() -> None:
    """A DBC whose physical range is wider than its bit field (ours never is: the catalogue
    checks the ranges) gets a LayoutError, not a wrapped-around value."""
    from cantools.database.can import Message, Signal
    from cantools.database.conversion import BaseConversion

    from bench.codec.catalogue import SignalSpec
    from bench.codec.kernels import message_codec

    wide = Signal("Wide", 8, 4, conversion=BaseConversion.factory(1, 0), minimum=0, maximum=100)
    crc = Signal("CRC", 0, 8)
    message = Message(0x10, "Test", 2, [crc, wide], strict=False)
    signal = SignalSpec("Wide", 0.0, 100.0, 1.0, 0.0, False, "")
    codec = message_codec(message, (signal,), 7, crc="CRC", counter="Counter", auth="Auth")
    spec = type("Spec", (), {"name": "Test", "codec": codec, "auth_byte": None, "data_id": 7})
    payload = encode_payload(spec, {"Wide": 15.0}, 0)
    assert payload[1] == 15 and payload[0] == profile2_crc(payload, 7)
    with pytest.raises(LayoutError, match=r"Test\.Wide: raw value does not fit"):
        encode_payload(spec, {"Wide": 16.0}, 0)
