"""The one scheduler of both clocks (bench.runtime.scheduler): the order within a tick,
each host's grid, the timed releases, and the integrating host stepped only where needed
with the frames of a step every tick.

The small hosts below are hosts in their own right (the scheduler's protocol is four
methods), written to log what the scheduler does to them; the whole-rig test runs the real
plan's hosts."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from bench.codec import Catalogue
from bench.rig.lockstep import Lockstep
from bench.rig.plan import make_plan
from bench.runtime.scheduler import Scheduler, Slot
from bench.scenario import load_scenario


class LoggingHost:
    """Sends one frame per step on its segment; logs every step and frame it gets."""

    def __init__(self, name: str, log: list, wakeups: list[float] = ()) -> None:
        self.name = name
        self.log = log
        self.wakeups = sorted(wakeups)

    def receive(self, segment: str, frame_id: int, data: bytes, stamp: float) -> None:
        self.log.append(("rx", self.name, frame_id, round(stamp, 6)))

    def step(self, now: float) -> list:
        self.log.append(("step", self.name, round(now, 6)))
        while self.wakeups and self.wakeups[0] <= now:
            self.wakeups.pop(0)
        return [("bus", len(self.log), b"")]


class TimedHost(LoggingHost):
    def next_wakeup(self) -> float:
        return self.wakeups[0] if self.wakeups else math.inf


class ToBus(Scheduler):
    """A virtual clock whose bus hands each frame to every other slot at the next tick."""

    def __init__(self, slots: list[Slot], ticks: int) -> None:
        super().__init__(slots, 0.001)
        self.ticks = ticks
        self.pending: list = []

    def emit(self, slot: Slot, frames: list, stamp: float) -> None:
        self.pending += [(slot, fid, stamp) for _, fid, _ in frames]

    def begin_tick(self, k: int, t: float) -> bool:
        pending, self.pending = self.pending, []
        for sender, fid, stamp in pending:
            for slot in self.slots:
                if slot is not sender:
                    self.deliver(slot, "bus", fid, b"", stamp)
        return True

    def end_tick(self, k: int, t: float) -> int | None:
        return k + 1 if k + 1 < self.ticks else None


def test_a_tick_runs_timed_releases_then_deliveries_then_the_grid_in_order() -> None:
    log: list = []
    fast = LoggingHost("fast", log)
    slow = LoggingHost("slow", log)
    gate = TimedHost("gate", log, wakeups=[0.0015])
    slots = [Slot("fast", fast, ("bus",)), Slot("slow", slow, ("bus",), every=2, start_tick=1)]
    slots.append(Slot("gate", gate, ("bus",), every=10))
    last = ToBus(slots, ticks=3).run()
    assert last == 2
    steps = [(e[1], e[2]) for e in log if e[0] == "step"]
    assert steps == [
        ("fast", 0.0),
        ("gate", 0.0),  # on its grid at 0
        ("fast", 0.001),
        ("slow", 0.001),  # every 2 ticks from tick 1
        ("gate", 0.0015),  # its timed release, at its own time, before tick 2
        ("fast", 0.002),
    ]
    at_two = log[log.index(("step", "gate", 0.0015)) :]
    # tick 2: the release's frame and tick 1's frames arrive after the release ran and
    # before any step of the tick, stamped when they were sent
    assert [e[0] for e in at_two[:-1]] == ["step"] + ["rx"] * (len(at_two) - 2)
    assert {e[3] for e in at_two[1:-1]} == {0.001, 0.0015}


class Integrator:
    """An integrating host: its state is the time it integrated to; it needs a step only on
    the ticks a frame is due from it (every 5th), or when a frame has reached it."""

    integrates = True

    def __init__(self) -> None:
        self.at = 0.0
        self.inbox: list[float] = []
        self.calls: list[float] = []
        self.received_at: list[float] = []

    def needs_step(self, now: float) -> bool:
        return bool(self.inbox) or round(now * 1000) % 5 == 0

    def receive(self, segment: str, frame_id: int, data: bytes, stamp: float) -> None:
        self.inbox.append(stamp)
        self.received_at.append(self.at)  # where it had integrated to when the frame came

    def step(self, now: float) -> list:
        self.calls.append(now)
        self.at = now
        due = round(now * 1000) % 5 == 0
        self.inbox.clear()
        return [("bus", 1, b"")] if due else []


def test_an_integrating_host_is_brought_to_the_tick_before_a_frame_reaches_it() -> None:
    log: list = []
    sender = TimedHost("sender", log, wakeups=[0.0072])
    plant = Integrator()
    slots = [Slot("plant", plant, ("bus",), integrates=True), Slot("sender", sender, ("bus",), 100)]
    scheduler = ToBus(slots, ticks=20)
    scheduler.run()
    # stepped on its transmissions and to take the sender's frames (its tick-0 step's at 1;
    # its release's at 8, after a catch-up to tick 7 where the plant would have been);
    # nothing else
    assert [round(t * 1000) for t in plant.calls] == [0, 1, 5, 7, 8, 10, 15]
    assert plant.received_at == [0.0, 0.007]
    assert slots[0].steps == 20  # it reports the ticks of its grid, as if stepped on each


class FallsBehind(ToBus):
    """A clock that falls behind after tick 3 and skips ticks 4 and 5, as real time does."""

    def end_tick(self, k: int, t: float) -> int | None:
        following = super().end_tick(k, t)
        if following == 4:
            self.skip_to(6)
            return 6
        return following


def test_a_frame_after_skipped_ticks_brings_an_integrating_host_to_the_last_tick_run() -> None:
    sender = TimedHost("sender", [], wakeups=[0.0055])
    plant = Integrator()
    slots = [Slot("plant", plant, ("bus",), integrates=True), Slot("sender", sender, ("bus",), 100)]
    FallsBehind(slots, ticks=12).run()
    # the release's frame reaches it at tick 6: it is brought to tick 3, the last tick run,
    # not to tick 5, which was skipped (and on which a frame was due)
    assert [round(t * 1000) for t in plant.calls] == [0, 1, 3, 6, 10]
    assert plant.received_at == [0.0, 0.003]


def _run(catalogue: Catalogue, where_needed: bool) -> tuple[dict, dict[str, int]]:
    scenario = load_scenario("smoke")
    plan = make_plan(scenario, "smoke", scenario.gateway, catalogue)
    sim = Lockstep(plan, catalogue)
    # the plan's integrating hosts: the plant, the brake unit (each tick between its events
    # run as it would have been), and the driver, which plays its scenario by the clock
    # alone; and the gateway, whose step does nothing where nothing is due
    integrating = [slot for slot in sim.hosts if slot.integrates]
    sparse = [slot for slot in sim.hosts if slot.sparse]
    assert {slot.name for slot in integrating} == {"plant", "brake_unit", "driver"}
    assert {slot.name for slot in sparse} == {"gateway"}
    calls = dict.fromkeys((slot.name for slot in integrating + sparse), 0)
    for slot in integrating + sparse:
        slot.integrates = where_needed and slot in integrating
        slot.sparse = where_needed and slot in sparse
        step = slot.host.step

        def counted(now: float, step=step, name=slot.name) -> list:
            calls[name] += 1
            return step(now)

        slot.host.step = counted
    return sim.run().frames, calls


def test_the_hosts_stepped_only_where_needed_send_the_frames_of_every_tick(
    catalogue: Catalogue,
) -> None:
    every_tick, calls_every_tick = _run(catalogue, where_needed=False)
    where_needed, calls_where_needed = _run(catalogue, where_needed=True)
    for segment in every_tick:
        assert where_needed[segment] == every_tick[segment], segment
    # the plant at its 10 ms transmissions and checks and the ticks frames act at; the
    # driver, which takes no frame, at its 20 ms command only (of a 5 ms tick); the gateway
    # at its releases (each at its own time, as before) and its 100 ms status, not at
    # every 2 ms tick as well
    assert calls_where_needed["plant"] < 0.25 * calls_every_tick["plant"]
    # the brake unit at its 10 ms publications and timeout counts, the ticks frames act at
    # and those a set of axle speeds completes at
    assert calls_where_needed["brake_unit"] < 0.6 * calls_every_tick["brake_unit"]
    assert calls_where_needed["driver"] < 0.26 * calls_every_tick["driver"]
    assert calls_where_needed["gateway"] < 0.25 * calls_every_tick["gateway"]


def test_a_host_steps_every_tick_or_fewer() -> None:
    with pytest.raises(ValueError, match="every tick or fewer"):
        Slot("x", object(), (), every=0)
    with pytest.raises(ValueError, match="tick must be positive"):
        Scheduler([], 0.0)


def test_the_plans_grid_comes_from_the_hosts_periods(catalogue: Catalogue) -> None:
    scenario = replace(load_scenario("smoke"))
    sim = Lockstep(make_plan(scenario, "smoke", scenario.gateway, catalogue), catalogue)
    for slot in sim.hosts:
        assert slot.every * 0.001 == pytest.approx(slot.host.tick_period)
    assert sim.by_name["driver"].start_tick == round(sim.startup_s / 0.001)


def test_frames_a_host_does_not_take_are_counted_not_handed_over(catalogue: Catalogue) -> None:
    scenario = load_scenario("smoke")
    plan = make_plan(scenario, "smoke", scenario.gateway, catalogue)
    results = []
    for filtered in (True, False):
        sim = Lockstep(plan, catalogue)
        driver = sim.by_name["driver"]
        assert driver.ignores  # the driver takes no frame at all
        handed = []
        receive = driver.host.receive
        driver.host.receive = lambda *frame, h=handed, r=receive: h.append(frame) or r(*frame)
        if not filtered:
            for slot in sim.hosts:
                slot.ignores = frozenset()
        results.append((sim.run(), len(handed)))
    (short, handed_short), (full, handed_full) = results
    assert handed_short == 0 < handed_full
    assert short.frames == full.frames
    # every host's counters as if each frame had gone through its receiver
    assert short.stats == full.stats
    assert full.stats["driver"]["rx"]["ignored"] == handed_full


class Frames(Scheduler):
    """One integrating host and frames stamped between ticks: handed over at the first
    wake after their stamp; the clock wakes every tick, or (``sparse``) only at the ticks
    where the host must step even without a frame, as the real-time runner does."""

    def __init__(self, host: Integrator, stamps: list[float], ticks: int, sparse: bool) -> None:
        super().__init__([Slot("plant", host, ("bus",), integrates=True)], 0.001)
        self.stamps, self.ticks, self.sparse, self.wakes = list(stamps), ticks, sparse, 0

    def emit(self, slot: Slot, frames: list, stamp: float) -> None:
        pass

    def begin_tick(self, k: int, t: float) -> bool:
        self.wakes += 1
        while self.stamps and self.stamps[0] < t:
            self.deliver(self.slots[0], "bus", 1, b"", self.stamps.pop(0))
        return True

    def end_tick(self, k: int, t: float) -> int | None:
        k += 1
        while self.sparse and k < self.ticks and not self.slots[0].host.needs_step(k * 0.001):
            k += 1
        return k if k < self.ticks else None


def test_an_integrating_host_woken_only_where_needed_steps_as_if_woken_every_tick() -> None:
    stamps = [0.0012, 0.0021, 0.0023, 0.0068, 0.0071, 0.0093, 0.0131]
    runs = {}
    for sparse in (False, True):
        plant = Integrator()
        clock = Frames(plant, stamps, ticks=20, sparse=sparse)
        clock.run()
        runs[sparse] = (plant, clock.wakes)
    (every, wakes_every), (sparse, wakes_sparse) = runs[False], runs[True]
    # each frame acts from the tick after its stamp, on a host integrated to the tick
    # before: the same steps at the same times, though most came after the fact
    assert [round(t * 1000) for t in sparse.calls] == [round(t * 1000) for t in every.calls]
    assert sparse.received_at == every.received_at
    assert [round(t * 1000) for t in every.received_at] == [1, 2, 2, 6, 7, 9, 13]
    assert [round(t * 1000) for t in every.calls] == [0, 1, 2, 3, 5, 6, 7, 8, 9, 10, 13, 14, 15]
    assert wakes_sparse == 4 < wakes_every == 20  # ticks 0, 5, 10, 15
