"""Malformed-input floods for one node on one segment: seeded, labelled, with known counts.

:func:`make_flood` builds the frames a node must survive, in classes (the issue's letters):

* ``valid``: subscribed messages, in sequence, with sane values (a steady cruise: an
  accepted ``AxleSpeed`` is a plausible speed, a ``BrakeCommand`` says release at full
  load...), so the node keeps running normally and the stateful classes have a sequence
  to break;
* (a) ``unknown_id``: 11-bit identifiers the catalogue does not know, DLC 0-8, random bytes;
* (b) ``wrong_dlc``: subscribed identifiers with every other DLC 0-8, random bytes;
* (c) ``ignored``: known identifiers the node does not subscribe to (its own among them);
* (d) ``bad_crc``: subscribed identifiers, right length, random bytes, byte 0 never the CRC;
* (e) ``counter_repeat``: valid CRC, sane values, the counter of the previous frame;
* (f) ``counter_jump``: valid CRC, sane values, counter 4..15 steps on (a jump or a step
  back);
* (g) ``out_of_range``: valid CRC, in sequence, one signal's raw value beyond its DBC range
  (``non_finite`` instead, half the time, for a float signal: NaN or an infinity);
* (h) ``random``: random identifier, DLC and payload.

Valid CRCs use each message's own E2E data ID. The generator follows the alive counter the
way :class:`bench.codec.Receiver` does (every right-length, valid-CRC frame of a subscribed
message moves it, whatever its verdict), so repeats, jumps and out-of-range frames land in
the bucket they are meant for. :func:`expected_counts` replays a flood through a pure
receiver on nominal time stamps: the buckets a node must report.

:func:`send_paced` puts a flood on a python-can bus at a fixed rate, in small batches on
``time.monotonic`` deadlines.
"""

from __future__ import annotations

import contextlib
import gc
import math
import os
import random
import struct
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from functools import lru_cache

import can

from bench.codec import Catalogue, MessageSpec, Receiver
from bench.codec.e2e import COUNTER_MODULO, profile2_crc
from bench.codec.encoder import encode_payload

N_FRAMES = 100_000
RATE = 20_000.0  # frames per second
BATCH = 20  # frames per batch: one batch a millisecond at RATE
GATEWAY = "Gateway"

#: Class name -> the issue's letter.
LETTERS = {
    "unknown_id": "a",
    "wrong_dlc": "b",
    "ignored": "c",
    "bad_crc": "d",
    "counter_repeat": "e",
    "counter_jump": "f",
    "out_of_range": "g",
    "random": "h",
}

#: Share of each class in a flood (``non_finite`` is carved out of ``out_of_range``).
MIX = {
    "valid": 0.15,
    "unknown_id": 0.12,
    "wrong_dlc": 0.12,
    "ignored": 0.12,
    "bad_crc": 0.12,
    "counter_repeat": 0.09,
    "counter_jump": 0.09,
    "out_of_range": 0.09,
    "random": 0.10,
}

#: What accepted frames carry: a car cruising at ~180 km/h, brakes released, full load.
SANE = {
    "Omega": 120.0,  # rad/s on a 0.42 m wheel
    "Pressure": 0.0,
    "WspActive": 0,
    "Demand": 0.0,
    "CarMass": 64_000.0,
}
#: ... and the VAL_ entries of its enumerated signals
SANE_CODES = {"SensorStatus": "OK", "ValveState": "FILL", "Mode": "RELEASE"}


def consumed(catalogue: Catalogue, node: str, segment: str) -> tuple[str, ...]:
    """The messages ``node`` takes from ``segment``: the DBC's receivers, or for the gateway
    the messages it forwards from there."""
    if node == GATEWAY:
        return tuple(m.name for m in catalogue if m.forwarded_to and m.origin == segment)
    return tuple(m.name for m in catalogue.received_by(node) if segment in m.segments)


def sane_values(catalogue: Catalogue, spec: MessageSpec) -> dict[str, float]:
    """Plausible physical values for every signal of ``spec``."""
    values = {s.name: s.clamp(SANE.get(s.name, max(s.minimum, 0.0))) for s in spec.signals}
    for name in values.keys() & SANE_CODES:
        values[name] = catalogue.code(spec.name, name, SANE_CODES[name])
    return values


@dataclass(frozen=True)
class Flood:
    node: str
    segment: str
    seed: int
    subscribe: tuple[str, ...]
    frames: tuple[tuple[int, bytes], ...]
    labels: tuple[str, ...]
    counts: dict[str, int] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.frames)

    def ids(self) -> set[int]:
        return {frame_id for frame_id, _ in self.frames}


def _bits(spec: MessageSpec, name: str):
    return next(s for s in spec.dbc.signals if s.name == name)


def _beyond_range(spec: MessageSpec) -> list[tuple[str, list[int]]]:
    """Per signal that can carry a raw value outside its DBC range: (name, [lo, hi] raw
    intervals flattened as (lo1, hi1, lo2, hi2...)) of such raw values."""
    out = []
    for sig in spec.signals:
        dbc = _bits(spec, sig.name)
        if sig.is_float:
            out.append((sig.name, []))  # floats: chosen by value, not raw
            continue
        if dbc.is_signed:
            low, high = -(1 << (dbc.length - 1)), (1 << (dbc.length - 1)) - 1
        else:
            low, high = 0, (1 << dbc.length) - 1
        # the receiver accepts up to half a step beyond the range: one step beyond is out
        raw_min = math.floor((sig.minimum - sig.offset) / sig.scale + 1e-9) - 1
        raw_max = math.ceil((sig.maximum - sig.offset) / sig.scale - 1e-9) + 1
        intervals = []
        if raw_min >= low:
            intervals += [low, raw_min]
        if raw_max <= high:
            intervals += [raw_max, high]
        if intervals:
            out.append((sig.name, intervals))
    return out


def _set_raw(spec: MessageSpec, payload: bytes, name: str, raw: int | float) -> bytes:
    dbc = _bits(spec, name)
    mask = (1 << dbc.length) - 1
    if isinstance(raw, float):
        fmt = "<f" if dbc.length == 32 else "<d"
        raw = int.from_bytes(struct.pack(fmt, raw), "little")
    word = int.from_bytes(payload, "little")
    word &= ~(mask << dbc.start)
    word |= (raw & mask) << dbc.start
    return word.to_bytes(spec.length, "little")


def _with_crc(spec: MessageSpec, payload: bytes) -> bytes:
    out = bytearray(payload)
    out[0] = profile2_crc(out, spec.data_id)
    return bytes(out)


def _class_sizes(n: int, mix: dict[str, float]) -> dict[str, int]:
    sizes = {name: int(n * share) for name, share in mix.items()}
    sizes["random"] += n - sum(sizes.values())
    return sizes


@lru_cache(maxsize=8)
def make_flood(
    catalogue: Catalogue,
    node: str,
    segment: str,
    n: int = N_FRAMES,
    seed: int = 0,
) -> Flood:
    """``n`` malformed (and some valid) frames for ``node`` on ``segment``."""
    rng = random.Random(f"{seed}:{node}:{segment}")
    subscribe = consumed(catalogue, node, segment)
    if not subscribe:
        raise ValueError(f"{node} takes nothing from the {segment} segment")
    specs = [catalogue[name] for name in subscribe]
    by_id = {spec.frame_id: spec for spec in specs}
    unknown = [i for i in range(0x800) if i not in catalogue.by_id]
    unsubscribed = [m for m in catalogue if m.name not in subscribe]
    beyond = {spec.name: _beyond_range(spec) for spec in specs}
    out_of_range_specs = [spec for spec in specs if beyond[spec.name]]
    if not out_of_range_specs:
        raise ValueError(f"no signal of {subscribe} can go beyond its range")
    sane = {spec.name: sane_values(catalogue, spec) for spec in specs}

    sizes = _class_sizes(n, MIX)
    # first one in-sequence frame per message, so every stateful class has a sequence to
    # break; then the classes shuffled
    sizes["valid"] -= len(specs)
    schedule = [name for name, k in sizes.items() for _ in range(k)]
    rng.shuffle(schedule)
    schedule = ["valid"] * len(specs) + schedule

    counter: dict[str, int | None] = {spec.name: None for spec in specs}
    round_robin = 0
    frames: list[tuple[int, bytes]] = []
    labels: list[str] = []

    def in_sequence(spec: MessageSpec, values: dict[str, float], step: int = 1) -> bytes:
        previous = counter[spec.name]
        value = rng.randrange(COUNTER_MODULO) if previous is None else previous + step
        value %= COUNTER_MODULO
        counter[spec.name] = value
        return encode_payload(spec, values, value)

    def random_bytes(length: int) -> bytes:
        return rng.randbytes(length)

    for label in schedule:
        if label == "valid":
            # round robin: every message gets an accepted frame every few dozen frames,
            # far inside its timeout at the flood's rate (see the test)
            spec = specs[round_robin % len(specs)]
            round_robin += 1
            frame = (spec.frame_id, in_sequence(spec, sane[spec.name]))
        elif label == "unknown_id":
            frame = (rng.choice(unknown), random_bytes(rng.randrange(9)))
        elif label == "wrong_dlc":
            spec = rng.choice(specs)
            length = rng.choice([k for k in range(9) if k != spec.length])
            frame = (spec.frame_id, random_bytes(length))
        elif label == "ignored":
            spec = rng.choice(unsubscribed)
            length = spec.length if rng.random() < 0.5 else rng.randrange(9)
            frame = (spec.frame_id, random_bytes(length))
        elif label == "bad_crc":
            spec = rng.choice(specs)
            data = bytearray(random_bytes(spec.length))
            data[0] = profile2_crc(data, spec.data_id) ^ rng.randrange(1, 256)
            frame = (spec.frame_id, bytes(data))
        elif label == "counter_repeat":
            spec = rng.choice(specs)
            frame = (spec.frame_id, in_sequence(spec, sane[spec.name], step=0))
        elif label == "counter_jump":
            spec = rng.choice(specs)
            frame = (
                spec.frame_id,
                in_sequence(spec, sane[spec.name], step=rng.randrange(4, COUNTER_MODULO)),
            )
        elif label == "out_of_range":
            spec = rng.choice(out_of_range_specs)
            name, intervals = rng.choice(beyond[spec.name])
            payload = in_sequence(spec, sane[spec.name])
            if not intervals:  # a float signal
                if rng.random() < 0.5:
                    label = "non_finite"
                    raw: int | float = rng.choice([math.nan, math.inf, -math.inf])
                else:
                    raw = rng.choice([-1.0, 1.0]) * 1e30
            else:
                k = 2 * rng.randrange(len(intervals) // 2)
                raw = rng.randint(intervals[k], intervals[k + 1])
            frame = (spec.frame_id, _with_crc(spec, _set_raw(spec, payload, name, raw)))
        elif label == "random":
            frame_id = rng.randrange(0x800)
            data = random_bytes(rng.randrange(9))
            spec = by_id.get(frame_id)
            if (
                spec is not None
                and len(data) == spec.length
                and data[0] == profile2_crc(data, spec.data_id)
            ):
                counter[spec.name] = data[1] & 0x0F  # the receiver follows it too
            frame = (frame_id, data)
        else:  # pragma: no cover - the schedule only holds the classes above
            raise AssertionError(label)
        frames.append(frame)
        labels.append(label)
    return Flood(
        node=node,
        segment=segment,
        seed=seed,
        subscribe=subscribe,
        frames=tuple(frames),
        labels=tuple(labels),
        counts=dict(Counter(labels)),
    )


def expected_counts(
    catalogue: Catalogue,
    flood: Flood,
    rate: float = RATE,
    subscribe: Sequence[str] | None = None,
    frame_ids: set[int] | None = None,
) -> dict[str, int]:
    """The receiver counts of ``flood`` decoded by a fresh, pure receiver subscribed to
    ``subscribe`` (default: the flood's), frame ``i`` at ``i / rate``; only the frames whose
    identifier is in ``frame_ids`` if given."""
    receiver = Receiver(catalogue, flood.subscribe if subscribe is None else subscribe)
    for i, (frame_id, data) in enumerate(flood.frames):
        if frame_ids is None or frame_id in frame_ids:
            receiver.decode(frame_id, data, i / rate)
    return receiver.counts()


def class_buckets(catalogue: Catalogue, flood: Flood, rate: float = RATE) -> dict[str, Counter]:
    """For each class, where its frames land in a pure receiver (a check of the labels)."""
    receiver = Receiver(catalogue, flood.subscribe)
    out: dict[str, Counter] = {}
    for i, ((frame_id, data), label) in enumerate(zip(flood.frames, flood.labels, strict=True)):
        before = receiver.counts()
        receiver.decode(frame_id, data, i / rate)
        after = receiver.counts()
        bucket = next(k for k in after if k != "received" and after[k] != before[k])
        out.setdefault(label, Counter())[bucket] += 1
    return out


@dataclass
class PaceResult:
    sent: int
    elapsed_s: float
    max_behind_s: float  # how far the sender fell behind its schedule, at worst
    batch_gaps: list[float] = field(default_factory=list)  # between consecutive batches, s

    @property
    def rate(self) -> float:
        return self.sent / self.elapsed_s if self.elapsed_s > 0 else math.inf

    def stalls(self, longer_than: float) -> int:
        """How often nothing was sent for longer than ``longer_than`` seconds (the machine
        held the sender up: for the node, a real outage of its inputs)."""
        return sum(1 for gap in self.batch_gaps if gap > longer_than)


def fifo_allowed() -> bool:
    """May this process use SCHED_FIFO (root or CAP_SYS_NICE, and an RT budget)?"""
    try:
        with fifo(1):
            return True
    except OSError:
        return False


@contextlib.contextmanager
def fifo(priority: int | None) -> Iterator[None]:
    """Run the calling thread under SCHED_FIFO at ``priority`` (None: leave it as it is)."""
    if priority is None:
        yield
        return
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    try:
        yield
    finally:
        os.sched_setscheduler(0, policy, param)


def send_paced(
    bus: can.BusABC,
    frames: Sequence[tuple[int, bytes]],
    rate: float = RATE,
    batch: int = BATCH,
    idle: Callable[[float], None] | None = None,
    rt_priority: int | None = None,
) -> PaceResult:
    """Send ``frames`` on ``bus`` at ``rate`` frames/s, ``batch`` at a time on absolute
    ``time.monotonic`` deadlines (a late batch goes out at once, the grid does not move).

    ``idle(deadline)``, if given, is called while waiting for the next batch and must return
    by about ``deadline`` (e.g. to read the bus); otherwise the wait is a sleep.
    ``rt_priority``: send under SCHED_FIFO at this priority (see :func:`fifo_allowed`), so
    that other work on the machine does not hold the flood up.
    """
    period = batch / rate
    # a full collection walks every object of the test process (a flood is 100 000 tuples,
    # and the floods are cached): tens of ms in which nothing is sent; nothing sent here
    # makes reference cycles, so collecting can wait until the flood is out
    enabled = gc.isenabled()
    gc.disable()
    try:
        with fifo(rt_priority):
            return _send_paced(bus, frames, period, batch, idle)
    finally:
        if enabled:
            gc.enable()


def _send_paced(
    bus: can.BusABC,
    frames: Sequence[tuple[int, bytes]],
    period: float,
    batch: int,
    idle: Callable[[float], None] | None,
) -> PaceResult:
    start = time.monotonic()
    sent = 0
    max_behind = 0.0
    gaps: list[float] = []
    last = None
    k = 0
    while sent < len(frames):
        deadline = start + k * period
        now = time.monotonic()
        if now < deadline:
            if idle is not None:
                idle(deadline)
            else:
                time.sleep(deadline - now)
            continue
        max_behind = max(max_behind, now - deadline)
        if last is not None:
            gaps.append(now - last)
        last = now
        for frame_id, data in frames[sent : sent + batch]:
            bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))
        sent += len(frames[sent : sent + batch])
        k += 1
    return PaceResult(sent, time.monotonic() - start, max_behind, gaps)
