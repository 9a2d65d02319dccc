"""The gateway host: frames in flight on a heap, released at their absolute deadlines. Pure.

Implements the runner's host contract (``receive`` / ``step``) and also tells the runner when
its next frame is due (``next_wakeup``), so releases are not rounded to the runner's tick.
It sends ``GatewayStatus`` on both segments; ``Flags`` bit 0: frames were lost on purpose,
bit 1: noise is being added, bit 2: frames were corrupted on purpose.
"""

from __future__ import annotations

import heapq
import itertools
import math

from bench.codec import Catalogue, Encoder, Receiver
from bench.gateway.impairment import ImpairmentModel
from bench.gateway.setup import GatewaySetup
from bench.runtime.host import RawFrame
from bench.runtime.node import NodeState
from bench.runtime.transmit import Transmitter

STATUS = "GatewayStatus"
_U16 = 0xFFFF
#: what reading a backlog and the releases that come with it may take at a wake
READ_MARGIN_S = 0.002


class GatewayHost:
    #: its frames are released on their own deadlines (``next_wakeup``); the tick only
    #: drains the buses and sends the heartbeat
    tick_period = 0.002
    #: a step at a tick where :meth:`needs_step` is False does nothing, so a clock may
    #: skip such ticks (real time sleeps through them, reading the buses at the next wake)
    sparse = True

    def __init__(self, catalogue: Catalogue, setup: GatewaySetup, seed: int = 0) -> None:
        self.catalogue = catalogue
        #: it sits on every segment, between them
        self.segments: tuple[str, ...] = catalogue.segments_of("Gateway")
        self.model = ImpairmentModel(catalogue, setup, seed)
        self.model.warm()  # its kernels loaded now, not on the first frame
        next(iter(catalogue)).codec.warm()
        self.setup = setup
        self.encoder = Encoder(catalogue)
        # only to count what is unknown or malformed on either side (nothing is consumed)
        self.receiver = Receiver(catalogue, [])
        self.transmitter = Transmitter(
            catalogue,
            {STATUS: catalogue[STATUS].cycle_time},
            self.encoder,
            tolerance=0.5 * self.tick_period,
        )
        self.transmitter.warm()
        self._running = catalogue.encode_map(STATUS, "State", NodeState)[NodeState.RUNNING]
        self._heap: list[tuple[float, int, str, int, bytes]] = []
        self._seq = itertools.count()
        self.overruns = 0
        self.finished = False
        self.released = 0
        self.tx_frames = 0  # its own messages (the status, on every segment)
        self.release_lateness: list[float] = []
        #: how long it may go without reading its buses: a frame that waited this long
        #: unread is still read before its release, whatever the stream's delay
        self.max_idle_s = self.model.shortest_delay() - READ_MARGIN_S

    def receive(self, segment: str, frame_id: int, data: bytes, timestamp: float) -> None:
        if not self.model.streams.get((segment, frame_id)):
            self.receiver.decode(frame_id, data, timestamp)  # counts unknown / ignored
            return
        for release, target, fid, payload in self.model.process(segment, frame_id, data, timestamp):
            heapq.heappush(self._heap, (release, next(self._seq), target, fid, payload))

    @property
    def ignored_ids(self) -> frozenset[int]:
        """The catalogue's frames it forwards on no segment: a runner may count them with
        :meth:`ignore` instead of handing them over (the same counts)."""
        forwarded = {fid for _, fid in self.model.streams}
        return frozenset(self.catalogue.by_id) - forwarded

    def ignore(self, frame_id: int, count: int = 1) -> None:
        self.receiver.ignore(count)

    def next_wakeup(self) -> float:
        return self._heap[0][0] if self._heap else math.inf

    def needs_step(self, now: float) -> bool:
        """Is anything due at ``now``: a frame to release or the status?"""
        heap = self._heap
        return bool(heap and heap[0][0] <= now) or self.transmitter.any_due(now)

    def needs_tick(self, now: float) -> bool:
        """Asked ahead of time, whether a tick at ``now`` will be needed: the frames now
        in flight will have had their own releases (``next_wakeup``) by then, so only the
        status makes it so."""
        return self.transmitter.any_due(now)

    def step(self, now: float) -> list[RawFrame]:
        out: list[RawFrame] = []
        heap = self._heap
        while heap and heap[0][0] <= now:
            release, _, target, fid, payload = heapq.heappop(heap)
            out.append((target, fid, payload))
            self.release_lateness.append(now - release)
            self.released += 1
        transmitter = self.transmitter
        if transmitter.any_due(now):
            transmitter.offer(STATUS, self._status())
            sent, errors = transmitter.transmit(now)
            if errors:  # its own status, of its own counters: a bug, not a bad input
                raise errors[0]
            for frame_id, payload in sent:
                out.extend((segment, frame_id, payload) for segment in self.segments)
                self.tx_frames += 1
        return out

    def _status(self) -> dict[str, float]:
        totals = {"lost": 0, "noised": 0, "corrupted": 0}
        for stream in self.model.streams.values():
            c = stream.counters
            totals["lost"] += c.dropped + c.burst_dropped
            totals["noised"] += c.noised
            totals["corrupted"] += c.corrupted
        flags = (totals["lost"] > 0) | (totals["noised"] > 0) << 1 | (totals["corrupted"] > 0) << 2
        return {
            "State": self._running,
            "RxRejected": min(self.receiver.rejected_total, _U16),
            "Overruns": min(self.overruns, _U16),
            "Flags": flags,
        }

    def stats(self) -> dict[str, object]:
        lateness = sorted(self.release_lateness)
        return {
            "node": "Gateway",
            "streams": self.model.stats(),
            "released": self.released,
            "tx_frames": self.tx_frames,
            "in_flight": len(self._heap),
            "release_lateness_p99_ms": (
                1e3 * lateness[int(0.99 * (len(lateness) - 1))] if lateness else None
            ),
            "unrouted": self.receiver.counts(),
        }
