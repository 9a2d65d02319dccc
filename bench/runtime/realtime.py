"""The real-time runner: the imperative shell around a host, one OS process per node.

Each tick: wake at the absolute deadline (see bench.runtime.clock), drain the buses, step the host
at the deadline's time, send what is due, move the deadline one tick on. A step that ends
after the next deadline is an overrun; if the process fell more than a tick behind, the
missed ticks are skipped and the next step gets the later deadline, so the plant still
integrates all the elapsed time.
"""

from __future__ import annotations

import logging
import math
import signal
import threading
import time
from array import array
from collections.abc import Callable, Mapping
from typing import Protocol

import can

from bench.runtime.checkpoint import CHECKPOINT_EVERY_S
from bench.runtime.clock import DeadlineClock
from bench.runtime.host import RawFrame
from bench.runtime.report import RunnerReport
from bench.transport.reader import frame_reader
from bench.transport.udp_loopback import UNDECODABLE

log = logging.getLogger(__name__)

#: A wake-up this late, or a step that overran, is kept in the report's ``stalls`` (its
#: time on the node clock, which every process of a machine shares): stalls of several
#: nodes at once are the machine's, not a node's.
STALL_S = 0.001
MAX_STALLS = 1000

#: Reading a backlog between ticks stops this long before the next deadline (the last read
#: may also process what the kernel queued behind the socket lock meanwhile).
IDLE_DRAIN_MARGIN_S = 0.0005


class Host(Protocol):
    """What the runner drives: a node host, the gateway, the recorder..."""

    tick_period: float
    overruns: int
    finished: bool

    def receive(self, segment: str, frame_id: int, data: bytes, timestamp: float) -> None: ...

    def step(self, now: float) -> list[RawFrame]: ...

    def stats(self) -> dict[str, object]: ...


def epoch_offset() -> float:
    """``time.time() - time.monotonic()``: converts kernel frame timestamps to our clock."""
    samples = []
    for _ in range(5):
        t0 = time.monotonic()
        wall = time.time()
        t1 = time.monotonic()
        samples.append((t1 - t0, wall - 0.5 * (t0 + t1)))
    return min(samples)[1]


def percentiles(values: array, quantiles: tuple[float, ...] = (50, 99)) -> dict[str, float]:
    """p50 / p99 / max of ``values`` in milliseconds (empty -> zeros)."""
    if not values:
        return {**{f"p{q:g}_ms": 0.0 for q in quantiles}, "max_ms": 0.0, "n": 0}
    ordered = sorted(values)
    n = len(ordered)
    out: dict[str, float] = {}
    for q in quantiles:
        index = min(n - 1, max(0, math.ceil(q / 100.0 * n) - 1))
        out[f"p{q:g}_ms"] = ordered[index] * 1e3
    out["max_ms"] = ordered[-1] * 1e3
    out["n"] = n
    return out


class StopFlag:
    """Set from a signal handler or another thread; the loop checks it every tick."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self.signal_name = ""

    def set(self, signal_name: str = "") -> None:
        self.signal_name = self.signal_name or signal_name
        self._event.set()

    def is_set(self) -> bool:
        return self._event.is_set()


def install_stop_handlers(stop: StopFlag) -> None:
    """SIGINT and SIGTERM ask the loop to stop; it then closes the buses and returns."""

    def handler(signum: int, _frame: object) -> None:
        stop.set(signal.Signals(signum).name)

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def run_realtime(
    host: Host,
    buses: Mapping[str, can.BusABC],
    *,
    clock: DeadlineClock | None = None,
    duration: float | None = None,
    stop: StopFlag | None = None,
    max_rx_per_tick: int = 512,
    rx_time_share: float = 0.3,
    on_started: Callable[[], None] | None = None,
    checkpoint: Callable[[float], None] | None = None,
    checkpoint_every: float = CHECKPOINT_EVERY_S,
) -> RunnerReport:
    """Run ``host`` on ``buses`` until ``stop`` is set or ``duration`` has passed.

    A host with an optional ``next_wakeup()`` (the gateway) is also woken for its own timed
    events between ticks. The buses are shut down on the way out, whatever happens.
    Receiving takes at most ``rx_time_share`` of a tick (and
    ``max_rx_per_tick`` frames per bus): under a flood the rest waits in the socket, whose
    buffer is bounded (the kernel drops and counts the overflow), and the node keeps its
    cycle. ``checkpoint(now)`` is called every ``checkpoint_every`` seconds
    after a step (to save the host's state; an OSError is counted, not fatal). Returns the
    runner's report.
    """
    clock = clock or DeadlineClock()
    stop = stop or StopFlag()
    io = _BusIO(
        host, buses, epoch_offset(), max_rx_per_tick, clock.scale, rx_time_share * host.tick_period
    )
    tick = host.tick_period
    lateness = array("d")
    stalls: list[list[float]] = []  # [node time, seconds lost]
    skipped_ticks = 0
    cpu_start = time.process_time()
    start = clock.now()
    deadline = start
    end = math.inf if duration is None else start + duration
    next_wakeup = getattr(host, "next_wakeup", None)
    next_checkpoint = start
    checkpoints = checkpoint_failures = 0
    closed = False
    try:
        if on_started is not None:
            on_started()
        while not stop.is_set():
            if next_wakeup is not None:
                event = next_wakeup()
                if event < deadline:
                    io.drain_until(event / clock.scale - IDLE_DRAIN_MARGIN_S)
                    clock.sleep_until(event)
                    io.drain()
                    io.send(host.step(clock.now()))
                    continue
            # a backlog (a flood) is read while waiting, up to shortly before the deadline
            io.drain_until(deadline / clock.scale - IDLE_DRAIN_MARGIN_S)
            now = clock.sleep_until(deadline)
            late = now - deadline
            lateness.append(late)
            if late > STALL_S and len(stalls) < MAX_STALLS:
                stalls.append([deadline, late])
            if now >= end:
                break
            io.drain()
            # the host steps on the nominal tick time: transmissions stay on the tick grid
            # however early or late this wake-up was
            io.send(host.step(deadline))
            if host.finished:
                stop.set("finished")
                break
            if checkpoint is not None and deadline >= next_checkpoint:
                next_checkpoint = deadline + checkpoint_every
                try:
                    checkpoint(deadline)
                    checkpoints += 1
                except OSError as exc:
                    checkpoint_failures += 1
                    if checkpoint_failures == 1:
                        log.warning("checkpoint failed: %s", exc)
            deadline += tick
            after = clock.now()
            if after > deadline:
                host.overruns += 1
                if len(stalls) < MAX_STALLS:
                    stalls.append([deadline - tick, after - deadline + tick])
                behind = math.floor((after - deadline) / tick)
                if behind >= 1:
                    skipped_ticks += behind
                    deadline += behind * tick
    finally:
        kernel_drops = io.kernel_drops()
        for bus in buses.values():
            try:
                bus.shutdown()
            except Exception as exc:  # shutdown must not mask the original error
                log.warning("bus shutdown failed: %s", exc)
        closed = True
    return RunnerReport(
        host=host.stats(),
        ticks=len(lateness),
        tick_period_s=tick,
        wall_s=clock.now() - start,
        stopped_by=stop.signal_name or ("duration" if duration is not None else ""),
        lateness=percentiles(lateness),
        overruns=host.overruns,
        skipped_ticks=skipped_ticks,
        rx_shed_ticks=io.shed_ticks,
        rx_frames=io.frames,
        rx_kernel_dropped=kernel_drops,
        rx_not_frames=io.error_frames,
        rx_clock_steps=io.clock_steps,
        tx_failed=io.tx_failed,
        checkpoints=checkpoints,
        checkpoint_failures=checkpoint_failures,
        buses_closed=closed,
        cpu_s=time.process_time() - cpu_start,
        stalls=stalls,
    )


#: a frame converted to the nodes' clock this far ahead of now, or this long ago, tells of
#: a step of the wall clock since the offset was measured (a frame may wait in its socket
#: through a stall of the machine, never for seconds, and never arrives before now)
MAX_RX_AHEAD_S = 0.005
MAX_RX_AGE_S = 2.0


class _BusIO:
    """Moving frames between the buses and the host, with the counts the report needs."""

    def __init__(
        self,
        host: Host,
        buses: Mapping[str, can.BusABC],
        offset: float,
        budget: int,
        scale: float = 1.0,
        time_budget: float = 0.0005,
    ) -> None:
        self.host = host
        self.buses = buses
        self.offset = offset
        self.budget = budget
        self.scale = scale
        self.time_budget = time_budget
        self.shed_ticks = 0
        self.clock_steps = 0
        self.frames = 0
        self.error_frames = 0
        self.tx_failed = 0
        #: one non-blocking reader per segment, chosen once (the fast path where the bus
        #: has one)
        self._readers = [(segment, frame_reader(bus)) for segment, bus in buses.items()]

    def _take(self, segment: str, read: Callable[[], object]) -> bool:
        """Read one frame and hand it to the host; False when the socket is empty."""
        item = read()
        if item is None:
            return False
        self.frames += 1
        if item is UNDECODABLE:
            self.error_frames += 1
            return True
        stamp, frame_id, data = item
        # kernel time stamps (wall clock) onto the nodes' clock
        arrived = stamp - self.offset
        if not -MAX_RX_AGE_S < arrived - time.monotonic() < MAX_RX_AHEAD_S:
            arrived = self._clock_stepped(stamp)
        self.host.receive(segment, frame_id, data, arrived * self.scale)
        return True

    def _clock_stepped(self, stamp: float) -> float:
        """A frame stamped in the future, or long ago: the wall clock the kernel stamps
        with has been stepped (NTP, a virtual machine's time sync; seen here: +15.8 s in
        the middle of a run, which held every frame of the gateway's delay line 15.8 s).
        Measure the offset again; what still makes no sense (an interface whose stamps are
        not wall-clock time) is taken as received now."""
        offset = epoch_offset()
        if abs(offset - self.offset) > MAX_RX_AHEAD_S:
            self.offset = offset
            self.clock_steps += 1
        arrived = stamp - self.offset
        now = time.monotonic()
        return arrived if -MAX_RX_AGE_S < arrived - now < MAX_RX_AHEAD_S else now

    def drain(self) -> None:
        """Hand every waiting frame to the host (at most ``budget`` per bus and
        ``time_budget`` seconds per call; the rest stays in the socket buffer for the next
        call)."""
        share = self.time_budget / max(1, len(self._readers))  # a flood on one segment
        for segment, read in self._readers:  # must not starve the other
            give_up = time.monotonic() + share
            for n in range(1, self.budget + 1):
                if not self._take(segment, read):
                    break
                if n % 4 == 0 and time.monotonic() > give_up:
                    self.shed_ticks += 1
                    break
            else:
                self.shed_ticks += 1

    def drain_until(self, end: float) -> None:
        """Between ticks: read what is waiting, round robin over the buses, until they are
        empty or the monotonic clock reaches ``end``. Costs one empty read per bus when
        there is no backlog."""
        waiting = list(self._readers)
        while waiting and time.monotonic() < end:
            waiting = [entry for entry in waiting if self._take(*entry)]

    def kernel_drops(self) -> dict[str, int | None]:
        """Frames each bus's socket lost to a full buffer, where the transport can tell."""
        out = {}
        for segment, bus in self.buses.items():
            probe = getattr(bus, "kernel_drops", None)
            out[segment] = probe() if callable(probe) else None
        return out

    def send(self, frames: list[RawFrame]) -> None:
        for segment, frame_id, data in frames:
            bus = self.buses.get(segment)
            if bus is None:
                continue
            try:
                bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))
            except can.CanError as exc:
                self.tx_failed += 1
                if self.tx_failed == 1:
                    log.warning("send failed on %s: %s", segment, exc)
