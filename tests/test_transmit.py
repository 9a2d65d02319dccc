"""A node's transmissions packed in one call (bench.runtime.transmit) against the encoder
frame by frame and the schedule as documented: the same frames, errors and counts."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bench.codec import Catalogue, EncodeError, Encoder
from bench.codec.secoc import Signer
from bench.runtime.transmit import Transmitter

TOLERANCE = 0.0005


def _sent(transmitter: Transmitter, now: float, catalogue: Catalogue) -> list[str]:
    frames, errors = transmitter.transmit(now)
    assert not errors
    return [catalogue.by_id[frame_id].name for frame_id, _ in frames]


def _offer_all(transmitter: Transmitter, catalogue: Catalogue) -> None:
    for name in transmitter.names:
        transmitter.offer(name, np.zeros(len(catalogue[name].codec.signal_names)))


def test_the_schedule_keeps_its_absolute_grid(catalogue: Catalogue) -> None:
    transmitter = Transmitter(
        catalogue, {"AxleSpeed1": 0.010, "GroundTruthTrain": 0.100}, Encoder(catalogue), TOLERANCE
    )
    _offer_all(transmitter, catalogue)
    sent: dict[str, list[float]] = {"AxleSpeed1": [], "GroundTruthTrain": []}
    for k in range(10_000):  # 10 s of 1 ms ticks with +-0.3 ms wake-up noise, from 0
        t = k * 0.001 + (0.0003 if k % 3 else -0.0003) if k else 0.0
        for name in _sent(transmitter, t, catalogue):
            sent[name].append(t)
    assert len(sent["AxleSpeed1"]) == 1000 and len(sent["GroundTruthTrain"]) == 100
    # every transmission is on the tick nearest its deadline: no drift after 10 s
    assert all(abs(ts - 0.010 * i) <= 0.0004 for i, ts in enumerate(sent["AxleSpeed1"]))


def test_a_stall_sends_once_and_the_grid_stays(catalogue: Catalogue) -> None:
    transmitter = Transmitter(catalogue, {"AxleSpeed1": 0.010}, Encoder(catalogue))
    _offer_all(transmitter, catalogue)
    assert _sent(transmitter, 0.0, catalogue) == ["AxleSpeed1"]
    assert _sent(transmitter, 0.055, catalogue) == ["AxleSpeed1"]  # 5 missed: one frame
    assert _sent(transmitter, 0.056, catalogue) == []
    assert not transmitter.any_due(0.059)
    assert _sent(transmitter, 0.060, catalogue) == ["AxleSpeed1"]  # the first grid


def test_nothing_computed_is_never_sent(catalogue: Catalogue) -> None:
    transmitter = Transmitter(catalogue, {"AxleSpeed1": 0.010}, Encoder(catalogue))
    assert transmitter.transmit(0.0) == ([], [])
    transmitter.offer("AxleSpeed1", np.zeros(2))
    assert transmitter.transmit(0.005) == ([], [])  # computed, but not due before 0.010
    assert _sent(transmitter, 0.010, catalogue) == ["AxleSpeed1"]


def test_a_node_that_sends_nothing_transmits_nothing(catalogue: Catalogue) -> None:
    transmitter = Transmitter(catalogue, {}, Encoder(catalogue))
    transmitter.warm()
    assert transmitter.transmit(0.0) == ([], [])
    assert not transmitter.any_due(1.0)


def test_a_bad_period_is_refused(catalogue: Catalogue) -> None:
    with pytest.raises(ValueError, match="period must be positive"):
        Transmitter(catalogue, {"AxleSpeed1": 0.0}, Encoder(catalogue))


def _values(catalogue: Catalogue, name: str):
    """Values a node might give: in range, beyond it, NaN, a missing or unknown signal,
    as a row or by name."""
    signals = catalogue[name].signals
    value = st.one_of(
        st.floats(-1e7, 1e7, allow_nan=False, width=64),
        st.sampled_from([math.nan, math.inf]),
    )
    by_name = st.fixed_dictionaries({s.name: value for s in signals})
    broken = st.sampled_from(["missing", "unknown", "short row"])
    return st.tuples(by_name, st.booleans(), st.one_of(st.none(), broken))


NAMES = ("AxleSpeed1", "AxleSpeed2", "GroundTruthTrain", "BrakeCylinderPressure1")


@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_the_frames_are_the_encoders_frame_by_frame(catalogue: Catalogue, data) -> None:
    """Random periods, step times (late wakes, stalls) and values against the documented
    schedule and :meth:`Encoder.encode` of each due message: the same payloads in the same
    order, the same errors, the same alive counters and saturation counts."""
    periods = {n: data.draw(st.sampled_from([0.002, 0.005, 0.010, 0.020])) for n in NAMES}
    transmitter = Transmitter(catalogue, periods, Encoder(catalogue), TOLERANCE)
    reference = Encoder(catalogue)
    deadlines: dict[str, float] | None = None
    latest: dict[str, object] = {}
    t = 0.0
    for _ in range(data.draw(st.integers(1, 40))):
        t += data.draw(st.sampled_from([0.001, 0.001, 0.002, 0.0013, 0.037]))
        for name in NAMES:
            if data.draw(st.booleans()):
                continue  # not computed at this step
            values, as_row, broken = data.draw(_values(catalogue, name))
            values = dict(values)
            if broken == "missing":
                values.pop(next(iter(values)))
            elif broken == "unknown":
                values["NoSuchSignal"] = 1.0
            given_ = values
            if as_row and broken != "unknown":
                order = catalogue[name].codec.signal_names
                given_ = np.array([values.get(s, 0.0) for s in order])
                if broken == "short row":
                    given_ = given_[:-1]
            transmitter.offer(name, given_)
            latest[name] = given_
        frames, errors = transmitter.transmit(t)
        # the reference: the schedule as documented, each due message encoded on its own
        if deadlines is None:
            deadlines = dict.fromkeys(NAMES, t)
        want_frames, want_errors = [], []
        for name in NAMES:
            deadline = deadlines[name]
            horizon = t + TOLERANCE
            if deadline > horizon:
                continue
            missed = math.floor((horizon - deadline) / periods[name])
            deadlines[name] = deadline + (missed + 1) * periods[name]
            if name not in latest:
                continue
            try:
                want_frames.append(reference.encode(name, latest[name]))
            except EncodeError as exc:
                want_errors.append(str(exc))
        assert frames == want_frames
        assert [str(e) for e in errors] == want_errors
        assert transmitter.encoder.saturated == reference.saturated


def test_a_block_is_the_rows_of_a_family_written_in_place(catalogue: Catalogue) -> None:
    names = [f"AxleSpeed{i}" for i in range(1, 5)]
    periods = dict.fromkeys([*names, "GroundTruthTrain"], 0.010)
    transmitter = Transmitter(catalogue, periods, Encoder(catalogue))
    block = transmitter.block(names)
    assert block.shape == (4, len(catalogue["AxleSpeed1"].codec.signal_names))
    omega = catalogue["AxleSpeed1"].codec.signal_names.index("Omega")
    block[:, omega] = [10.0, 20.0, 30.0, 40.0]
    for name in names:
        transmitter.offer(name, transmitter.rows[name])
    frames, _ = transmitter.transmit(0.0)
    encoder = Encoder(catalogue)
    want = [encoder.encode(name, block[i]) for i, name in enumerate(names)]
    assert frames == want
    with pytest.raises(ValueError, match="not one family's rows"):
        transmitter.block(["AxleSpeed1", "GroundTruthTrain"])


def test_a_secured_message_is_signed_as_the_encoder_signs_it(catalogue: Catalogue) -> None:
    key = bytes(range(16))
    transmitter = Transmitter(catalogue, {"BrakeCommand": 0.020}, Encoder(catalogue, Signer(key)))
    reference = Encoder(catalogue, Signer(key))
    values = {s: 0.0 for s in catalogue["BrakeCommand"].codec.signal_names}
    for k in range(5):
        transmitter.offer("BrakeCommand", values)
        frames, errors = transmitter.transmit(0.020 * k)
        assert not errors
        assert frames == [reference.encode("BrakeCommand", values)]
