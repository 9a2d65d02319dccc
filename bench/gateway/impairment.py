"""The impairment model of the gateway: what happens to one frame on its way across. Pure.

For every frame of a forwarded message (``AxleSpeed`` plant -> vehicle, ``BrakeCylinderPressure``
vehicle -> plant, as the DBC's receivers say), in this order:

1. **burst loss**: with ``burst_probability`` a burst starts and this frame and the next
   ``burst_length - 1`` of the same message are lost (a two-state Gilbert model with a fixed
   burst length);
2. **drop**: lost with probability ``drop``;
3. **noise**: each signal with a noise sigma gets Gaussian noise in physical units, is
   saturated to its DBC range (a sensor at the end of its range), and the frame is re-encoded
   with its own alive counter and a fresh, valid CRC: noise models measurement noise, not
   corruption. A frame that arrives with a wrong length, a bad CRC or a value out of its
   range is passed on untouched (counted as ``bad_crc_passed``): the receivers reject it, as
   they would have without the gateway;
4. **corruption**: with ``corrupt`` one random bit of the payload is flipped (the receiver's
   CRC check will reject it);
5. **latency**: released ``latency + jitter`` after it was received; the jitter is Gaussian
   with sigma ``jitter_s`` truncated at +-3 sigma, and never makes the delay negative;
6. **order**: frames of one message leave in the order they came (a FIFO gateway), except
   that with ``reorder`` a frame is held back 1.5 cycle times so that the next one overtakes
   it;
7. **duplication**: with ``duplicate`` a second copy follows 0.1 ms later.

Everything random comes from one seeded generator: a run is reproducible. A frame's way
across is one compiled kernel (:func:`impair`) over the stream's row of flat state, with the
codec's kernels for the noise's decode and re-encode and the generator's own draws
(bench.gateway.draws).
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from bench.codec import Catalogue, MessageSpec
from bench.codec.encoder import encode_payload
from bench.codec.kernels import (
    PACKED,
    PAYLOAD_OK,
    SG_FIELD,
    SG_MAX,
    SG_MIN,
    check_payload,
    pack_payload,
)
from bench.errors import BenchError, ConfigError, UsageError
from bench.gateway.draws import WordStream, draw_below, draw_gauss, draw_random
from bench.gateway.setup import GatewaySetup, Impairment, knobs_of
from bench.jit import kernel

DUPLICATE_GAP_S = 0.0001
#: the longest payload a frame may have (CAN FD)
MAX_PAYLOAD = 64

# a stream's row of the kernel's state: its knobs, then its own state, then its counts
(
    R_LATENCY,
    R_JITTER,
    R_DROP,
    R_BURST_PROBABILITY,
    R_BURST_LENGTH,
    R_DUPLICATE,
    R_REORDER,
    R_CORRUPT,
    R_CYCLE,
    R_BURST_LEFT,
    R_LAST_RELEASE,
) = range(11)
COUNTS = (
    "received",
    "forwarded",
    "dropped",
    "burst_dropped",
    "noised",
    "corrupted",
    "duplicated",
    "reordered",
    "bad_crc_passed",
)
R_RECEIVED, R_FORWARDED, R_DROPPED, R_BURST_DROPPED, R_NOISED = range(11, 16)
R_CORRUPTED, R_DUPLICATED, R_REORDERED, R_BAD_CRC_PASSED = range(16, 20)
R_SIZE = 20

#: The error for a bad key of the noise table: ``fault(key, problem)``.
NoiseFault = Callable[[str, str], BenchError]


class Counters:
    """A stream's counts (a view of its row of the kernel's state) and its frames' delays."""

    __slots__ = ("_row", "delays")

    def __init__(self, row: np.ndarray) -> None:
        self._row = row
        self.delays: list[float] = []

    def __getattr__(self, name: str) -> int:
        try:
            return int(self._row[R_RECEIVED + COUNTS.index(name)])
        except ValueError:
            raise AttributeError(name) from None


@dataclass
class _Stream:
    spec: MessageSpec
    impairment: Impairment
    target: str
    row: np.ndarray  # its knobs, state and counts (R_*)
    noise_signals: np.ndarray  # the noised signals' indices in the message's signals
    noise_sigmas: np.ndarray
    counters: Counters = field(init=False)

    def __post_init__(self) -> None:
        self.counters = Counters(self.row)


def _row(imp: Impairment, cycle_time: float) -> np.ndarray:
    row = np.zeros(R_SIZE)
    row[R_LATENCY] = imp.latency_s
    row[R_JITTER] = imp.jitter_s
    row[R_DROP] = imp.drop
    row[R_BURST_PROBABILITY] = imp.burst_probability
    row[R_BURST_LENGTH] = imp.burst_length
    row[R_DUPLICATE] = imp.duplicate
    row[R_REORDER] = imp.reorder
    row[R_CORRUPT] = imp.corrupt
    row[R_CYCLE] = cycle_time
    row[R_LAST_RELEASE] = -math.inf
    return row


class ImpairmentModel:
    """Routes and impairs frames; returns ``(release_time, target_segment, id, payload)``."""

    def __init__(self, catalogue: Catalogue, setup: GatewaySetup, seed: int = 0) -> None:
        self.catalogue = catalogue
        self.rng = random.Random(seed)
        self.draws = WordStream(self.rng)
        self.streams: dict[tuple[str, int], _Stream] = {}
        noise = _noise_rules(catalogue, setup, _noise_in_file(""))
        rule_names = _rule_messages(catalogue, setup, "")
        for spec in catalogue:
            if spec.forwarded_to is None:
                continue
            direction = f"{spec.origin}->{spec.forwarded_to}"
            impairment = _resolve(setup, rule_names, direction, spec.name)
            sigmas = tuple(
                (sig, s * setup.noise_scale)
                for (name, sig), s in noise.items()
                if name == spec.name and s * setup.noise_scale > 0.0
            )
            impairment = replace(impairment, noise=sigmas)
            names = [s.name for s in spec.signals]
            self.streams[(spec.origin, spec.frame_id)] = _Stream(
                spec,
                impairment,
                spec.forwarded_to,
                _row(impairment, spec.cycle_time),
                np.array([names.index(sig) for sig, _ in sigmas], np.int64),
                np.array([sigma for _, sigma in sigmas], np.float64),
            )
        # the kernel's scratch: decoded fields, the signals to re-encode, the payload out,
        # the release times of the copies
        width = max((len(s.spec.codec.field_names) for s in self.streams.values()), default=1)
        self._values = np.zeros(width)
        self._signals = np.zeros(width)
        self._out = np.zeros(MAX_PAYLOAD, np.uint8)
        self._times = np.zeros(2)

    def warm(self) -> None:
        """Load the compiled kernel now, not on the first frame: one frame of the first
        stream through a copy of its state and draws of their own (nothing changes)."""
        for stream in self.streams.values():
            values = {s.name: s.minimum for s in stream.spec.signals}
            data = encode_payload(stream.spec, values, 0)
            self._across(stream, stream.row.copy(), WordStream(random.Random(0)), data, 0.0)
            return

    def shortest_delay(self) -> float:
        """The least time any frame spends in the gateway (a stream's latency less its
        jitter's 3 sigma, never below 0): how long a received frame may wait unread."""
        return min(
            (
                max(0.0, s.impairment.latency_s - 3.0 * s.impairment.jitter_s)
                for s in self.streams.values()
            ),
            default=math.inf,
        )

    def impairment(self, name: str) -> Impairment:
        for stream in self.streams.values():
            if stream.spec.name == name:
                return stream.impairment
        raise KeyError(f"{name} is not forwarded by the gateway")

    def process(
        self, segment: str, frame_id: int, data: bytes, t: float
    ) -> list[tuple[float, str, int, bytes]]:
        """One received frame; the copies to release (none if lost or not routed)."""
        stream = self.streams.get((segment, frame_id))
        if stream is None:
            return []
        if len(data) > MAX_PAYLOAD:
            raise ValueError(f"a frame of {len(data)} bytes (at most {MAX_PAYLOAD})")
        if type(data) is not bytes:  # one compiled signature (a bytearray would be another)
            data = bytes(data)
        copies, changed = self._across(stream, stream.row, self.draws, data, t)
        if not copies:
            return []
        if changed:
            data = self._out[: len(data)].tobytes()
        release = float(self._times[0])
        stream.counters.delays.append(release - t)
        out = [(release, stream.target, frame_id, data)]
        if copies == 2:
            out.append((float(self._times[1]), stream.target, frame_id, data))
        return out

    def _across(
        self, stream: _Stream, row: np.ndarray, draws: WordStream, data: bytes, t: float
    ) -> tuple[int, bool]:
        """:func:`impair` of one frame of ``stream`` on state ``row``, drawing from
        ``draws``; the payload and release times land in the model's scratch."""
        draws.reserve()
        codec = stream.spec.codec
        return impair(
            row,
            stream.noise_signals,
            stream.noise_sigmas,
            codec.fields_i,
            codec.fields_f,
            codec.signals,
            codec.data_id,
            codec.length,
            codec.auth_field,
            draws.words,
            draws.cursor,
            draws.spare,
            data,
            t,
            self._values,
            self._signals,
            self._out,
            self._times,
        )

    def stats(self) -> dict[str, dict[str, object]]:
        out = {}
        for stream in self.streams.values():
            c = stream.counters
            delays = sorted(c.delays)
            out[stream.spec.name] = {
                "direction": f"{stream.spec.origin}->{stream.target}",
                "received": c.received,
                "forwarded": c.forwarded,
                "dropped": c.dropped,
                "burst_dropped": c.burst_dropped,
                "noised": c.noised,
                "corrupted": c.corrupted,
                "duplicated": c.duplicated,
                "reordered": c.reordered,
                "bad_crc_passed": c.bad_crc_passed,
                "delay_median_ms": 1e3 * delays[len(delays) // 2] if delays else None,
            }
        return out


@kernel
def impair(
    row,
    noise_signals,
    noise_sigmas,
    fields_i,
    fields_f,
    signals,
    data_id,
    length,
    auth_field,
    words,
    cursor,
    spare,
    data,
    t,
    values,
    resend,
    out,
    times,
):
    """One frame of a stream across the gateway (the module's steps 1-7), its state and
    counts in ``row``. Returns (copies to release: 0, 1 or 2, whether the payload changed);
    the payload is then ``out[:len(data)]``, the copies' release times ``times``."""
    row[R_RECEIVED] += 1
    if row[R_BURST_LEFT] > 0:
        row[R_BURST_LEFT] -= 1
        row[R_BURST_DROPPED] += 1
        return 0, False
    if row[R_BURST_PROBABILITY] and draw_random(words, cursor) < row[R_BURST_PROBABILITY]:
        row[R_BURST_LEFT] = row[R_BURST_LENGTH] - 1
        row[R_BURST_DROPPED] += 1
        return 0, False
    if row[R_DROP] and draw_random(words, cursor) < row[R_DROP]:
        row[R_DROPPED] += 1
        return 0, False
    n = len(data)
    for i in range(n):
        out[i] = data[i]
    changed = False
    if noise_signals.shape[0] > 0:
        if n != length or check_payload(fields_i, fields_f, signals, data_id, data, values) != (
            PAYLOAD_OK
        ):
            # not ours to repair: passed on as it came, the receivers reject it
            # (re-encoding would saturate a value out of range into a plausible one)
            row[R_BAD_CRC_PASSED] += 1
        else:
            for k in range(noise_signals.shape[0]):
                g = noise_signals[k]
                j = int(signals[g][SG_FIELD])
                noised = values[j] + draw_gauss(words, cursor, spare, 0.0, noise_sigmas[k])
                if noised < signals[g][SG_MIN]:  # saturated to the DBC range
                    noised = signals[g][SG_MIN]
                elif noised > signals[g][SG_MAX]:
                    noised = signals[g][SG_MAX]
                values[j] = noised
            for g in range(len(signals)):
                resend[g] = values[int(signals[g][SG_FIELD])]
            auth = int(values[auth_field]) if auth_field >= 0 else 0
            status, _, _ = pack_payload(
                fields_i,
                fields_f,
                signals,
                data_id,
                resend[: len(signals)],
                data[1] & 0x0F,
                auth,
                True,
                out[:length],
            )
            if status == PACKED:
                row[R_NOISED] += 1
                changed = True
    if row[R_CORRUPT] and draw_random(words, cursor) < row[R_CORRUPT]:
        bit = draw_below(words, cursor, 8 * n)
        out[bit // 8] ^= 1 << (bit % 8)
        row[R_CORRUPTED] += 1
        changed = True
    delay = row[R_LATENCY]
    if row[R_JITTER]:
        delay += max(-3.0, min(3.0, draw_gauss(words, cursor, spare, 0.0, 1.0))) * row[R_JITTER]
        delay = max(0.0, delay)
    release = t + delay
    if row[R_REORDER] and draw_random(words, cursor) < row[R_REORDER]:
        release += 1.5 * row[R_CYCLE]  # the next frame overtakes this one
        row[R_REORDERED] += 1
    else:
        release = max(release, row[R_LAST_RELEASE])
        row[R_LAST_RELEASE] = release
    times[0] = release
    copies = 1
    if row[R_DUPLICATE] and draw_random(words, cursor) < row[R_DUPLICATE]:
        times[1] = release + DUPLICATE_GAP_S
        row[R_DUPLICATED] += 1
        copies = 2
    row[R_FORWARDED] += copies
    return copies, changed


def check_gateway(
    catalogue: Catalogue, setup: GatewaySetup, scenario_label: str, noise_flag: bool = False
) -> None:
    """Every noise key and every rule of ``setup`` names messages and signals of
    ``catalogue`` that cross the gateway; else a :class:`ConfigError` naming the field of
    ``scenario_label`` (``scenario C1.toml``) it came from, or a :class:`UsageError` naming
    ``--noise`` when ``noise_flag`` (the flags replace the scenario's noise table)."""
    fault = _noise_flag if noise_flag else _noise_in_file(scenario_label)
    _noise_rules(catalogue, setup, fault)
    _rule_messages(catalogue, setup, scenario_label)


def _noise_in_file(label: str) -> NoiseFault:
    return lambda key, problem: ConfigError(problem, label, f'gateway.noise."{key}"')


def _noise_flag(key: str, problem: str) -> UsageError:
    return UsageError("--noise", f"{key!r}: {problem}")


def _noise_rules(
    catalogue: Catalogue, setup: GatewaySetup, fault: NoiseFault
) -> dict[tuple[str, str], float]:
    """``{(message name, signal): sigma}`` from ``MESSAGE.SIGNAL`` keys (families allowed)."""
    out: dict[tuple[str, str], float] = {}
    for key, sigma in setup.noise:
        message, _, signal = key.partition(".")
        try:
            names = catalogue.names([message])
        except KeyError:
            raise fault(key, f"no message {message!r}") from None
        for name in names:
            spec = catalogue[name]
            if not signal:
                physical = [s.name for s in spec.signals if s.scale < 1.0 or s.is_float]
                if len(physical) != 1:
                    raise fault(
                        key, f"say which signal ({', '.join(s.name for s in spec.signals)})"
                    )
                sig = physical[0]
            else:
                sig = signal
            if sig not in {s.name for s in spec.signals}:
                raise fault(
                    key,
                    f"{name} has no signal {sig!r} "
                    f"(it has {', '.join(s.name for s in spec.signals)})",
                )
            if spec.forwarded_to is None:
                raise fault(key, f"{name} does not cross the gateway")
            out[(name, sig)] = sigma
    return out


def _rule_messages(catalogue: Catalogue, setup: GatewaySetup, label: str) -> list[set[str]]:
    """The message names each rule applies to (empty: every forwarded message)."""
    out = []
    for i, rule in enumerate(setup.rules):
        try:
            out.append(set(catalogue.names(rule.messages)))
        except KeyError as exc:
            raise ConfigError(exc.args[0], label, f"gateway.rule[{i}].messages") from None
    return out


def resolved_impairment(
    catalogue: Catalogue, setup: GatewaySetup, name: str, label: str = ""
) -> Impairment:
    """What the gateway does to message ``name``, its rules applied (noise not included); a
    rule naming an unknown message is a ConfigError of the scenario ``label``."""
    spec = catalogue[name]
    if spec.forwarded_to is None:
        raise KeyError(f"{name} is not forwarded by the gateway")
    direction = f"{spec.origin}->{spec.forwarded_to}"
    return _resolve(setup, _rule_messages(catalogue, setup, label), direction, name)


def _resolve(
    setup: GatewaySetup, rule_names: list[set[str]], direction: str, name: str
) -> Impairment:
    imp = Impairment(**knobs_of(setup))
    for rule, names in zip(setup.rules, rule_names, strict=True):
        if rule.direction not in ("both", direction):
            continue
        if rule.messages and name not in names:
            continue
        imp = replace(imp, **rule.changes())
    return imp
