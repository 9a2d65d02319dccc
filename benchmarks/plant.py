"""Plant benchmark: prints JSON.

* physics step cost: one 1 ms step of the car with four wheelsets (integrator alone, and with
  the sensors and ground-truth sums of the node), and the real-time factor it allows;
* lateness p50 / p99 / max of the plant process at 1 kHz while the other node processes run
  (synthetic brake unit at 1 kHz, estimator and driver at 200 Hz) on the same machine.

    python benchmarks/plant.py [--duration 10]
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

from bench.scenario import load_scenario  # noqa: E402
from bench.vehicle import load_vehicle  # noqa: E402
from plant.node import PlantNode, build_train  # noqa: E402


def step_cost(scenario: str, steps: int = 20000) -> dict[str, float]:
    vehicle = load_vehicle()
    train = build_train(load_scenario(scenario), vehicle)
    pressures = [300.0] * 4
    start = time.perf_counter()
    for _ in range(steps):
        train.step(pressures)
    physics = (time.perf_counter() - start) / steps
    node = PlantNode.from_scenario(load_scenario(scenario), vehicle)
    node.pressures = pressures
    start = time.perf_counter()
    for _ in range(steps):
        if node._advance():
            node._publish()
    with_sensors = (time.perf_counter() - start) / steps
    return {
        "physics_us_per_step": physics * 1e6,
        "node_us_per_step": with_sensors * 1e6,
        "realtime_factor_physics": 1e-3 / physics,
        "realtime_factor_node": 1e-3 / with_sensors,
    }


def lateness(duration: float) -> dict[str, object]:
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
    time.sleep(duration + 1.0)
    for proc in procs.values():
        os.kill(proc.pid, signal.SIGTERM)
    for proc in procs.values():
        proc.wait(timeout=30)
    report = json.loads((tmp / "Plant.json").read_text())
    return {
        "plant_lateness": report["lateness"],
        "plant_overruns": report["overruns"],
        "other_nodes": list(cmds)[1:],
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--duration", type=float, default=10.0)
    args = parser.parse_args()
    result = {
        "step_cost_C2": step_cost("C2"),
        "step_cost_C1": step_cost("C1"),
        **lateness(args.duration),
        "targets": {"physics_us_per_step": 50, "realtime_factor": 20, "lateness_p99_ms": 0.5},
    }
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
