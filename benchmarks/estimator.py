"""Estimator benchmark: prints JSON.

* update cost per axle per sample of the paper's method, the Kalman baseline and the
  fixed-lag method (the goal: at most 10 us each);
* the same through the bank (alignment lookup, brake-force law, mu);
* replay throughput: frames per second through ``estimator-node replay``'s code path
  (log reading with python-can, supervised decoding, the bank) on a candump log.

    python benchmarks/estimator.py [--quick]

``--quick``: a tenth of the samples, and the replay of a 10 s closed-loop run (not 30 s).
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.closedloop.frames import vehicle_frames, write_log  # noqa: E402
from bench.closedloop.rig import ClosedLoop  # noqa: E402
from bench.codec import Catalogue  # noqa: E402
from bench.vehicle import load_vehicle  # noqa: E402
from estimator_node.bank import EstimatorBank  # noqa: E402
from estimator_node.node import (  # noqa: E402
    METHODS,
    assumptions_from_vehicle,
    make_estimator_factory,
)
from estimator_node.replay import replay_log  # noqa: E402

#: samples fed to a throwaway estimator or bank first, so that code compiled or loaded on
#: first use is not timed
WARM_UP = 100
#: the axle speeds' period, from the DBC
SAMPLE_S = Catalogue.load().period("AxleSpeed")


def update_cost(method: str, n: int = 50_000) -> float:
    assumptions = assumptions_from_vehicle(load_vehicle(), sample_s=SAMPLE_S)
    factory = make_estimator_factory(method, assumptions)
    rng = random.Random(1)
    samples = [(SAMPLE_S * k, 150.0 - 0.02 * k + rng.gauss(0, 0.05), 12000.0) for k in range(n)]
    warm = factory()
    for t, omega, fb in samples[:WARM_UP]:
        warm.update(t, omega, fb)
    est = factory()
    start = time.perf_counter()
    for t, omega, fb in samples:
        est.update(t, omega, fb)
    return (time.perf_counter() - start) / n * 1e6


def _bank(method: str) -> EstimatorBank:
    assumptions = assumptions_from_vehicle(load_vehicle(), sample_s=SAMPLE_S)
    bank = EstimatorBank(make_estimator_factory(method, assumptions), assumptions, 0.21)
    for k in range(30):
        bank.pressure(0, SAMPLE_S * k, 300.0)
    return bank


def _feed(bank: EstimatorBank, n: int) -> None:
    for k in range(30, 30 + n):
        t = SAMPLE_S * k
        bank.pressure(0, t, 300.0)
        bank.speed(0, t, 150.0 - 0.02 * k)


def bank_cost(method: str, n: int = 20_000) -> float:
    _feed(_bank(method), WARM_UP)
    bank = _bank(method)
    start = time.perf_counter()
    _feed(bank, n)
    return (time.perf_counter() - start) / n * 1e6


def replay_throughput(limit: float = 30.0) -> dict[str, float]:
    catalogue = Catalogue.load()
    loop = ClosedLoop("C1", latency=0.1, speed_noise=0.05, pressure_noise=3.0)
    trace = loop.run(limit=limit)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "vehicle.log"
        frames = write_log(path, vehicle_frames(catalogue, loop, trace))
        assumptions = assumptions_from_vehicle(loop.vehicle, sample_s=loop.sample_s)
        bank = EstimatorBank(make_estimator_factory("paper", assumptions), assumptions, 0.21)
        start = time.perf_counter()
        rows, receiver = replay_log(path, catalogue, bank)
        wall = time.perf_counter() - start
    return {
        "frames": frames,
        "estimates": len(rows),
        "wall_s": wall,
        "frames_per_s": frames / wall,
        "accepted": receiver.accepted,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer samples, a shorter log")
    args = parser.parse_args()
    scale = 10 if args.quick else 1
    result = {
        "quick": args.quick,
        "update_us_per_sample": {m: update_cost(m, 50_000 // scale) for m in METHODS},
        "bank_us_per_sample": {m: bank_cost(m, 20_000 // scale) for m in METHODS},
        "replay": replay_throughput(10.0 if args.quick else 30.0),
        "targets": {"update_us": 10},
    }
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
