"""A whole log decoded at once (bench.codec.batch) against a Receiver decoding it frame by
frame: the same accepted frames, values, counters and rejections, on a stream with every
kind of fault a log can hold."""

from __future__ import annotations

import random
import struct

import numpy as np
import pytest

from bench.codec import Catalogue, Encoder, Receiver, Rejection
from bench.codec.batch import decode_log
from bench.codec.e2e import profile2_crc

Frames = list[tuple[float, int, bytes]]


def _with_crc(payload: bytearray, data_id: int) -> bytes:
    payload[0] = profile2_crc(payload, data_id)
    return bytes(payload)


def faulty_stream(catalogue: Catalogue, seed: int, n: int = 6000) -> Frames:
    """Frames of every message with values across their ranges, and: payloads corrupted
    (CRC wrong), random payloads with a right CRC (values out of range), NaN in a float
    signal, wrong lengths, unknown identifiers, repeated, skipped and jumping counters,
    and silences longer than a message's timeout."""
    rng = random.Random(seed)
    encoder = Encoder(catalogue)
    specs = list(catalogue)
    counters = {spec.name: 0 for spec in specs}
    frames: Frames = []
    t = 0.0
    for _ in range(n):
        t += 0.001 * rng.choice([1, 1, 1, 2, 3, 400])
        spec = rng.choice(specs)
        values = {s.name: rng.uniform(s.minimum, s.maximum) for s in spec.signals}
        step = rng.choices([1, 0, 2, 3, 7], weights=[85, 4, 4, 3, 4])[0]
        counters[spec.name] = (counters[spec.name] + step) % 16
        frame_id, payload = encoder.encode(spec.name, values, counter=counters[spec.name])
        data = bytearray(payload)
        fault = rng.random()
        if fault < 0.04:
            data[rng.randrange(1, len(data))] ^= 1 << rng.randrange(8)  # CRC now wrong
        elif fault < 0.08:
            data[1:] = bytes(rng.randrange(256) for _ in range(len(data) - 1))
            data = bytearray(_with_crc(data, spec.data_id))
        elif fault < 0.10:
            data = data[: rng.randrange(len(data))]
        elif fault < 0.12:
            frame_id = 0x7F0 + rng.randrange(8)
        elif fault < 0.16:
            data = bytearray(_with_nan(spec, data))
        frames.append((t, frame_id, bytes(data)))
    return frames


def _with_nan(spec, data: bytearray) -> bytes:
    """The payload with its first float signal NaN, CRC right (unchanged if it has none)."""
    codec = spec.codec
    for name, (start, bits, *_rest) in zip(
        codec.field_names, np.asarray(codec.fields_i).tolist(), strict=True
    ):
        if spec.signal(name).is_float if name in {s.name for s in spec.signals} else False:
            word = int.from_bytes(data, "little")
            nan = int.from_bytes(struct.pack("<f", float("nan")), "little")
            word = (word & ~(((1 << bits) - 1) << start)) | (nan << start)
            return _with_crc(bytearray(word.to_bytes(len(data), "little")), spec.data_id)
    return bytes(data)


def frame_by_frame(frames: Frames, catalogue: Catalogue) -> tuple[dict, dict, dict]:
    """What a Receiver of every message makes of ``frames``: accepted (times, values) and
    (times, counters) of every frame of the right length, per message; rejections."""
    receiver = Receiver(catalogue)
    accepted: dict[str, tuple[list, dict]] = {}
    raw: dict[str, tuple[list, list]] = {}
    for ts, frame_id, data in frames:
        spec = catalogue.by_id.get(frame_id)
        if spec is not None and len(data) == spec.length:
            times, counters = raw.setdefault(spec.name, ([], []))
            times.append(ts)
            counters.append(data[1] & 0x0F)
        frame = receiver.decode(frame_id, data, ts)
        if frame is not None:
            times, values = accepted.setdefault(frame.name, ([], {}))
            times.append(ts)
            for key, value in frame.signals.items():
                values.setdefault(key, []).append(value)
    rejected = {r: n for r, n in receiver.rejected.items() if r is not Rejection.TIMEOUT}
    return accepted, raw, rejected


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_a_faulty_log_decodes_as_a_receiver_decodes_it(catalogue: Catalogue, seed: int) -> None:
    frames = faulty_stream(catalogue, seed)
    accepted, raw, rejected = frame_by_frame(frames, catalogue)
    decoded = decode_log(frames, catalogue)
    assert decoded.rejected == rejected
    # the stream holds every fault, so every reason is exercised (but the MAC checks: a
    # log is decoded without a key, as by a receiver without a verifier)
    unkeyed = set(Rejection) - {Rejection.AUTH_FAILURE, Rejection.REPLAY, Rejection.TIMEOUT}
    assert {r for r, n in rejected.items() if n} == unkeyed
    assert set(raw) == set(decoded.messages)
    for name, (times, counters) in raw.items():
        message = decoded.messages[name]
        np.testing.assert_array_equal(message.all_times, times)
        np.testing.assert_array_equal(message.all_counters, counters)
    assert set(accepted) == {n for n, m in decoded.messages.items() if m.times.size}
    for name, (times, values) in accepted.items():
        message = decoded.messages[name]
        np.testing.assert_array_equal(message.times, times)
        assert set(message.signals) == set(values)
        for signal, column in values.items():
            expected = np.asarray(column)
            assert message.signals[signal].dtype.kind == expected.dtype.kind, signal
            np.testing.assert_array_equal(message.signals[signal], expected, err_msg=signal)


def test_an_empty_log_decodes_to_nothing(catalogue: Catalogue) -> None:
    decoded = decode_log([], catalogue)
    assert decoded.messages == {} and decoded.frames == 0 and not any(decoded.rejected.values())
