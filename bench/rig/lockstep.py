"""The lock-step simulator: the rig plan rendered as hosts in one process on a virtual clock.

The same hosts as the real-time bench (the node hosts of plant, brake unit, estimator and
driver, the gateway host), the same DBC encode and supervised decode with E2E, the same
impairment model, the same run monitor, recorder files and analysis; only the clock and the
buses are simulated:

* time advances in 1 ms ticks (the finest node tick) on the one scheduler both clocks
  share (:mod:`bench.runtime.scheduler`): a host steps at its own period, in the plan's
  order; a host with timed events of its own (the gateway) is stepped at their exact
  deadlines, between ticks; the plant is stepped only where a step does more than
  integrate;
* a frame sent in a tick is time stamped with that tick and delivered to every other host
  of its segment (and to the recorder) before the next tick, as a bus with ~0.1 ms of
  latency would;
* the node that starts the scenario (the driver) starts ``startup_s`` after the others, as
  the supervisor waits for heartbeats.

Deterministic for a given seed: nothing depends on the wall clock, and every random draw
comes from a seeded generator. As fast as the CPU allows.
"""

from __future__ import annotations

import math
import os
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

from bench.codec import Catalogue
from bench.codec.secoc import write_key
from bench.errors import OutputError
from bench.manifest import base_manifest
from bench.recorder import RecorderHost, SegmentWriters
from bench.rig.hosts import build_host
from bench.rig.monitor import RunMonitor, Verdict
from bench.rig.plan import RigPlan
from bench.runtime.host import NodeHost
from bench.runtime.report import RunnerReport, write_json
from bench.runtime.scheduler import Scheduler, Slot

TICK = 0.001
#: frames of one simulated run: segment -> [(time, identifier, payload)]
Frames = dict[str, list[tuple[float, int, bytes]]]


@dataclass
class LockstepResult:
    frames: Frames
    simulated_s: float
    wall_s: float
    verdict: Verdict
    stats: dict[str, dict] = field(default_factory=dict)
    #: the frames as the run directory's logs read back (:func:`run_to_directory`)
    logged: Frames | None = None
    #: the logs being written (:func:`run_to_directory`)
    logs: LogWriting = field(default_factory=lambda: LogWriting())

    @property
    def stopped(self) -> bool:
        return self.verdict.reason == "train stopped"

    @property
    def reason(self) -> str:
        return self.verdict.reason

    @property
    def speed_factor(self) -> float:
        return self.simulated_s / self.wall_s if self.wall_s > 0 else float("inf")


class Lockstep:
    """Runs the plan's hosts against each other on simulated buses."""

    def __init__(
        self,
        plan: RigPlan,
        catalogue: Catalogue,
        *,
        startup_s: float = 1.0,
        secoc_key: bytes | None = None,
    ) -> None:
        if plan.secoc and secoc_key is None:
            raise ValueError("the plan authenticates BrakeCommand: give the run's secoc_key")
        self.plan = plan
        self.catalogue = catalogue
        self.startup_s = startup_s
        self.hosts: list[Slot] = []
        for node in plan.nodes:
            if node.name == "recorder":
                continue  # the frames are kept; the recorder's files are written after the run
            host = build_host(node, plan, catalogue, secoc_key)
            self.hosts.append(
                Slot(
                    node.name,
                    host,
                    host.segments,
                    round(host.tick_period / TICK),
                    start_tick=round(startup_s / TICK) if node.starts_scenario else 0,
                    integrates=isinstance(host, NodeHost) and host.integrates,
                    sparse=bool(getattr(host, "sparse", False)),
                )
            )
        self.by_name = {h.name: h for h in self.hosts}
        self.monitor = RunMonitor(catalogue, plan.scenario, plan.vehicle.axles)

    def run(self, progress: Callable[[float, float], None] | None = None) -> LockstepResult:
        """Simulate to the end; ``progress(t, v)`` is called once per simulated second."""
        clock = _VirtualClock(
            self.hosts,
            self.catalogue.segments,
            self.monitor,
            round(self.startup_s / TICK),
            progress,
        )
        start = time.perf_counter()
        last = clock.run()
        clock.count_ignored()
        wall = time.perf_counter() - start
        assert clock.verdict is not None  # the virtual clock ends only on a verdict
        return LockstepResult(
            frames=clock.frames,
            simulated_s=last * TICK,
            wall_s=wall,
            verdict=clock.verdict,
            stats={sim.name: sim.host.stats() for sim in self.hosts},
        )

    def reports(self, result: LockstepResult) -> dict[str, RunnerReport]:
        """What each host's process would report, from the same report type."""
        return {
            sim.name: RunnerReport(
                host=result.stats[sim.name],
                ticks=sim.steps,
                tick_period_s=sim.host.tick_period,
                wall_s=result.wall_s,
                stopped_by=result.reason,
                rx_frames=sim.received,
            )
            for sim in self.hosts
        }


class _VirtualClock(Scheduler):
    """The scheduler on simulated buses and a virtual clock: time jumps to each event; a
    frame sent in a tick is stamped with it and reaches every other host of its segment,
    and the run monitor, at the start of the next tick, as a bus with ~0.1 ms of latency
    would; the run ends on the monitor's verdict."""

    def __init__(
        self,
        slots: list[Slot],
        segments: Sequence[str],
        monitor: RunMonitor,
        scenario_tick: int,
        progress: Callable[[float, float], None] | None,
    ) -> None:
        super().__init__(slots, TICK)
        self.monitor = monitor
        self.scenario_tick = scenario_tick
        self.progress = progress
        self.verdict: Verdict | None = None
        self.frames: Frames = {s: [] for s in segments}
        self._attached = {s: [h for h in slots if s in h.segments] for s in segments}
        self._pending: list[tuple[str, float, int, bytes, Slot]] = []
        #: (segment, frame id) -> the hosts there that take it, and whether any ignores it
        self._routes: dict[tuple[str, int], tuple[tuple[Slot, ...], bool]] = {}
        #: frames some host ignores, per (segment, frame id, sender): counted at the end
        self._ignored: dict[tuple[str, int, Slot], int] = {}

    def emit(self, slot: Slot, frames: list, stamp: float) -> None:
        append = self._pending.append
        for segment, fid, data in frames:
            append((segment, stamp, fid, data, slot))

    def begin_tick(self, k: int, t: float) -> bool:
        if self._pending:
            pending, self._pending = self._pending, []
            frames, routes, monitor = self.frames, self._routes, self.monitor
            ignored = self._ignored
            watched = monitor.frame_ids
            deliver = self.deliver
            for segment, stamp, fid, data, sender in pending:
                frames[segment].append((stamp, fid, data))
                if fid in watched:
                    monitor.receive(fid, data, stamp)
                route = routes.get((segment, fid))
                if route is None:
                    route = self._route(segment, fid)
                takers, some_ignore = route
                for slot in takers:
                    if slot is not sender:
                        deliver(slot, segment, fid, data, stamp)
                if some_ignore:
                    key = (segment, fid, sender)
                    ignored[key] = ignored.get(key, 0) + 1
        if k == self.scenario_tick:
            self.monitor.start(t)
        return True

    def _route(self, segment: str, frame_id: int) -> tuple[tuple[Slot, ...], bool]:
        attached = self._attached[segment]
        takers = tuple(slot for slot in attached if frame_id not in slot.ignores)
        route = (takers, len(takers) < len(attached))
        self._routes[(segment, frame_id)] = route
        return route

    def count_ignored(self) -> None:
        """Hand every host the count of the frames it does not take (what :meth:`deliver`
        would have counted one by one): they change nothing but its counters, so they are
        counted per message and sender and handed over once, after the run."""
        for (segment, fid, sender), n in self._ignored.items():
            for slot in self._attached[segment]:
                if slot is not sender and fid in slot.ignores:
                    slot.received += n
                    slot.host.ignore(fid, n)
        self._ignored.clear()

    def end_tick(self, k: int, t: float) -> int | None:
        if self.progress is not None and (k + 1) % 1000 == 0:
            self.progress(t, self.monitor.progress.speed)
        self.verdict = self.monitor.verdict(t)
        return k + 1 if self.verdict is None else None


class _InMemory:
    """The recorder's writers' interface, kept in memory: each segment's frames in the
    order the recorder writes them."""

    def __init__(self, segments: Sequence[str]) -> None:
        self.resumed_at = dict.fromkeys(segments, -math.inf)
        self.frames: Frames = {s: [] for s in segments}

    def write(self, segment: str, frames: Sequence[tuple[float, int, bytes]]) -> None:
        self.frames[segment].extend(frames)

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


def recorded(frames: Frames) -> tuple[RecorderHost, Frames]:
    """Simulated frames through the recorder's own host: the host (its stats) and each
    segment's frames in the order it writes them."""
    memory = _InMemory(tuple(frames))
    recorder = RecorderHost(lambda: memory, tuple(frames), offset=0.0)
    for segment, items in frames.items():
        recorder.record(segment, items)
    recorder.close()
    return recorder, memory.frames


def write_logs(run_dir: Path, ordered: Frames, blf: bool = True) -> None:
    """The recorder's files (candump, and BLF unless ``blf`` is False) of frames it ordered."""
    writers = SegmentWriters(run_dir, tuple(ordered), blf=blf)
    try:
        for segment, items in ordered.items():
            writers.write(segment, items)
    finally:
        writers.close()


def as_read_back(ordered: Frames) -> Frames:
    """The frames as the candump logs read back: each stamp to the microsecond."""
    read: dict[float, float] = {}  # a stamp's read-back, once per stamp (a tick has many)
    out: Frames = {}
    for s, items in ordered.items():
        rows = out[s] = []
        for t, fid, data in items:
            back = read.get(t)
            if back is None:
                back = read[t] = float(f"{t:f}")
            rows.append((back, fid, data))
    return out


class LogWriting:
    """The run's logs, written here or by a child process (``pid``) while this one goes on
    with the report: :meth:`wait` returns once they are complete, and raises if the child
    failed."""

    def __init__(self, pid: int | None = None) -> None:
        self.pid = pid

    def wait(self) -> None:
        if self.pid is None:
            return
        pid, self.pid = self.pid, None
        _, status = os.waitpid(pid, 0)
        code = os.waitstatus_to_exitcode(status)
        if code != 0:
            raise OutputError(f"writing the run's logs failed (its process exited with {code})")


def _write_logs_aside(run_dir: Path, ordered: Frames, blf: bool) -> LogWriting:
    """:func:`write_logs` in a forked child: the logs are written while the parent goes on
    (on two cores that is the report's time, not added to it)."""
    sys.stdout.flush()
    sys.stderr.flush()
    pid = os.fork()
    if pid:
        return LogWriting(pid)
    code = 1
    try:
        write_logs(run_dir, ordered, blf)
        code = 0
    except BaseException:  # the parent reports it; the child only says what happened
        traceback.print_exc()
    finally:
        os._exit(code)


def run_to_directory(
    plan: RigPlan,
    catalogue: Catalogue,
    run_dir: Path,
    *,
    blf: bool = True,
    progress: Callable[[float, float], None] | None = None,
    logs_aside: bool = False,
) -> LockstepResult:
    """A lock-step run that leaves the same run directory as ``bench run``: manifest,
    candump and BLF logs of both segments, and a report per node (with the plan's
    ``secoc``: a key made for the run, ``secoc.key``, as ``bench run --secoc``). The
    result's ``logged`` holds the frames as the logs read back, for a report made at once.
    ``logs_aside``: the logs are written by a child process (where the system forks) while
    the caller goes on; ``result.logs.wait()`` before the directory is complete."""
    run_dir.mkdir(parents=True, exist_ok=True)
    started = datetime.now(UTC)
    manifest = base_manifest(
        plan,
        {
            "name": "lockstep",
            "reason": "simulated buses on a virtual clock",
            "segments": dict.fromkeys(catalogue.segments, "simulated"),
            "time_scale": None,
        },
        started,
    )
    write_json(run_dir / "manifest.json", manifest)
    key = write_key(run_dir / "secoc.key") if plan.secoc else None
    sim = Lockstep(plan, catalogue, secoc_key=key)
    result = sim.run(progress)
    recorder, ordered = recorded(result.frames)
    result.logged = as_read_back(ordered)
    if logs_aside and hasattr(os, "fork"):
        result.logs = _write_logs_aside(run_dir, ordered, blf)
    else:
        write_logs(run_dir, ordered, blf)
    reports = sim.reports(result)
    reports["recorder"] = RunnerReport(
        host=recorder.stats(),
        ticks=0,
        tick_period_s=recorder.tick_period,
        wall_s=result.wall_s,
        stopped_by=result.reason,
        rx_frames=sum(len(f) for f in result.frames.values()),
    )
    for name, report in reports.items():
        write_json(run_dir / "nodes" / f"{name}.json", report.as_dict())
    manifest.update(
        {
            "finished": datetime.now(UTC).isoformat(),
            "outcome": {
                "ok": result.verdict.ok,
                "reason": result.reason,
                "interrupted": False,
            },
            "lockstep": {
                "simulated_s": result.simulated_s,
                "wall_s": result.wall_s,
                "speed_factor": result.speed_factor,
            },
        }
    )
    write_json(run_dir / "manifest.json", manifest)
    return result
