"""One scheduler, two clocks: who steps when, and in what order, whatever the clock.

A :class:`Scheduler` owns a run's tick grid: each host's period and start on it, the timed
releases a host asks for between ticks (the gateway's delay line), the delivery of frames
to a host, and the order of the steps within a tick. What differs between the lock-step
and real time is only how time passes and how frames arrive and leave, so a clock is a
subclass that overrides :meth:`~Scheduler.wait_until`, :meth:`~Scheduler.begin_tick`,
:meth:`~Scheduler.emit` and :meth:`~Scheduler.end_tick` (the way simpy's
``RealtimeEnvironment`` overrides only ``step()`` of its ``Environment``):

* the lock-step (:mod:`bench.rig.lockstep`) runs every host of a plan in one process; its
  time jumps to each deadline, and a frame sent in a tick reaches every other host of its
  segment at the start of the next;
* real time (:mod:`bench.runtime.realtime`) runs one host per process; it sleeps until the
  deadline, and frames come from the buses while it waits.

Within a tick the order is: the timed releases due by the tick (each at its own time),
then the frames that arrived, then the hosts on the tick's grid in the order given. A host
whose node integrates over the time since its last step (the plant's physics) is stepped
only at the ticks where a step does more than integrate, and, before a frame reaches it, up
to its last tick before the frame: the same result as a step every tick, for a fraction of
the calls. A host whose step does nothing where nothing is due (the gateway between its
releases and its status) is likewise stepped only where its ``needs_step`` says so.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any


@dataclass(eq=False)
class Slot:
    """One host on the scheduler's grid: stepped every ``every`` ticks from ``start_tick``."""

    name: str
    host: Any
    segments: tuple[str, ...]
    every: int = 1
    start_tick: int = 0
    #: the host's node integrates (``NodeHost.integrates``): stepped only where needed
    integrates: bool = False
    #: the host's step does nothing at a tick where its ``needs_step`` is False (the
    #: gateway between its releases and its status): stepped only where needed
    sparse: bool = False
    steps: int = 0
    received: int = 0
    #: the last tick it was stepped at
    last_tick: int = -1
    #: an integrating host holds frames that act at this tick (None: none held)
    pending_tick: int | None = None
    #: frames the host does not take (its optional ``ignored_ids``): counted by the host's
    #: ``ignore(frame_id)``, not handed over, and no reason to bring it up to date
    ignores: frozenset[int] = frozenset()

    def __post_init__(self) -> None:
        if self.every < 1:
            raise ValueError(f"{self.name}: a host steps every tick or fewer, not {self.every}")
        self.ignores = frozenset(getattr(self.host, "ignored_ids", self.ignores))

    def on_grid(self, k: int) -> bool:
        return k >= self.start_tick and (k - self.start_tick) % self.every == 0

    def grid_before(self, k: int) -> int:
        """The last tick of its own grid before ``k`` (below ``start_tick``: none)."""
        return self.start_tick + ((k - 1 - self.start_tick) // self.every) * self.every

    def grid_from(self, k: int) -> int:
        """The first tick of its own grid at or after ``k`` (not before ``start_tick``)."""
        if k <= self.start_tick:
            return self.start_tick
        return self.start_tick + -(-(k - self.start_tick) // self.every) * self.every

    def ticks_to(self, k: int) -> int:
        """How many ticks of its grid there were up to ``k``, inclusive."""
        return 0 if k < self.start_tick else (k - self.start_tick) // self.every + 1


def timed(host: object) -> bool:
    """Does the host ask to be woken between ticks (an optional ``next_wakeup()``)?"""
    return callable(getattr(host, "next_wakeup", None))


class Scheduler:
    """The tick loop shared by both clocks; see the module's docstring for the order.

    ``tick``: the grid's period in seconds; tick ``k`` is at ``origin + k * tick``.
    """

    def __init__(self, slots: Sequence[Slot], tick: float, origin: float = 0.0) -> None:
        if not tick > 0:
            raise ValueError(f"the tick must be positive, got {tick}")
        self.slots = list(slots)
        self.tick = tick
        self.origin = origin
        self.timed = [s for s in self.slots if timed(s.host)]
        #: the tick being run (or, between ticks, the next one)
        self.k = 0
        #: the last tick whose steps ran
        self._ran = -1
        #: the ticks a clock that fell behind skipped last, ``range(*_skipped)``
        self._skipped = (0, 0)

    # -- what a clock overrides ---------------------------------------------------------------

    def wait_until(self, t: float) -> float:
        """Let time pass to ``t``, a timed release between ticks; returns the time to step
        the host at. The virtual clock is there at once."""
        return t

    def begin_tick(self, k: int, t: float) -> bool:
        """Let time pass to tick ``k`` (at ``t``) and hand over the frames that arrived
        (through :meth:`deliver`); False ends the run before the tick's steps."""
        return True

    def emit(self, slot: Slot, frames: list, stamp: float) -> None:
        """Frames a host's step sent at ``stamp``."""
        raise NotImplementedError

    def end_tick(self, k: int, t: float) -> int | None:
        """After tick ``k``'s steps: the next tick to run (a clock that fell behind may
        skip some), or None to end the run."""
        return k + 1

    # -- the machinery both clocks share --------------------------------------------------------

    def deliver(self, slot: Slot, segment: str, frame_id: int, data: bytes, stamp: float) -> None:
        """Hand one frame to a slot's host. A frame acts from the first tick after its
        stamp: an integrating host is first brought up to the tick before that one (where
        it would have been stepped), and, if frames handed over earlier were to act at an
        earlier tick, stepped there first, as if it had been stepped every tick. A frame the
        host does not take is only counted."""
        slot.received += 1
        if frame_id in slot.ignores:
            slot.host.ignore(frame_id)
            return
        if slot.integrates:
            acts_at = slot.grid_from(self._acts_at(stamp))
            if acts_at != slot.pending_tick:  # else brought up for that tick already
                self._bring_up(slot, acts_at)
        slot.host.receive(segment, frame_id, data, stamp)

    def _acts_at(self, stamp: float) -> int:
        """The tick a frame stamped ``stamp`` acts at: the first after the stamp, but not
        one already run or one a clock that fell behind skipped (then the next it runs),
        nor one after the tick being run."""
        first = math.floor((stamp - self.origin) / self.tick) + 1
        lo, hi = self._skipped
        if lo <= first < hi:
            first = hi
        return min(max(first, self._ran + 1), self.k)

    def _bring_up(self, slot: Slot, acts_at: int) -> None:
        """Before a frame that acts at tick ``acts_at`` (of the host's grid) reaches an
        integrating host: the frames it holds that act earlier are stepped at their tick,
        and the host is brought up to its last tick before ``acts_at`` that was not skipped
        (nothing was due on those ticks, else the host would have been stepped there, so a
        step sends nothing; if it does, the frames still go out)."""
        held = slot.pending_tick
        if held is not None and held < acts_at:
            self._step_late(slot, held)
        before = slot.grid_before(acts_at)
        lo, hi = self._skipped
        if lo <= before < hi:
            before = slot.grid_before(lo)
        if before > slot.last_tick and before >= slot.start_tick:
            self._step_late(slot, before)
        if slot.pending_tick is None:
            slot.pending_tick = acts_at

    def _step_late(self, slot: Slot, k: int) -> None:
        """Step a host at a tick already passed (its state as if stepped there)."""
        slot.last_tick = k
        slot.pending_tick = None
        stamp = self.origin + k * self.tick
        frames = slot.host.step(stamp)
        if frames:
            self.emit(slot, frames, stamp)

    def skip_to(self, k: int) -> None:
        """A clock that fell behind skips the ticks after the last one run, up to ``k``: no
        host is stepped late at one of them (frames that came then act at tick ``k``)."""
        self._skipped = (self._ran + 1, k)

    def run(self) -> int:
        """Run ticks until a clock's hook ends the run; returns the last tick run."""
        slots, timed_slots = self.slots, self.timed
        origin, tick = self.origin, self.tick
        emit = self.emit
        k = self.k
        last = k - 1
        while True:
            self.k = k
            t = origin + k * tick
            for slot in timed_slots:
                wake = slot.host.next_wakeup
                while (release := wake()) <= t:
                    now = self.wait_until(release)
                    emit(slot, slot.host.step(now), now)
            if not self.begin_tick(k, t):
                break
            for slot in slots:
                # on its grid: Slot.on_grid, inline (the loop's commonest question)
                off_grid = k < slot.start_tick or (k - slot.start_tick) % slot.every
                if slot.integrates:
                    held = slot.pending_tick
                    if held is not None and held < k:
                        self._step_late(slot, held)  # frames that came between its steps
                    if off_grid or not slot.host.needs_step(t):
                        continue
                elif off_grid or (slot.sparse and not slot.host.needs_step(t)):
                    continue
                slot.steps += 1
                slot.last_tick = k
                slot.pending_tick = None
                emit(slot, slot.host.step(t), t)
            last = self._ran = k
            following = self.end_tick(k, t)
            if following is None:
                break
            k = following
        self.k = last + 1
        for slot in slots:
            if slot.integrates or slot.sparse:  # what a host stepped every tick counts
                slot.steps = slot.ticks_to(last)
        return last
