"""Property tests of the codec under arbitrary input (what tests/test_codec.py does not cover).

* any frame (identifier 0..0x7FF, 0..8 bytes) given to :meth:`Receiver.decode` never raises
  and lands in exactly one bucket, whatever the subscription and the receiver's state;
* any payload of a message's length with a valid CRC (its own E2E data ID) decodes to values
  inside the DBC range, or is rejected ``out_of_range`` / ``non_finite``, exactly as the
  values say;
* the flood generator's classes land in the buckets they are labelled for.
"""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bench.codec import Catalogue, Receiver, Rejection
from bench.codec.e2e import profile2_crc
from tests.support.flood import LETTERS, RATE, class_buckets, consumed, make_flood

CATALOGUE = Catalogue.load()
NAMES = sorted(CATALOGUE.messages)
KNOWN_IDS = sorted(CATALOGUE.by_id)

#: Identifiers: mostly the catalogue's (where the interesting paths are), any 11-bit one too.
frame_ids = st.one_of(st.sampled_from(KNOWN_IDS), st.integers(0, 0x7FF))
payloads = st.binary(min_size=0, max_size=8)


def _buckets(receiver: Receiver) -> dict[str, int]:
    counts = receiver.counts()
    counts.pop("received")
    counts.pop("rejected_timeout")
    return counts


@settings(max_examples=300, deadline=None)
@given(
    subscribe=st.one_of(st.none(), st.lists(st.sampled_from(NAMES), unique=True)),
    frames=st.lists(
        st.tuples(frame_ids, payloads, st.floats(0.0, 0.2, allow_nan=False)), max_size=60
    ),
)
def test_any_frame_lands_in_exactly_one_bucket(subscribe, frames) -> None:
    receiver = Receiver(CATALOGUE, subscribe)
    t = 0.0
    for frame_id, data, dt in frames:
        t += dt
        before = _buckets(receiver)
        frame = receiver.decode(frame_id, data, t)
        after = _buckets(receiver)
        moved = {k: after[k] - before[k] for k in after if after[k] != before[k]}
        assert list(moved.values()) == [1], (frame_id, data.hex(), moved)
        (bucket,) = moved
        assert (frame is not None) == (bucket == "accepted")
        if frame_id not in CATALOGUE.by_id:
            assert bucket == "rejected_unknown_id"
        receiver.check_timeouts(t)  # time passing must not disturb the frame buckets
    counts = receiver.counts()
    assert counts["received"] == len(frames)
    assert counts["received"] == sum(_buckets(receiver).values())


def _with_crc(spec, raw: bytes) -> bytes:
    data = bytearray(raw)
    data[0] = profile2_crc(data, spec.data_id)
    return bytes(data)


@settings(max_examples=1500, deadline=None)
@given(name=st.sampled_from(NAMES), data=st.data())
def test_valid_crc_random_payload_is_in_range_or_rejected_for_it(name, data) -> None:
    spec = CATALOGUE[name]
    payload = _with_crc(spec, data.draw(st.binary(min_size=spec.length, max_size=spec.length)))
    receiver = Receiver(CATALOGUE, [name])  # fresh: no counter to repeat or jump
    frame = receiver.decode(spec.frame_id, payload, 0.0)
    values = spec.codec.unpack(payload)
    non_finite = [s.name for s in spec.signals if s.is_float and not math.isfinite(values[s.name])]
    beyond = [
        s.name
        for s in spec.signals
        if math.isfinite(values[s.name])
        and not s.minimum - 0.5 * s.scale <= values[s.name] <= s.maximum + 0.5 * s.scale
    ]
    rejected = {r for r, n in receiver.rejected.items() if n}
    if frame is not None:
        assert not non_finite and not beyond and not rejected
        for sig in spec.signals:
            value = frame.signals[sig.name]
            assert math.isfinite(value)
            assert sig.minimum - 0.5 * sig.scale <= value <= sig.maximum + 0.5 * sig.scale
    else:
        # the first problem signal in DBC order decides which of the two it is
        first = next(s.name for s in spec.signals if s.name in non_finite or s.name in beyond)
        want = Rejection.NON_FINITE if first in non_finite else Rejection.OUT_OF_RANGE
        assert rejected == {want}, (name, payload.hex(), rejected)


@settings(max_examples=300, deadline=None)
@given(name=st.sampled_from(NAMES), raw=st.binary(min_size=1, max_size=8), flip=st.integers(1, 255))
def test_a_wrong_crc_is_always_a_crc_failure(name, raw, flip) -> None:
    spec = CATALOGUE[name]
    raw = (raw * 8)[: spec.length]
    data = bytearray(_with_crc(spec, raw))
    data[0] ^= flip
    receiver = Receiver(CATALOGUE, [name])
    assert receiver.decode(spec.frame_id, bytes(data), 0.0) is None
    assert receiver.rejected[Rejection.CRC_FAILURE] == 1


@pytest.mark.parametrize(
    ("node", "segment"),
    [
        ("Plant", "plant"),
        ("BrakeUnit", "vehicle"),
        ("Estimator", "vehicle"),
        ("Gateway", "plant"),
        ("Recorder", "plant"),  # takes GroundTruthTrain: a float signal, NaN and infinities
    ],
)
def test_flood_classes_land_where_labelled(node: str, segment: str) -> None:
    flood = make_flood(CATALOGUE, node, segment, 20_000, seed=1)
    assert flood.subscribe == consumed(CATALOGUE, node, segment)
    assert sum(flood.counts.values()) == len(flood) == 20_000
    buckets = class_buckets(CATALOGUE, flood)
    bucket_of = {
        "valid": "accepted",
        "unknown_id": "rejected_unknown_id",
        "wrong_dlc": "rejected_wrong_dlc",
        "ignored": "ignored",
        "bad_crc": "rejected_crc_failure",
        "counter_repeat": "rejected_counter_repeat",
        "counter_jump": "rejected_counter_jump",
        "out_of_range": "rejected_out_of_range",
        "non_finite": "rejected_non_finite",
    }
    floats = any(s.is_float for name in flood.subscribe for s in CATALOGUE[name].signals)
    assert ("non_finite" in flood.counts) == floats
    assert set(flood.counts) | {"non_finite"} == set(bucket_of) | {"random"}
    assert set(LETTERS) < set(flood.counts)
    for label, bucket in bucket_of.items():
        if label in buckets:
            assert dict(buckets[label]) == {bucket: flood.counts[label]}, label
    # the random class: mostly unknown identifiers, the rest wherever its bytes put it
    assert buckets["random"]["rejected_unknown_id"] > 0.9 * flood.counts["random"]
    # every subscribed message has an accepted frame at least every 10 ms at the flood's
    # rate: far inside a 30 ms timeout (see tests/reliability/test_malformed.py)
    last: dict[int, int] = {}
    for i, ((frame_id, _), label) in enumerate(zip(flood.frames, flood.labels, strict=True)):
        if label == "valid":
            assert i - last.get(frame_id, 0) <= 0.010 * RATE, (frame_id, i)
            last[frame_id] = i
    assert len(last) == len(flood.subscribe)
    # deterministic: the same seed gives the same frames
    assert make_flood(CATALOGUE, node, segment, 20_000, seed=1).frames == flood.frames
