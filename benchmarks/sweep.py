"""Wall time of a lock-step sweep on this machine (default: the 150-point grid of
``bench sweep``, 6 latencies x 5 noise scales x C1-C5, every method and the fixed-lag
method's lags, as ``bench sweep`` runs it; ``--quick``: the pytest quick subset as the tests
run it, 24 points with the paper's and the fixed-lag method and no lags). Prints JSON.

    python benchmarks/sweep.py [--quick] [--jobs N] [--conditions C1,C2] [--latency 0,100]
                               [--noise 0,1] [--points N]

``--points N``: the first N of those points only (in the order the JSON's points are
sorted), e.g. ``--quick --points 2``, the form CI runs; the targets are the whole set's,
so against a part of it ``meets_target`` is null.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

# the repository first: benchmarks/plant.py would shadow the plant package
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.analysis.evaluate import TRADEOFF_LAGS_S
from bench.sweep import (
    DEFAULT_CONDITIONS,
    DEFAULT_LATENCIES_MS,
    DEFAULT_NOISE,
    METHODS,
    QUICK_SUBSET,
    grid,
    sweep,
)

#: the goals: the default grid within 5 minutes on 2 cores (2 at best), the quick subset 30 s
#: (15 at best)
TARGET_S = {"grid": 300.0, "quick": 30.0}
MOONSHOT_S = {"grid": 120.0, "quick": 15.0}


def numbers(text: str) -> list[float]:
    return [float(v) for v in text.split(",") if v.strip()]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=None, help="workers (default: cores)")
    parser.add_argument("--conditions", default=",".join(DEFAULT_CONDITIONS))
    parser.add_argument("--latency", default=",".join(f"{v:g}" for v in DEFAULT_LATENCIES_MS))
    parser.add_argument("--noise", default=",".join(f"{v:g}" for v in DEFAULT_NOISE))
    parser.add_argument("--out", type=Path, help="keep the sweep directory here")
    parser.add_argument("--quick", action="store_true", help="the pytest quick subset")
    parser.add_argument("--points", type=int, help="the first N points only")
    args = parser.parse_args()
    if args.quick:
        points = sorted(QUICK_SUBSET, key=str)
        kind, methods, lags = "quick", ("paper", "fixed-lag"), ()
    else:
        kind, methods, lags = "grid", METHODS, TRADEOFF_LAGS_S
        points = grid(args.conditions.split(","), numbers(args.latency), numbers(args.noise))
    of = len(points)
    if args.points is not None:
        if args.points < 1:
            parser.error("--points must be at least 1")
        points = points[: args.points]
    whole = len(points) == of
    with tempfile.TemporaryDirectory() as scratch:
        out = args.out or Path(scratch) / "sweep"
        start = time.perf_counter()
        rows = sweep(points, out, methods, jobs=args.jobs, lags=lags)
        wall = time.perf_counter() - start
    per_condition: dict[str, list[float]] = defaultdict(list)
    failed = [row for row in rows if "error" in row]
    rows = [row for row in rows if "error" not in row]
    for row in rows:
        per_condition[row["condition"]].append(row["wall_s"])
    simulation = sum(r["wall_s"] for r in rows) / max(1, len(rows))
    analysis = sum(r["analysis_s"] for r in rows) / max(1, len(rows))
    print(
        json.dumps(
            {
                "kind": kind,
                "points": len(rows) + len(failed),
                "points_of": of,
                "failed_points": [row["error"] for row in failed],
                "methods": list(methods),
                "lags_s": list(lags),
                "jobs": args.jobs or os.cpu_count(),
                "wall_s": round(wall, 1),
                "target_s": TARGET_S[kind],
                "meets_target": wall <= TARGET_S[kind] if whole else None,
                "moonshot_s": MOONSHOT_S[kind],
                "point_wall_s_mean": round(
                    wall * (args.jobs or os.cpu_count() or 1) / max(1, len(rows)), 2
                ),
                # a worker's time per point: its lock-step run, then its analysis (decoding
                # both segments, every replay, the metrics); the goal: analysis < simulation
                "point_simulation_s_mean": round(simulation, 2),
                "point_analysis_s_mean": round(analysis, 2),
                "analysis_below_simulation": analysis < simulation if rows else None,
                "lockstep_wall_s_by_condition": {
                    c: round(sum(v) / len(v), 2) for c, v in sorted(per_condition.items())
                },
                "simulated_s": round(sum(r["simulated_s"] for r in rows), 1),
                "speed_factor_aggregate": round(sum(r["simulated_s"] for r in rows) / wall, 1),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
