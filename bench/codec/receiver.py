"""Supervised decoding, in the spirit of opendbc's CANParser.

Every frame handed to :meth:`Receiver.decode` ends up in exactly one bucket: accepted, ignored
(a known message this receiver does not subscribe to), or rejected for one
:class:`Rejection` reason. Timeouts are counted separately, once per outage, by
:meth:`Receiver.check_timeouts`. Validity questions are answered for a given time, so the
receiver stays pure and works the same under the real-time runner and the lock-step simulator.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from bench.codec.catalogue import Catalogue, MessageSpec
from bench.codec.e2e import COUNTER_MODULO
from bench.codec.kernels import (
    PAYLOAD_CRC_FAILURE,
    PAYLOAD_NON_FINITE,
    PAYLOAD_OUT_OF_RANGE,
    check_payload,
)
from bench.codec.secoc import Verifier


class Rejection(enum.Enum):
    """Why a frame was not accepted (TIMEOUT is an absence, not a frame)."""

    UNKNOWN_ID = "unknown_id"
    WRONG_DLC = "wrong_dlc"
    CRC_FAILURE = "crc_failure"
    COUNTER_REPEAT = "counter_repeat"
    COUNTER_JUMP = "counter_jump"
    OUT_OF_RANGE = "out_of_range"
    NON_FINITE = "non_finite"
    AUTH_FAILURE = "auth_failure"  # secured message: MAC wrong (forged, or no key)
    REPLAY = "replay"  # secured message: authentic, but an old freshness value
    TIMEOUT = "timeout"


@dataclass(slots=True)
class Frame:
    """An accepted frame: decoded physical values and the time it arrived."""

    name: str
    signals: dict[str, float]
    timestamp: float
    counter: int


@dataclass(slots=True)
class _Track:
    spec: MessageSpec
    timeout: float
    last: Frame | None = None
    counter: int | None = None
    timed_out: bool = False
    lost: int = 0


DECODE_CACHE_SIZE = 4096

#: a message is invalid once no good frame came for this many cycle times
TIMEOUT_CYCLES = 3.0
#: the largest counter step that only means lost frames (AUTOSAR E2E's MaxDeltaCounter)
MAX_DELTA_COUNTER = 3


def payload_verdict(
    spec: MessageSpec, data: bytes
) -> tuple[dict[str, float] | None, Rejection | None]:
    """CRC, decoding and range checks of a frame of the right length: (values, problem), by
    the codec's kernel (bench.codec.kernels.check_payload: each signal's DBC range widened by
    half a resolution step, so the raw value next to a limit still rounds onto it).
    Stateless: the same for every receiver of these bytes."""
    codec = spec.codec
    out = np.empty(len(codec.field_names))
    if type(data) is not bytes:  # one compiled signature (a bytearray would be another)
        data = bytes(data)
    verdict = check_payload(codec.fields_i, codec.fields_f, codec.signals, codec.data_id, data, out)
    if verdict == PAYLOAD_CRC_FAILURE:
        return None, Rejection.CRC_FAILURE
    return codec.as_dict(out), _PROBLEMS.get(verdict)


_PROBLEMS = {PAYLOAD_NON_FINITE: Rejection.NON_FINITE, PAYLOAD_OUT_OF_RANGE: Rejection.OUT_OF_RANGE}


class Receiver:
    """Decodes and supervises the messages one node consumes.

    ``subscribe``: message names to accept (default: all). ``timeout_cycles``: a message is
    invalid once no good frame came for this many cycle times. ``max_delta_counter``: a
    counter step of 2..max_delta_counter means frames were lost but this one is good (as in
    AUTOSAR E2E); a larger step, or a step backwards, is a jump and the frame is rejected
    (the next in-sequence frame is accepted again). ``verifier``: checks the MAC and
    freshness of secured messages (without one their MAC is not looked at).
    """

    def __init__(
        self,
        catalogue: Catalogue,
        subscribe: Iterable[str] | None = None,
        timeout_cycles: float = TIMEOUT_CYCLES,
        max_delta_counter: int = MAX_DELTA_COUNTER,
        verifier: Verifier | None = None,
    ) -> None:
        self.catalogue = catalogue
        self.verifier = verifier
        self._cache = catalogue.decode_cache
        names = list(subscribe) if subscribe is not None else list(catalogue.messages)
        self._tracks: dict[int, _Track] = {}
        self._by_name: dict[str, _Track] = {}
        for name in names:
            spec = catalogue[name]
            track = _Track(
                spec=spec,
                timeout=timeout_cycles * spec.cycle_time,
            )
            self._tracks[spec.frame_id] = track
            self._by_name[name] = track
        self.max_delta_counter = max_delta_counter
        #: the catalogue's frames this receiver does not take (counted, never decoded)
        self.ignored_ids = frozenset(catalogue.by_id) - frozenset(self._tracks)
        self.received = 0
        self.accepted = 0
        self.ignored = 0
        self.rejected: dict[Rejection, int] = {reason: 0 for reason in Rejection}
        self.rejected_by_message: dict[str, int] = {}

    # -- frames ---------------------------------------------------------------------------

    def ignore(self, count: int = 1) -> None:
        """Count ``count`` frames of :attr:`ignored_ids` that a runner did not hand to
        :meth:`decode` (the same counts as if it had)."""
        self.received += count
        self.ignored += count

    def decode(self, frame_id: int, data: bytes, timestamp: float) -> Frame | None:
        """Supervise one received frame; return it decoded if accepted, else None."""
        self.received += 1
        track = self._tracks.get(frame_id)
        if track is None:
            if frame_id in self.catalogue.by_id:
                self.ignored += 1
                return None
            return self._reject(Rejection.UNKNOWN_ID, None)
        spec = track.spec
        if len(data) != spec.length:
            return self._reject(Rejection.WRONG_DLC, spec.name)
        # the stateless part of the verdict (CRC, values, ranges) is the same for every
        # receiver of these bytes: shared through the catalogue's cache (a frame delivered
        # to several receivers in one process is decoded once)
        cache = self._cache
        key = (frame_id, data)
        verdict = cache.get(key)
        if verdict is None:
            verdict = payload_verdict(spec, data)
            if len(cache) >= DECODE_CACHE_SIZE:
                cache.clear()
            cache[key] = verdict
        values, problem = verdict
        if problem is Rejection.CRC_FAILURE:
            return self._reject(problem, spec.name)
        counter = data[1] & 0x0F
        previous = track.counter
        last = track.last
        outage = last is None or timestamp - last.timestamp > track.timeout
        if last is not None and outage:
            previous = None  # after an outage the sequence starts afresh (sender restarted)
        if self.verifier is not None and spec.auth_byte is not None:
            # before the counter: a forged frame must not move the receiver's sequence
            problem_auth = self.verifier.check(
                spec.name, data, spec.data_id, spec.auth_byte, resync=outage
            )
            if problem_auth is not None:
                return self._reject(Rejection(problem_auth), spec.name)
        track.counter = counter
        if previous is not None:
            delta = (counter - previous) % COUNTER_MODULO
            if delta == 0:
                return self._reject(Rejection.COUNTER_REPEAT, spec.name)
            if delta > self.max_delta_counter:
                return self._reject(Rejection.COUNTER_JUMP, spec.name)
            track.lost += delta - 1
        if problem is not None:
            return self._reject(problem, spec.name)
        frame = Frame(spec.name, values, timestamp, counter)
        track.last = frame
        track.timed_out = False
        self.accepted += 1
        return frame

    def _reject(self, reason: Rejection, name: str | None) -> None:
        self.rejected[reason] += 1
        key = name if name is not None else "?"
        self.rejected_by_message[key] = self.rejected_by_message.get(key, 0) + 1
        return None

    # -- time -----------------------------------------------------------------------------

    def check_timeouts(self, now: float) -> list[str]:
        """Count each message that has just gone silent; return their names."""
        newly: list[str] = []
        for track in self._by_name.values():
            last = track.last
            if last is not None and not track.timed_out and now - last.timestamp > track.timeout:
                track.timed_out = True
                self.rejected[Rejection.TIMEOUT] += 1
                newly.append(track.spec.name)
        return newly

    def valid(self, name: str, now: float) -> bool:
        """Is ``name`` valid at ``now``: a good frame arrived within its timeout?"""
        last = self._track(name).last
        return last is not None and now - last.timestamp <= self._by_name[name].timeout

    def signal_valid(self, name: str, signal: str, now: float) -> bool:
        """A signal is valid when its message is (a bad frame is dropped whole)."""
        track = self._track(name)
        if signal not in {s.name for s in track.spec.signals}:
            raise KeyError(f"message {name} has no signal {signal!r}")
        return self.valid(name, now)

    def latest(self, name: str) -> Frame | None:
        """The last accepted frame of ``name`` (valid or not), if any."""
        return self._track(name).last

    def value(self, name: str, signal: str) -> float | None:
        """The last accepted value of ``name.signal``, if any."""
        last = self._track(name).last
        return None if last is None else last.signals[signal]

    def age(self, name: str, now: float) -> float:
        """Seconds since the last accepted frame of ``name`` (infinite if none yet)."""
        last = self._track(name).last
        return math.inf if last is None else now - last.timestamp

    def lost(self, name: str) -> int:
        """Frames of ``name`` missing from the counter sequence (small gaps only)."""
        return self._track(name).lost

    def rejected_timeout_count(self) -> int:
        return self.rejected[Rejection.TIMEOUT]

    @property
    def rejected_total(self) -> int:
        """Rejected frames (timeouts excluded: they are not frames)."""
        return sum(n for reason, n in self.rejected.items() if reason is not Rejection.TIMEOUT)

    def counts(self) -> dict[str, int]:
        """All counters, flat, for status reports and JSON."""
        out = {"received": self.received, "accepted": self.accepted, "ignored": self.ignored}
        out.update({f"rejected_{reason.value}": n for reason, n in self.rejected.items()})
        return out

    def _track(self, name: str) -> _Track:
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"receiver does not subscribe to {name!r}") from None
