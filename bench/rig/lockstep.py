"""The lock-step simulator: the rig plan rendered as hosts in one process on a virtual clock.

The same hosts as the real-time bench (the node hosts of plant, brake unit, estimator and
driver, the gateway host), the same DBC encode and supervised decode with E2E, the same
impairment model, the same run monitor, recorder files and analysis; only the clock and the
buses are simulated:

* time advances in 1 ms ticks (the finest node tick); a host steps at its own period, in the
  plan's order;
* a frame sent in a tick is time stamped with that tick and delivered to every other host
  of its segment (and to the recorder) before the next tick, as a bus with ~0.1 ms of
  latency would;
* a host with timed events of its own (the gateway) is stepped at their exact deadlines,
  between ticks;
* a host whose node integrates over the time since its last step (the plant) is stepped
  only at the ticks where a step does more than integrate (a frame reaches it, a
  transmission or a check is due) and, before a frame reaches it, up to the tick before:
  the same frames as a step every tick, bit for bit (the pinned digests hold it), for a
  fraction of the calls;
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
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

from bench.codec import Catalogue
from bench.codec.catalogue import SEGMENTS
from bench.codec.secoc import write_key
from bench.errors import OutputError
from bench.manifest import base_manifest
from bench.recorder import RecorderHost, SegmentWriters
from bench.rig.hosts import build_host
from bench.rig.monitor import RunMonitor, Verdict
from bench.rig.plan import RigPlan
from bench.runtime.host import NodeHost
from bench.runtime.report import RunnerReport, write_json

TICK = 0.001
#: frames of one simulated run: segment -> [(time, identifier, payload)]
Frames = dict[str, list[tuple[float, int, bytes]]]


@dataclass
class SimHost:
    name: str
    host: object
    segments: tuple[str, ...]
    every: int  # ticks between steps
    start_tick: int = 0
    steps: int = 0
    received: int = 0
    integrates: bool = False
    last_tick: int = -1  # the last tick it was stepped at

    def on_grid(self, k: int) -> bool:
        return k >= self.start_tick and (k - self.start_tick) % self.every == 0

    def grid_before(self, k: int) -> int:
        """The last tick of its own grid before ``k`` (below ``start_tick``: none)."""
        return self.start_tick + ((k - 1 - self.start_tick) // self.every) * self.every

    def ticks_to(self, k: int) -> int:
        """How many ticks of its grid there were up to ``k``, inclusive."""
        return 0 if k < self.start_tick else (k - self.start_tick) // self.every + 1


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
        self.hosts: list[SimHost] = []
        for node in plan.nodes:
            if node.name == "recorder":
                continue  # the frames are kept; the recorder's files are written after the run
            host = build_host(node, plan, catalogue, secoc_key)
            self.hosts.append(
                SimHost(
                    node.name,
                    host,
                    host.segments if isinstance(host, NodeHost) else SEGMENTS,
                    round(host.tick_period / TICK),
                    start_tick=round(startup_s / TICK) if node.starts_scenario else 0,
                    integrates=isinstance(host, NodeHost) and host.integrates,
                )
            )
        self.by_name = {h.name: h for h in self.hosts}
        self.monitor = RunMonitor(catalogue, plan.scenario, plan.vehicle.axles)

    def run(self, progress: Callable[[float, float], None] | None = None) -> LockstepResult:
        """Simulate to the end; ``progress(t, v)`` is called once per simulated second."""
        hosts = self.hosts
        timed = [h for h in hosts if callable(getattr(h.host, "next_wakeup", None))]
        monitor = self.monitor
        watched = monitor.frame_ids
        frames: Frames = {s: [] for s in SEGMENTS}
        attached = {s: [h for h in hosts if s in h.segments] for s in SEGMENTS}
        pending: list[tuple[str, float, int, bytes, SimHost | None]] = []
        scenario_tick = round(self.startup_s / TICK)
        verdict: Verdict | None = None
        start = time.perf_counter()
        k = 0
        t = 0.0
        while verdict is None:
            t = k * TICK
            # deliver what was sent since the last tick, and the timed releases due
            for sim in timed:
                wake = sim.host.next_wakeup
                while wake() <= t:
                    release = wake()
                    for segment, fid, data in sim.host.step(release):
                        pending.append((segment, release, fid, data, sim))
            if pending:
                for segment, ts, fid, data, sender in pending:
                    frames[segment].append((ts, fid, data))
                    if fid in watched:
                        monitor.receive(fid, data, ts)
                    for sim in attached[segment]:
                        if sim is not sender:
                            if sim.integrates:
                                self._catch_up(sim, k)
                            sim.host.receive(segment, fid, data, ts)
                            sim.received += 1
                pending = []
            if k == scenario_tick:
                monitor.start(t)
            for sim in hosts:
                if not sim.on_grid(k):
                    continue
                if sim.integrates and not sim.host.needs_step(t):
                    continue
                sim.steps += 1  # (an integrating host's count is set after the run)
                sim.last_tick = k
                for segment, fid, data in sim.host.step(t):
                    pending.append((segment, t, fid, data, sim))
            k += 1
            if progress is not None and k % 1000 == 0:
                progress(t, monitor.progress.speed)
            verdict = monitor.verdict(t)
        wall = time.perf_counter() - start
        for sim in hosts:
            if sim.integrates:
                sim.steps = sim.ticks_to(k - 1)  # what a process stepping each tick counts
        return LockstepResult(
            frames=frames,
            simulated_s=t,
            wall_s=wall,
            verdict=verdict,
            stats={sim.name: sim.host.stats() for sim in hosts},
        )

    @staticmethod
    def _catch_up(sim: SimHost, k: int) -> None:
        """Integrate an integrating host up to its last tick before ``k`` (where it would
        have been stepped), so that a frame delivered now acts from the next step on only.
        Nothing is due there (else it was stepped then), so nothing is sent."""
        before = sim.grid_before(k)
        if before > sim.last_tick and before >= sim.start_tick:
            sim.last_tick = before
            if sim.host.step(before * TICK):
                raise AssertionError(f"{sim.name} sent frames on a tick it had nothing due")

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


class _InMemory:
    """The recorder's writers' interface, kept in memory: each segment's frames in the
    order the recorder writes them."""

    def __init__(self) -> None:
        self.resumed_at = dict.fromkeys(SEGMENTS, -math.inf)
        self.frames: Frames = {s: [] for s in SEGMENTS}

    def write(self, segment: str, stamp: float, frame_id: int, data: bytes) -> None:
        self.frames[segment].append((stamp, frame_id, data))

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


def recorded(frames: Frames) -> tuple[RecorderHost, Frames]:
    """Simulated frames through the recorder's own host: the host (its stats) and each
    segment's frames in the order it writes them."""
    memory = _InMemory()
    recorder = RecorderHost(lambda: memory, offset=0.0)
    for segment, items in frames.items():
        for ts, fid, data in items:
            recorder.receive(segment, fid, data, ts)
    recorder.close()
    return recorder, memory.frames


def write_logs(run_dir: Path, ordered: Frames, blf: bool = True) -> None:
    """The recorder's files (candump, and BLF unless ``blf`` is False) of frames it ordered."""
    writers = SegmentWriters(run_dir, blf=blf)
    try:
        for segment, items in ordered.items():
            for stamp, fid, data in items:
                writers.write(segment, stamp, fid, data)
    finally:
        writers.close()


def as_read_back(ordered: Frames) -> Frames:
    """The frames as the candump logs read back: each stamp to the microsecond."""
    return {
        s: [(float(f"{t:f}"), fid, data) for t, fid, data in items] for s, items in ordered.items()
    }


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
    """:func:`write_logs` in a forked child: both logs are written while the parent goes on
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
            "segments": dict.fromkeys(SEGMENTS, "simulated"),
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
