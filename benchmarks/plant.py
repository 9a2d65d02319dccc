"""Plant benchmark: prints JSON.

* physics step cost: one 1 ms step of the car with four wheelsets (``Train.step`` alone), and
  the node's cost per simulated millisecond (``PlantNode.step``: the compiled kernel's physics,
  the sensors and the ground-truth sums, and the frames of each 10 ms window) called every
  1 ms as the real-time host does and every 10 ms; the real-time factor each allows;
* lateness p50 / p99 / max of the plant process at 1 kHz while the other node processes run
  (synthetic brake unit at 1 kHz, estimator and driver at 200 Hz) on the same machine.

    python benchmarks/plant.py [--duration 10] [--steps 20000] [--quick]

``--quick``: 2000 simulated ms per step-cost figure and 2 s of lateness.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from bench.codec import Catalogue, Receiver  # noqa: E402
from bench.runtime import Inputs  # noqa: E402
from bench.scenario import load_scenario  # noqa: E402
from bench.transport import select_transport  # noqa: E402
from bench.vehicle import load_vehicle  # noqa: E402
from plant.node import PlantNode, build_train  # noqa: E402

PRESSURE_KPA = 300.0


def node_cost(scenario: str, catalogue: Catalogue, ms: int, every_ms: int) -> float:
    """Wall seconds per simulated millisecond of ``PlantNode.step`` called every
    ``every_ms`` ms, with no frames (the pressures held at ``PRESSURE_KPA``)."""
    node = PlantNode.from_scenario(load_scenario(scenario), load_vehicle())
    node.bind(catalogue)
    node.pressures[:] = PRESSURE_KPA
    receiver = Receiver(catalogue, node.subscribe)
    node.step(0.0, Inputs([], receiver, 0.0))
    calls = max(1, ms // every_ms)
    start = time.perf_counter()
    for k in range(1, calls + 1):
        now = k * every_ms * 1e-3
        node.step(now, Inputs([], receiver, now))
    return (time.perf_counter() - start) / (calls * every_ms)


def step_cost(scenario: str, catalogue: Catalogue, steps: int = 20000) -> dict[str, float]:
    vehicle = load_vehicle()
    train = build_train(load_scenario(scenario), vehicle)
    pressures = np.full(train.n, PRESSURE_KPA)
    train.step(pressures)  # the compiled step loaded before the clock starts
    start = time.perf_counter()
    for _ in range(steps):
        train.step(pressures)
    physics = (time.perf_counter() - start) / steps
    node_cost(scenario, catalogue, 20, 1)  # the node's kernel, likewise
    every_1ms = node_cost(scenario, catalogue, steps, 1)
    every_10ms = node_cost(scenario, catalogue, steps, 10)
    return {
        "simulated_ms": steps,
        "physics_us_per_step": physics * 1e6,
        "node_us_per_step": every_1ms * 1e6,
        "node_us_per_step_called_every_10ms": every_10ms * 1e6,
        "realtime_factor_physics": 1e-3 / physics,
        "realtime_factor_node": 1e-3 / every_1ms,
        "realtime_factor_node_called_every_10ms": 1e-3 / every_10ms,
    }


def wait_for_plant(catalogue: Catalogue, port: int, timeout: float = 60.0) -> None:
    """Until the plant process sends its first PlantStatus (it is up and stepping)."""
    bus = select_transport("udp_multicast", Catalogue.load().segments, udp_port=port).open("plant")
    status = catalogue["PlantStatus"].frame_id
    deadline = time.monotonic() + timeout
    try:
        while time.monotonic() < deadline:
            msg = bus.recv(0.1)
            if msg is not None and msg.arbitration_id == status:
                return
    finally:
        bus.shutdown()
    raise SystemExit(f"the plant process sent no PlantStatus within {timeout:g} s")


def lateness(duration: float, catalogue: Catalogue) -> dict[str, object]:
    port = random.randrange(20000, 60000, 2)
    bus = ["--transport", "udp_multicast", "--udp-port", str(port), "--log-level", "WARNING"]
    tmp = Path(tempfile.mkdtemp(prefix="bench-plant-"))
    synthetic = str(ROOT / "benchmarks" / "synthetic_node.py")
    cmds = {
        "Plant": [sys.executable, "-m", "plant", "--scenario", "C2"],
        "BrakeUnit": [sys.executable, synthetic, "BrakeUnit", "--tick", "0.001"],
        "Estimator": [sys.executable, synthetic, "Estimator", "--tick", "0.005"],
        "Driver": [sys.executable, synthetic, "Driver", "--tick", "0.005"],
    }
    procs = {
        name: subprocess.Popen(
            [*cmd, *bus, "--report", str(tmp / f"{name}.json")],
            cwd=ROOT,
            start_new_session=True,
        )
        for name, cmd in cmds.items()
    }
    try:
        wait_for_plant(catalogue, port)
        time.sleep(duration)
    finally:
        for proc in procs.values():
            os.kill(proc.pid, signal.SIGTERM)
        for proc in procs.values():
            proc.wait(timeout=30)
    report = json.loads((tmp / "Plant.json").read_text())
    return {
        "plant_lateness": report["lateness"],
        "plant_overruns": report["overruns"],
        "plant_ticks": report.get("ticks"),
        # ticks missed whole, start-up included (code compiled or loaded on the first step)
        "plant_skipped_ticks": report.get("skipped_ticks"),
        "other_nodes": list(cmds)[1:],
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=None, help="s of lateness (10)")
    parser.add_argument("--steps", type=int, default=None, help="ms per step cost (20000)")
    parser.add_argument("--quick", action="store_true", help="2000 ms of step cost, 2 s")
    args = parser.parse_args()
    duration = args.duration if args.duration is not None else (2.0 if args.quick else 10.0)
    steps = args.steps if args.steps is not None else (2000 if args.quick else 20000)
    catalogue = Catalogue.load()
    result = {
        "quick": args.quick,
        "step_cost_C2": step_cost("C2", catalogue, steps),
        "step_cost_C1": step_cost("C1", catalogue, steps),
        **lateness(duration, catalogue),
        "targets": {"physics_us_per_step": 50, "realtime_factor": 20, "lateness_p99_ms": 0.5},
    }
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
