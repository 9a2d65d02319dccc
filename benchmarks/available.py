"""Available-adhesion estimate, closed loop: per condition, seed and WSP, the percentage error
of the valid estimates against the plant's available adhesion (median / p95 / max over the
braking window, lag removed), the coverage, the slides seen per axle, the train-speed
reference's error and the cost of one axle's update. Prints JSON (NaN as null).

    python benchmarks/available.py [--conditions C1,C2,C3,C4,C5,adhesion_drop]
        [--seeds 1] [--wsp adaptive,classic] [--source paper|truth] [--law polach|flat|low|...]
        [--quick]

``--quick``: C2 alone (with both WSPs, one worker each).

Seeds 31-34 are the training seeds (the settings of estimator_node.available were chosen on
them); judge the method on others.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.closedloop.available import evaluate_trace, play


def run(job: tuple[str, int, str, str, str]) -> dict:
    name, seed, wsp, source, law = job
    start = time.perf_counter()
    loop, trace = play(name, seed, wsp)
    score = evaluate_trace(loop, trace, source, law=law)
    out = {"condition": name, "seed": seed, "wsp": wsp, "source": source, "law": law}
    out.update(score.as_dict())
    out["wall_s"] = time.perf_counter() - start
    return out


def _null_nan(value: object) -> object:
    if isinstance(value, float) and math.isnan(value):
        return None
    if isinstance(value, dict):
        return {k: _null_nan(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_null_nan(v) for v in value]
    return value


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--conditions", help="(default C1,C2,C3,C4,C5,adhesion_drop)")
    parser.add_argument("--seeds", default="1")
    parser.add_argument("--wsp", default="adaptive,classic")
    parser.add_argument("--source", default="paper", choices=("paper", "truth"))
    parser.add_argument("--law", default="flat")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--quick", action="store_true", help="C2 alone")
    args = parser.parse_args()
    conditions = args.conditions or ("C2" if args.quick else "C1,C2,C3,C4,C5,adhesion_drop")
    jobs = [
        (name, int(seed), wsp, args.source, args.law)
        for wsp, name, seed in itertools.product(
            args.wsp.split(","), conditions.split(","), args.seeds.split(",")
        )
    ]
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(run, jobs))
    print(json.dumps(_null_nan(results), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
