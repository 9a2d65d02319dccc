"""Estimator accuracy table (design.md section 5), plant and brake-unit cores in one process.

For each seed condition, with the bench's nominal impairment (100 ms each way, axle speed
noise 0.05 rad/s, pressure noise 3 kPa) and the WSP's delay compensation as the bench sets
it: median / p95 / max percentage error and RMSE of mu, lag removed, for the paper's method,
the Kalman baseline and the fixed-lag method (aligned by its published lag first); and for
C1 the effect of the input alignment. Prints JSON.

    python benchmarks/accuracy.py [--conditions C1,C2,C3,C4,C5] [--seed 1] [--quick]

``--quick``: C2 alone (the shortest stop; the alignment rows are C1's).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.closedloop.accuracy import estimate, run_condition, score

DELAY = 0.21  # 2 x 100 ms gateway + 10 ms sensor window


def evaluate(args: tuple[str, int]) -> dict:
    name, seed = args
    start = time.perf_counter()
    loop, trace = run_condition(name, seed=seed, compensate=True)
    out = {"condition": name, "seed": seed, "stop_m": trace.x[-1] - trace.x_apply}
    for method in ("paper", "kalman", "fixed-lag"):
        acc = score(loop, trace, estimate(loop, trace, method, pressure_delay=DELAY))
        out[method] = {
            "lag_s": acc.lag_s,
            "raw": acc.raw.__dict__,
            "lag_removed": acc.shifted.__dict__,
        }
    if name == "C1":
        out["alignment_paper"] = {}
        for label, delay in (
            ("none", 0.0),
            ("sensor window only", 0.01),
            ("configured 0.21 s", DELAY),
            ("automatic", None),
        ):
            acc = score(loop, trace, estimate(loop, trace, "paper", pressure_delay=delay))
            out["alignment_paper"][label] = acc.shifted.__dict__
    out["wall_s"] = time.perf_counter() - start
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--conditions", help="(default C1,C2,C3,C4,C5)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--quick", action="store_true", help="C2 alone")
    args = parser.parse_args()
    names = (args.conditions or ("C2" if args.quick else "C1,C2,C3,C4,C5")).split(",")
    with ProcessPoolExecutor(2) as pool:
        results = list(pool.map(evaluate, [(n, args.seed) for n in names]))
    print(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
