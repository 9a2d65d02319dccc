"""The real-time runner: the imperative shell around a host, one OS process per node.

The scheduler is the lock-step's (:mod:`bench.runtime.scheduler`) on the wall clock: each
tick, wake at the absolute deadline (see bench.runtime.clock), drain the buses, step the
host at the deadline's time, send what is due. A step that ends after the next deadline is
an overrun; if the process fell more than a tick behind, the missed ticks are skipped and
the next step gets the later deadline, so the plant still integrates all the elapsed time.
The plant, whose physics integrates over the time since its last step, is woken only at
the ticks where a step does more than integrate (a transmission, the timeout check): the
frames that came meanwhile are read then, and each acts from the tick after its arrival,
where the scheduler steps the plant late, as in the lock-step. The gateway likewise sleeps
through the ticks where nothing is due and wakes for each release and its status, and at
least as often as its shortest delay allows (every frame is read before its release).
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
from bench.runtime.scheduler import Scheduler, Slot
from bench.transport.reader import frame_reader
from bench.transport.udp_loopback import UNDECODABLE

log = logging.getLogger(__name__)

#: A wake-up this late, or a step that overran, is kept in the report's ``stalls`` (its
#: time on the node clock, which every process of a machine shares): stalls of several
#: nodes at once are the machine's, not a node's.
STALL_S = 0.001
MAX_STALLS = 1000

#: The longest a host that steps only where needed (the plant, the driver, the gateway)
#: sleeps between wakes, in ticks (it wakes anyway for what is due)
MAX_IDLE_TICKS = 20

#: Reading a backlog between ticks stops this long before the next deadline (the last read
#: may also process what the kernel queued behind the socket lock meanwhile).
IDLE_DRAIN_MARGIN_S = 0.0005

#: After the last step, the frames still waiting are read for at most this long (wall
#: seconds): a flood does not hold a stop up.
FINAL_READ_S = 0.5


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
    Receiving takes at most ``rx_time_share`` of a tick (and ``max_rx_per_tick`` frames per
    bus): under a flood the rest waits in the socket, whose buffer is bounded (the kernel
    drops and counts the overflow), and the node keeps its cycle. When the run ends, what
    still waits on the buses is read and handed to the host (for up to ``FINAL_READ_S``;
    nothing is stepped or sent any more), so its counts hold every frame that reached it
    before it stopped, and a recorder writes them. ``checkpoint(now)`` is called every
    ``checkpoint_every`` seconds after a step (to save the host's state; an OSError is
    counted, not fatal). Returns the runner's report.
    """
    clock = clock or DeadlineClock()
    stop = stop or StopFlag()
    slot = Slot(
        getattr(host, "name", type(host).__name__),
        host,
        tuple(buses),
        integrates=bool(getattr(host, "integrates", False)),
        sparse=bool(getattr(host, "sparse", False)),
    )
    start = clock.now()
    wall = _WallClock(slot, buses, clock, stop, start, duration, max_rx_per_tick, rx_time_share)
    wall.checkpoint, wall.checkpoint_every = checkpoint, checkpoint_every
    cpu_start, sleeps_start = time.process_time(), clock.sleeps
    closed = False
    try:
        if on_started is not None:
            on_started()
        wall.run()
        wall.io.read_rest(host.receive)
    finally:
        kernel_drops = wall.io.kernel_drops()
        for bus in buses.values():
            try:
                bus.shutdown()
            except Exception as exc:  # shutdown must not mask the original error
                log.warning("bus shutdown failed: %s", exc)
        closed = True
    io = wall.io
    return RunnerReport(
        host=host.stats(),
        ticks=len(wall.lateness),
        tick_period_s=host.tick_period,
        wall_s=clock.now() - start,
        stopped_by=stop.signal_name or ("duration" if duration is not None else ""),
        lateness=percentiles(wall.lateness),
        overruns=host.overruns,
        skipped_ticks=wall.skipped_ticks,
        rx_shed_ticks=io.shed_ticks,
        rx_frames=io.frames,
        rx_kernel_dropped=kernel_drops,
        rx_not_frames=io.error_frames,
        rx_clock_steps=io.clock_steps,
        tx_failed=io.tx_failed,
        checkpoints=wall.checkpoints,
        checkpoint_failures=wall.checkpoint_failures,
        buses_closed=closed,
        cpu_s=time.process_time() - cpu_start,
        wakes=clock.sleeps - sleeps_start,
        stalls=wall.stalls,
    )


class _WallClock(Scheduler):
    """The scheduler on the wall clock, for one host on real buses: it sleeps until each
    deadline (reading a backlog meanwhile), hands over what the buses hold, sends what a
    step returns; a step that ends after the next deadline is an overrun, and a clock more
    than a tick behind skips the missed ticks (the host's next step then covers them)."""

    def __init__(
        self,
        slot: Slot,
        buses: Mapping[str, can.BusABC],
        clock: DeadlineClock,
        stop: StopFlag,
        start: float,
        duration: float | None,
        max_rx_per_tick: int,
        rx_time_share: float,
    ) -> None:
        super().__init__([slot], slot.host.tick_period, origin=start)
        self.slot = slot
        self.clock = clock
        self.stop = stop
        self.end = math.inf if duration is None else start + duration
        self.io = _BusIO(
            lambda segment, fid, data, stamp: self.deliver(slot, segment, fid, data, stamp),
            buses,
            epoch_offset(),
            max_rx_per_tick,
            clock.scale,
            # a share of the tick as it passes on the wall clock (longer when time is scaled)
            rx_time_share * slot.host.tick_period / clock.scale,
        )
        self.lateness = array("d")
        self.stalls: list[list[float]] = []  # [node time, seconds lost]
        self.skipped_ticks = 0
        self.checkpoint: Callable[[float], None] | None = None
        self.checkpoint_every = CHECKPOINT_EVERY_S
        self.checkpoints = self.checkpoint_failures = 0
        self._next_checkpoint = start
        #: the most ticks between two wakes of a host that steps only where needed (fewer
        #: if it must read its buses more often, as the gateway says: ``max_idle_s``)
        max_idle = getattr(slot.host, "max_idle_s", math.inf)
        idle = max_idle / self.tick
        self._idle_ticks = MAX_IDLE_TICKS if idle >= MAX_IDLE_TICKS else max(1, math.floor(idle))

    def wait_until(self, t: float) -> float:
        io, clock = self.io, self.clock
        io.drain_until(t / clock.scale - IDLE_DRAIN_MARGIN_S)
        clock.sleep_until(t)
        io.drain()
        return clock.now()

    def begin_tick(self, k: int, t: float) -> bool:
        if self.stop.is_set():
            return False
        io = self.io
        # a backlog (a flood) is read while waiting, up to shortly before the deadline
        io.drain_until(t / self.clock.scale - IDLE_DRAIN_MARGIN_S)
        now = self.clock.sleep_until(t)
        late = now - t
        self.lateness.append(late)
        if late > STALL_S and len(self.stalls) < MAX_STALLS:
            self.stalls.append([t, late])
        if now >= self.end:
            return False
        io.drain()
        return True

    def emit(self, slot: Slot, frames: list, stamp: float) -> None:
        # the host steps on the nominal tick time: transmissions stay on the tick grid
        # however early or late this wake-up was
        if frames:
            self.io.send(frames)

    def end_tick(self, k: int, t: float) -> int | None:
        host = self.slot.host
        if host.finished:
            self.stop.set("finished")
            return None
        # a checkpoint holds the host's state at a tick it was stepped at
        due = self.checkpoint is not None and t >= self._next_checkpoint
        if due and self.slot.last_tick == k:
            self._save_checkpoint(t)
        # the next wake: the next tick, or for an integrating host the next it must step at
        slot = self.slot
        following = self._next_needed(k + 1) if slot.integrates or slot.sparse else k + 1
        deadline = t + (following - k) * self.tick
        after = self.clock.now()
        if after > deadline:  # the step ended after the next wake's deadline
            host.overruns += 1
            if len(self.stalls) < MAX_STALLS:
                self.stalls.append([t, after - t])
            behind = math.floor((after - deadline) / self.tick)
            if behind >= 1:
                self.skipped_ticks += behind
                following += behind
                self.skip_to(following)
        return None if self.stop.is_set() else following

    def _next_needed(self, k: int) -> int:
        """A host that steps only where needed sleeps through the other ticks: the first
        tick from ``k`` on where it must step even if no frame comes, or the last its
        ``max_idle_s`` allows. Frames that come meanwhile are read at that wake, stamped
        when they arrived: for an integrating host they act at their own ticks (the
        scheduler steps the host there late), the gateway releases them at their own times."""
        host, origin, tick = self.slot.host, self.origin, self.tick
        # (the gateway's frames in flight make no tick needed: each has a wake of its own)
        needs_step = getattr(host, "needs_tick", host.needs_step)
        last = k + self._idle_ticks - 1
        while k < last and not needs_step(origin + k * tick):
            k += 1
        return k

    def _save_checkpoint(self, t: float) -> None:
        self._next_checkpoint = t + self.checkpoint_every
        try:
            self.checkpoint(t)
            self.checkpoints += 1
        except OSError as exc:
            self.checkpoint_failures += 1
            if self.checkpoint_failures == 1:
                log.warning("checkpoint failed: %s", exc)


#: a frame converted to the nodes' clock this far ahead of now, or this long ago, tells of
#: a step of the wall clock since the offset was measured (a frame may wait in its socket
#: through a stall of the machine, never for seconds, and never arrives before now)
MAX_RX_AHEAD_S = 0.005
MAX_RX_AGE_S = 2.0


class _BusIO:
    """Moving frames between the buses and the host (``receive``), with the counts the
    report needs."""

    def __init__(
        self,
        receive: Callable[[str, int, bytes, float], None],
        buses: Mapping[str, can.BusABC],
        offset: float,
        budget: int,
        scale: float = 1.0,
        time_budget: float = 0.0005,
    ) -> None:
        self.receive = receive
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
        self.receive(segment, frame_id, data, arrived * self.scale)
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

    def read_rest(self, receive: Callable[[str, int, bytes, float], None]) -> None:
        """After the last step: every frame still waiting, to ``receive`` (the host itself,
        not the scheduler, which would step it), until the buses are empty or for at most
        ``FINAL_READ_S``."""
        self.receive = receive
        self.drain_until(time.monotonic() + FINAL_READ_S)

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
