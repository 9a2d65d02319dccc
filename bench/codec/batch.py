"""A whole log decoded at once, with the verdicts a :class:`~bench.codec.Receiver` of every
message would give frame by frame.

The analysis decodes both segments of every run and every sweep point, about 5,000 frames
per simulated second; frame by frame through the receiver that was 1.5 s of a 90 s stop.
Here the payloads of a message are one byte matrix: the CRC is eight table look-ups over
its columns, each signal a shift and mask of one 64-bit word per frame, scaled as
cantools scales it (the same expressions as bench.codec.layout), the ranges one comparison
per signal. Only the alive counter is sequential (its verdict depends on the frames before):
one compiled pass per message. Messages longer than 8 bytes, or with a conversion the
layout does not know, go through the message's own unpacker, frame by frame.
tests/test_codec_batch.py holds the result to a receiver's on frames with every fault.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from cantools.database.conversion import (
    IdentityConversion,
    LinearConversion,
    LinearIntegerConversion,
    NamedSignalConversion,
)

from bench.codec.busload import frame_bits_worst_case
from bench.codec.catalogue import Catalogue, MessageSpec
from bench.codec.e2e import COUNTER_MODULO, CRC_TABLE
from bench.codec.receiver import MAX_DELTA_COUNTER, TIMEOUT_CYCLES, Rejection, value_limits
from bench.jit import kernel

_CRC_BYTES = np.array(CRC_TABLE, dtype=np.uint8)

# the counter pass's verdicts (besides a range problem, which it passes through)
_ACCEPTED, _REPEAT, _JUMP = 0, 1, 2


@dataclass
class MessageFrames:
    """One message in a log: the accepted frames' times and signals, and the time and alive
    counter of every frame of the right length (accepted or not)."""

    times: np.ndarray
    signals: dict[str, np.ndarray]
    all_times: np.ndarray
    all_counters: np.ndarray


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
    ts = np.fromiter((f[0] for f in frames), float, len(frames))
    ids = np.fromiter((f[1] for f in frames), np.int64, len(frames))
    payloads = [f[2] for f in frames]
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
    counters = (data[:, 1] & 0x0F).astype(np.int64)
    crc_ok = data[:, 0] == _crc(data, spec.data_id)
    good = np.flatnonzero(crc_ok)
    values = unpack_rows(spec, data[good])
    problem = _range_problems(spec, values, good.size)
    verdict = _counter_pass(
        times[good],
        counters[good],
        problem,
        timeout_cycles * spec.cycle_time,
        max_delta_counter,
    )
    accepted = verdict == _ACCEPTED
    counts = {
        Rejection.CRC_FAILURE: int(times.size - good.size),
        Rejection.COUNTER_REPEAT: int((verdict == _REPEAT).sum()),
        Rejection.COUNTER_JUMP: int((verdict == _JUMP).sum()),
        Rejection.NON_FINITE: int((verdict == -_NON_FINITE).sum()),
        Rejection.OUT_OF_RANGE: int((verdict == -_OUT_OF_RANGE).sum()),
    }
    frames = MessageFrames(
        times=times[good][accepted],
        signals={name: column[accepted] for name, column in values.items()},
        all_times=times,
        all_counters=counters,
    )
    return frames, counts


def _crc(data: np.ndarray, data_id: int) -> np.ndarray:
    """bench.codec.e2e.profile2_crc of every row of ``data``."""
    crc = np.full(data.shape[0], 0xFF, np.uint8)
    for column in range(1, data.shape[1]):
        crc = _CRC_BYTES[crc ^ data[:, column]]
    crc = _CRC_BYTES[crc ^ np.uint8(data_id & 0xFF)]
    return crc ^ np.uint8(0xFF)


def unpack_rows(
    spec: MessageSpec, data: np.ndarray, frame_by_frame: bool = False
) -> dict[str, np.ndarray]:
    """Every field of every row of ``data`` (payloads of ``spec``), as the message's unpacker
    gives it: the same values, and an integer column where it gives integers.
    ``frame_by_frame``: through the unpacker itself, as for a message the arrays cannot do."""
    layout = spec.layout
    conversions = {sig.name: sig.conversion for sig in layout._message.signals}
    columns: dict[str, np.ndarray] = {}
    if (
        frame_by_frame
        or data.shape[1] > 8
        or not all(_vectorised(conversions[f[0]], f) for f in layout._fields)
    ):
        rows = [layout.unpack(bytes(row)) for row in data]
        for name, *_ in layout._fields:
            columns[name] = np.asarray([row[name] for row in rows])
        return columns
    padded = np.zeros((data.shape[0], 8), np.uint8)
    padded[:, : data.shape[1]] = data
    word = padded.view("<u8")[:, 0]
    for name, start, mask, bits, signed, _lo, _hi, float_format, _, _ in layout._fields:
        raw = (word >> np.uint64(start)) & np.uint64(mask)
        if float_format is not None:
            column = raw.astype(np.uint32).view(np.float32).astype(float)
        else:
            column = raw.astype(np.int64)
            if signed:
                column = np.where(column >> (bits - 1), column - (1 << bits), column)
        conversion = conversions[name]
        if isinstance(conversion, NamedSignalConversion):
            conversion = conversion._conversion
        if type(conversion) is not IdentityConversion:
            column = column * conversion.scale + conversion.offset
        columns[name] = column
    return columns


def _vectorised(conversion: object, field: tuple) -> bool:
    """Can :func:`unpack_rows` compute this field as the unpacker does?"""
    bits, float_format = field[3], field[7]
    if isinstance(conversion, NamedSignalConversion):
        conversion = conversion._conversion
    if float_format is not None:
        return bits == 32 and type(conversion) is IdentityConversion
    return bits <= 62 and type(conversion) in (
        IdentityConversion,
        LinearConversion,
        LinearIntegerConversion,
    )


_NON_FINITE, _OUT_OF_RANGE = 1, 2


def _range_problems(spec: MessageSpec, values: dict[str, np.ndarray], n: int) -> np.ndarray:
    """Per frame, the receiver's range verdict: 0, or the first failing signal's problem."""
    problem = np.zeros(n, np.int64)
    for name, low, high, is_float in value_limits(spec):
        column = values[name]
        non_finite = ~np.isfinite(column) if is_float else np.zeros(n, bool)
        outside = ~((low <= column) & (column <= high))
        first = problem == 0
        problem[first & non_finite] = _NON_FINITE
        problem[first & ~non_finite & outside] = _OUT_OF_RANGE
    return problem


@kernel
def _counter_pass(times, counters, problem, timeout, max_delta):
    """The receiver's alive-counter supervision over one message's frames whose CRC holds,
    in order: per frame 0 (accepted), 1 (repeat), 2 (jump) or minus its range problem."""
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
        if problem[k] != 0:
            verdict[k] = -problem[k]
            continue
        last = times[k]
    return verdict
