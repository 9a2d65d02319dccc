"""A whole log decoded at once, with the verdicts a :class:`~bench.codec.Receiver` of every
message would give frame by frame.

The analysis decodes both segments of every run and every sweep point, about 5,000 frames
per simulated second; frame by frame through the receiver that was 1.5 s of a 90 s stop.
Here the payloads of a message are one byte matrix, checked row by row in one compiled pass
by the receivers' own kernel (bench.codec.kernels.check_payload: CRC, values, ranges), and
the alive counter by a second pass over the frames whose CRC holds (its verdict depends on
the frames before). tests/test_codec_batch.py holds the result to a receiver's on frames
with every fault.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from operator import itemgetter

import numpy as np

from bench.codec.busload import frame_bits_worst_case
from bench.codec.catalogue import Catalogue, MessageSpec
from bench.codec.e2e import COUNTER_MODULO
from bench.codec.kernels import (
    PAYLOAD_CRC_FAILURE,
    PAYLOAD_NON_FINITE,
    PAYLOAD_OK,
    PAYLOAD_OUT_OF_RANGE,
    check_payload,
)
from bench.codec.receiver import MAX_DELTA_COUNTER, TIMEOUT_CYCLES, Rejection
from bench.jit import kernel

# the counter pass's verdicts (besides a range problem, which it passes through)
_ACCEPTED, _REPEAT, _JUMP = 0, 1, 2


@dataclass
class MessageFrames:
    """One message in a log: the accepted frames' times, signals and places in the log, and
    the time and alive counter of every frame of the right length (accepted or not)."""

    times: np.ndarray
    signals: dict[str, np.ndarray]
    all_times: np.ndarray
    all_counters: np.ndarray
    order: np.ndarray  # the accepted frames' indices in the log


@dataclass
class DecodedLog:
    messages: dict[str, MessageFrames]  # only messages with a frame of the right length
    rejected: dict[Rejection, int]  # frames, by reason (no timeouts: they are not frames)
    frames: int
    bits: int  # worst-case bits on the wire of all frames (the measured bus load)


def decode_log(
    frames: Sequence[tuple[float, int, bytes]],
    catalogue: Catalogue,
    timeout_cycles: float = TIMEOUT_CYCLES,
    max_delta_counter: int = MAX_DELTA_COUNTER,
) -> DecodedLog:
    """Every message of ``catalogue`` in ``frames`` (time, identifier, payload, in the order
    received), supervised as a Receiver subscribed to all of them would."""
    rejected = dict.fromkeys(Rejection, 0)
    del rejected[Rejection.TIMEOUT]
    if not frames:
        return DecodedLog({}, rejected, 0, 0)
    ts = np.fromiter(map(itemgetter(0), frames), float, len(frames))
    ids = np.fromiter(map(itemgetter(1), frames), np.int64, len(frames))
    payloads = list(map(itemgetter(2), frames))
    lengths = np.fromiter(map(len, payloads), np.int64, len(frames))
    blob = np.frombuffer(b"".join(payloads), np.uint8)
    offsets = np.concatenate(([0], np.cumsum(lengths)[:-1]))
    wire = np.array([frame_bits_worst_case(n) for n in range(9)])
    bits = int(wire[np.minimum(lengths, 8)].sum())
    known = np.isin(ids, np.fromiter(catalogue.by_id, np.int64))
    rejected[Rejection.UNKNOWN_ID] = int((~known).sum())
    messages: dict[str, MessageFrames] = {}
    for frame_id in np.unique(ids[known]).tolist():
        spec = catalogue.by_id[frame_id]
        mine = ids == frame_id
        right = mine & (lengths == spec.length)
        rejected[Rejection.WRONG_DLC] += int(mine.sum() - right.sum())
        where = np.flatnonzero(right)
        if not where.size:
            continue
        data = blob[offsets[where][:, None] + np.arange(spec.length)]
        decoded = _decode_message(spec, ts[where], data, timeout_cycles, max_delta_counter)
        decoded[0].order = where[decoded[0].order]
        messages[spec.name] = decoded[0]
        for reason, n in decoded[1].items():
            rejected[reason] += n
    return DecodedLog(messages, rejected, len(frames), bits)


def _decode_message(
    spec: MessageSpec,
    times: np.ndarray,
    data: np.ndarray,
    timeout_cycles: float,
    max_delta_counter: int,
) -> tuple[MessageFrames, dict[Rejection, int]]:
    codec = spec.codec
    counters = (data[:, 1] & 0x0F).astype(np.int64)
    values = np.zeros((data.shape[0], len(codec.field_names)))
    payload = _check_rows(
        codec.fields_i, codec.fields_f, codec.signals, codec.data_id, data, values
    )
    good = np.flatnonzero(payload != PAYLOAD_CRC_FAILURE)
    verdict = _counter_pass(
        times[good],
        counters[good],
        payload[good],
        timeout_cycles * spec.cycle_time,
        max_delta_counter,
    )
    accepted = good[verdict == _ACCEPTED]
    counts = {
        Rejection.CRC_FAILURE: int(times.size - good.size),
        Rejection.COUNTER_REPEAT: int((verdict == _REPEAT).sum()),
        Rejection.COUNTER_JUMP: int((verdict == _JUMP).sum()),
        Rejection.NON_FINITE: int((verdict == -PAYLOAD_NON_FINITE).sum()),
        Rejection.OUT_OF_RANGE: int((verdict == -PAYLOAD_OUT_OF_RANGE).sum()),
    }
    signals = {}
    for j, (name, integer) in enumerate(zip(codec.field_names, codec.integer_fields, strict=True)):
        column = values[accepted, j]
        signals[name] = column.astype(np.int64) if integer else column
    frames = MessageFrames(
        times=times[accepted],
        signals=signals,
        all_times=times,
        all_counters=counters,
        order=accepted,  # within this message's frames (the caller maps it to the log's)
    )
    return frames, counts


@kernel
def _check_rows(fields_i, fields_f, signals, data_id, data, values):
    """check_payload of every row of ``data``: the verdicts, the values into ``values``."""
    verdicts = np.zeros(data.shape[0], np.int64)
    for k in range(data.shape[0]):
        verdicts[k] = check_payload(fields_i, fields_f, signals, data_id, data[k], values[k])
    return verdicts


@kernel
def _counter_pass(times, counters, problem, timeout, max_delta):
    """The receiver's alive-counter supervision over one message's frames whose CRC holds,
    in order: per frame 0 (accepted), 1 (repeat), 2 (jump) or minus its payload problem."""
    n = times.shape[0]
    verdict = np.zeros(n, np.int64)
    previous = -1
    last = np.nan  # time of the last accepted frame
    for k in range(n):
        counter = counters[k]
        if not np.isnan(last) and times[k] - last > timeout:
            previous = -1  # after an outage the sequence starts afresh (sender restarted)
        seen = previous
        previous = counter
        if seen >= 0:
            delta = (counter - seen) % COUNTER_MODULO
            if delta == 0:
                verdict[k] = _REPEAT
                continue
            if delta > max_delta:
                verdict[k] = _JUMP
                continue
        if problem[k] != PAYLOAD_OK:
            verdict[k] = -problem[k]
            continue
        last = times[k]
    return verdict
