"""The lock-step simulator: the whole rig in one process on a virtual clock.

The same hosts as the real-time bench (the node hosts of plant, brake unit, estimator and
driver, the gateway host), the same DBC encode and supervised decode with E2E, the same
impairment model, the same recorder files and analysis; only the clock and the buses are
simulated:

* time advances in 1 ms ticks (the finest node tick); a host steps at its own period;
* a frame sent in a tick is time stamped with that tick and delivered to every other host
  of its segment (and to the recorder) before the next tick, as a bus with ~0.1 ms of
  latency would;
* the gateway's frames leave at their exact release deadlines, between ticks;
* the driver starts ``startup_s`` after the others (the supervisor waits for heartbeats).

Deterministic for a given seed: nothing depends on the wall clock, and every random draw
comes from a seeded generator. As fast as the CPU allows.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from bench.codec import Catalogue, Receiver
from bench.codec.catalogue import SEGMENTS
from bench.driver import DriverNode
from bench.gateway.host import GatewayHost
from bench.runtime import NodeHost
from bench.scenario import GatewaySetup, Scenario
from bench.vehicle import load_vehicle

TICK = 0.001
SENSOR_WINDOW_S = 0.010


@dataclass
class SimHost:
    name: str
    host: object
    segments: tuple[str, ...]
    every: int  # ticks between steps
    start_tick: int = 0


@dataclass
class LockstepResult:
    frames: dict[str, list[tuple[float, int, bytes]]]  # segment -> (t, id, payload)
    simulated_s: float
    wall_s: float
    stopped: bool
    reason: str
    stats: dict[str, dict] = field(default_factory=dict)

    @property
    def speed_factor(self) -> float:
        return self.simulated_s / self.wall_s if self.wall_s > 0 else float("inf")


def build_hosts(
    scenario: Scenario,
    setup: GatewaySetup,
    catalogue: Catalogue,
    loop_delay_s: float,
    startup_s: float,
    secoc_key: bytes | None = None,
) -> list[SimHost]:
    """The rig's hosts, configured as ``bench run`` configures its processes (``secoc_key``:
    driver, brake unit and estimator authenticate BrakeCommand, as ``bench run --secoc``)."""
    from brake_unit_emulator.node import BrakeUnitNode
    from estimator_node.bank import EstimatorBank
    from estimator_node.node import EstimatorNode, assumptions_from_vehicle, make_estimator_factory
    from plant.node import PlantNode

    vehicle = load_vehicle(scenario.vehicle)
    delay = loop_delay_s + SENSOR_WINDOW_S
    est = scenario.estimator
    pressure_delay: float | None
    if est.pressure_delay == "bench":
        pressure_delay = delay
    elif est.pressure_delay == "auto":
        pressure_delay = None
    else:
        pressure_delay = float(est.pressure_delay)
    assumptions = assumptions_from_vehicle(vehicle, est.wheel_radius_m)
    bank = EstimatorBank(
        make_estimator_factory(est.method, assumptions),
        assumptions,
        pressure_delay_s=pressure_delay,
    )
    plant = PlantNode.from_scenario(scenario, vehicle)
    unit = BrakeUnitNode.from_vehicle(vehicle, wsp=scenario.wsp, loop_delay_s=delay)
    estimator = EstimatorNode(bank, est.method)
    driver = DriverNode(scenario, vehicle.mass(scenario.train.load))
    hosts = [
        ("gateway", GatewayHost(catalogue, setup, scenario.seed), SEGMENTS),
        ("plant", NodeHost(plant, catalogue), ("plant",)),
        ("brake_unit", NodeHost(unit, catalogue, secoc_key=secoc_key), ("vehicle",)),
        ("estimator", NodeHost(estimator, catalogue, secoc_key=secoc_key), ("vehicle",)),
        ("driver", NodeHost(driver, catalogue, secoc_key=secoc_key), ("vehicle",)),
    ]
    return [
        SimHost(
            name,
            host,
            segments,
            round(host.tick_period / TICK),
            start_tick=round(startup_s / TICK) if name == "driver" else 0,
        )
        for name, host, segments in hosts
    ]


class Lockstep:
    """Runs the hosts against each other on simulated buses."""

    def __init__(
        self,
        scenario: Scenario,
        setup: GatewaySetup,
        catalogue: Catalogue,
        loop_delay_s: float,
        *,
        startup_s: float = 1.0,
        stop_below_kmh: float = 0.0,
        secoc_key: bytes | None = None,
    ) -> None:
        self.scenario = scenario
        self.catalogue = catalogue
        self.hosts = build_hosts(scenario, setup, catalogue, loop_delay_s, startup_s, secoc_key)
        self.startup_s = startup_s
        self.stop_below = stop_below_kmh / 3.6
        self._gateway = self.hosts[0].host
        self._plant = self.hosts[1].host.node

    def run(self, progress: Callable[[float, float], None] | None = None) -> LockstepResult:
        """Simulate to the end; ``progress(t, v)`` is called once per simulated second."""
        hosts = self.hosts
        gateway = self._gateway
        plant = self._plant
        train = plant.train
        frames: dict[str, list[tuple[float, int, bytes]]] = {s: [] for s in SEGMENTS}
        attached = {s: [h for h in hosts if s in h.segments] for s in SEGMENTS}
        pending: list[tuple[str, float, int, bytes, SimHost | None]] = []
        limit = self.startup_s + self.scenario.lead_in_s + self.scenario.max_duration_s
        stopped_at: float | None = None
        reason = "time limit"
        start = time.perf_counter()
        k = 0
        t = 0.0
        while t <= limit:
            t = k * TICK
            # deliver what was sent since the last tick, and the gateway's releases due
            while gateway.next_wakeup() <= t:
                release = gateway.next_wakeup()
                for segment, fid, data in gateway.step(release):
                    pending.append((segment, release, fid, data, hosts[0]))
            if pending:
                for segment, ts, fid, data, sender in pending:
                    frames[segment].append((ts, fid, data))
                    for sim in attached[segment]:
                        if sim is not sender:
                            sim.host.receive(segment, fid, data, ts)
                pending = []
            for sim in hosts:
                if k >= sim.start_tick and (k - sim.start_tick) % sim.every == 0:
                    for segment, fid, data in sim.host.step(t):
                        pending.append((segment, t, fid, data, sim))
            k += 1
            if progress is not None and k % 1000 == 0:
                progress(t, train.v)
            if train.applied and (train.stopped or train.v < self.stop_below):
                stopped_at = t if stopped_at is None else stopped_at
                if t - stopped_at >= (1.0 if train.stopped else 0.0):
                    reason = "train stopped" if train.stopped else "below stop speed"
                    break

        wall = time.perf_counter() - start
        return LockstepResult(
            frames=frames,
            simulated_s=t,
            wall_s=wall,
            stopped=stopped_at is not None,
            reason=reason,
            stats={sim.name: sim.host.stats() for sim in hosts},
        )


def write_frames(
    run_dir: Path, frames: dict[str, list[tuple[float, int, bytes]]], blf: bool = True
) -> None:
    """The recorder's files from simulated frames: the same candump and BLF logs."""
    from bench.recorder import SegmentWriters

    writers = SegmentWriters(run_dir, blf=blf)
    try:
        for segment, items in frames.items():
            for ts, fid, data in items:
                writers.write(segment, ts, fid, data)
    finally:
        writers.close()


def decode_check(catalogue: Catalogue, frames: list[tuple[float, int, bytes]]) -> Receiver:
    """Supervise recorded frames (every frame lands in one bucket): a self-check."""
    receiver = Receiver(catalogue)
    for ts, fid, data in frames:
        receiver.decode(fid, data, ts)
    return receiver


def run_to_directory(
    scenario: Scenario,
    scenario_ref: str,
    setup: GatewaySetup,
    catalogue: Catalogue,
    run_dir: Path,
    loop_delay_s: float,
    *,
    blf: bool = True,
    progress: Callable[[float, float], None] | None = None,
    secoc: bool = False,
) -> LockstepResult:
    """A lock-step run that leaves the same run directory as ``bench run``: manifest,
    candump and BLF logs of both segments, and a report per node (``secoc``: with a key
    made for the run, ``secoc.key``, as ``bench run --secoc``)."""
    from datetime import UTC, datetime

    from bench.manifest import base_manifest
    from bench.runtime.process import write_json

    run_dir.mkdir(parents=True, exist_ok=True)
    started = datetime.now(UTC)
    manifest = base_manifest(
        scenario,
        scenario_ref,
        setup,
        loop_delay_s,
        {
            "name": "lockstep",
            "reason": "simulated buses on a virtual clock",
            "segments": {s: "simulated" for s in SEGMENTS},
            "time_scale": None,
        },
        started,
    )
    write_json(run_dir / "manifest.json", manifest)
    from bench.codec.secoc import write_key

    key = write_key(run_dir / "secoc.key") if secoc else None
    manifest["secoc"] = secoc
    sim = Lockstep(scenario, setup, catalogue, loop_delay_s, secoc_key=key)
    result = sim.run(progress)
    write_frames(run_dir, result.frames, blf=blf)
    nodes = run_dir / "nodes"
    nodes.mkdir(exist_ok=True)
    for host in sim.hosts:
        ticks = max(0, round((result.simulated_s - host.start_tick * TICK) / (host.every * TICK)))
        write_json(
            nodes / f"{host.name}.json",
            {
                "host": result.stats[host.name],
                "ticks": ticks,
                "overruns": 0,
                "lateness": None,
                "stopped_by": result.reason,
                "buses_closed": True,
            },
        )
    write_json(
        nodes / "recorder.json",
        {
            "host": {"node": "Recorder", "frames": {s: len(f) for s, f in result.frames.items()}},
            "ticks": 0,
            "overruns": 0,
            "lateness": None,
            "stopped_by": result.reason,
        },
    )
    manifest.update(
        {
            "finished": datetime.now(UTC).isoformat(),
            "outcome": {"ok": result.stopped, "reason": result.reason, "interrupted": False},
            "lockstep": {
                "simulated_s": result.simulated_s,
                "wall_s": result.wall_s,
                "speed_factor": result.speed_factor,
            },
        }
    )
    write_json(run_dir / "manifest.json", manifest)
    return result
