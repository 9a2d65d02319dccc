"""Wheel-slide protection table: classic against adaptive on the delayed closed loop.

Plant and brake-unit cores in one process (bench/closedloop/rig.py), each condition's
brake command as its scenario gives it, the bench's nominal noise (axle speed 0.05 rad/s,
pressure 3 kPa), at 100 ms each way (nominal) and 200 ms each way, the WSP compensating the
loop delay (2 x latency + 10 ms) as the bench sets it. Per run: adhesion utilisation (car
and per axle, against the peak of the condition's force-creep curve), stopping distance and
the ideal adhesion-limited stop, longest wheel lock, deepest slip velocity, air consumed,
vents per axle. Prints JSON.

    python benchmarks/wsp.py [--conditions C1,C2,C3,C4,C5] [--latencies 0.1,0.2] [--seed 21]
                             [--quick]

``--quick``: C2 at 100 ms alone (both WSPs, one worker each).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.closedloop import wsp as wsp_metrics
from bench.closedloop.rig import ClosedLoop
from bench.scenario import load_scenario
from brake_unit_emulator.bcu import Mode

SPEED_NOISE = 0.05  # rad/s
PRESSURE_NOISE = 3.0  # kPa


def closed_loop(condition: str, wsp: str, latency: float, seed: int, noise: float) -> ClosedLoop:
    """The condition's closed loop with its own brake command, at ``noise`` x nominal."""
    step = load_scenario(condition).brake[0]
    return ClosedLoop(
        condition,
        latency=latency,
        loop_latency=latency,
        speed_noise=SPEED_NOISE * noise,
        pressure_noise=PRESSURE_NOISE * noise,
        wsp_delay_compensation=True,
        wsp=wsp,
        seed=seed,
        mode=Mode[step.mode.upper()],
        demand=step.demand,
    )


def evaluate(job: tuple[str, str, float, int, float]) -> dict:
    condition, wsp, latency, seed, noise = job
    start = time.perf_counter()
    loop = closed_loop(condition, wsp, latency, seed, noise)
    trace = loop.run()
    eta = wsp_metrics.utilisation(loop, trace)
    return {
        "condition": condition,
        "wsp": wsp,
        "latency_s": latency,
        "noise": noise,
        "seed": seed,
        "utilisation": round(eta.car, 4),
        "utilisation_axles": [round(a, 4) for a in eta.axles],
        "stop_m": round(trace.x[-1] - trace.x_apply, 1),
        "ideal_m": round(loop.ideal_stopping_distance(), 1),
        "longest_lock_s": round(wsp_metrics.longest_lock(trace), 2),
        "deepest_slip_m_s": round(wsp_metrics.deepest_slip(loop, trace), 2),
        "air_nl": round(loop.air_consumed_nl, 1),
        "vents": wsp_metrics.vents(trace),
        "safety_trips": loop.unit.wsp.safety_trips if loop.unit.wsp else 0,
        "cpu_s": round(time.perf_counter() - start, 1),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--conditions", help="(default C1,C2,C3,C4,C5)")
    parser.add_argument("--latencies", help="seconds each way (default 0.1,0.2)")
    parser.add_argument("--wsp", default="classic,adaptive")
    parser.add_argument("--seed", type=int, default=21, help="not one the WSP was tuned on")
    parser.add_argument("--noise", type=float, default=1.0, help="x the nominal noise")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--quick", action="store_true", help="C2 at 100 ms alone")
    args = parser.parse_args(argv)
    conditions = args.conditions or ("C2" if args.quick else "C1,C2,C3,C4,C5")
    latencies = args.latencies or ("0.1" if args.quick else "0.1,0.2")
    jobs = [
        (condition, wsp, float(latency), args.seed, args.noise)
        for condition in conditions.split(",")
        for latency in latencies.split(",")
        for wsp in args.wsp.split(",")
    ]
    with ProcessPoolExecutor(args.jobs) as pool:
        rows = list(pool.map(evaluate, jobs))
    print(json.dumps({"runs": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
