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

Everything random comes from one seeded generator: a run is reproducible.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from bench.codec import Catalogue, MessageSpec
from bench.codec.encoder import encode_payload
from bench.codec.receiver import Rejection, payload_verdict
from bench.errors import BenchError, ConfigError, UsageError
from bench.gateway.setup import GatewaySetup, Impairment, knobs_of

DUPLICATE_GAP_S = 0.0001

#: The error for a bad key of the noise table: ``fault(key, problem)``.
NoiseFault = Callable[[str, str], BenchError]


@dataclass
class Counters:
    received: int = 0
    forwarded: int = 0
    dropped: int = 0
    burst_dropped: int = 0
    noised: int = 0
    corrupted: int = 0
    duplicated: int = 0
    reordered: int = 0
    bad_crc_passed: int = 0
    delays: list[float] = field(default_factory=list)


@dataclass
class _Stream:
    spec: MessageSpec
    impairment: Impairment
    target: str
    burst_left: int = 0
    last_release: float = -math.inf
    counters: Counters = field(default_factory=Counters)


class ImpairmentModel:
    """Routes and impairs frames; returns ``(release_time, target_segment, id, payload)``."""

    def __init__(self, catalogue: Catalogue, setup: GatewaySetup, seed: int = 0) -> None:
        self.catalogue = catalogue
        self.rng = random.Random(seed)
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
            self.streams[(spec.origin, spec.frame_id)] = _Stream(
                spec, impairment, spec.forwarded_to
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
        imp, counters, rng = stream.impairment, stream.counters, self.rng
        counters.received += 1
        if stream.burst_left > 0:
            stream.burst_left -= 1
            counters.burst_dropped += 1
            return []
        if imp.burst_probability and rng.random() < imp.burst_probability:
            stream.burst_left = imp.burst_length - 1
            counters.burst_dropped += 1
            return []
        if imp.drop and rng.random() < imp.drop:
            counters.dropped += 1
            return []
        if imp.noise:
            data = self._add_noise(stream, data)
        if imp.corrupt and rng.random() < imp.corrupt:
            bit = rng.randrange(8 * len(data))
            raw = bytearray(data)
            raw[bit // 8] ^= 1 << (bit % 8)
            data = bytes(raw)
            counters.corrupted += 1
        delay = imp.latency_s
        if imp.jitter_s:
            delay += max(-3.0, min(3.0, rng.gauss(0.0, 1.0))) * imp.jitter_s
            delay = max(0.0, delay)
        release = t + delay
        if imp.reorder and rng.random() < imp.reorder:
            release += 1.5 * stream.spec.cycle_time  # the next frame overtakes this one
            counters.reordered += 1
        else:
            release = max(release, stream.last_release)
            stream.last_release = release
        out = [(release, stream.target, frame_id, data)]
        if imp.duplicate and rng.random() < imp.duplicate:
            out.append((release + DUPLICATE_GAP_S, stream.target, frame_id, data))
            counters.duplicated += 1
        counters.forwarded += len(out)
        counters.delays.append(release - t)
        return out

    def _add_noise(self, stream: _Stream, data: bytes) -> bytes:
        spec = stream.spec
        values, problem = (
            payload_verdict(spec, data) if len(data) == spec.length else (None, Rejection.WRONG_DLC)
        )
        if problem is not None:
            # not ours to repair: passed on as it came, the receivers reject it (re-encoding
            # would saturate a value out of range into a plausible one)
            stream.counters.bad_crc_passed += 1
            return data
        gauss = self.rng.gauss
        for signal, sigma in stream.impairment.noise:
            values[signal] = spec.signal(signal).clamp(values[signal] + gauss(0.0, sigma))
        stream.counters.noised += 1
        return encode_payload(spec, values, data[1] & 0x0F)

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
