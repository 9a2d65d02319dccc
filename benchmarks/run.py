"""What a user waits for: ``bench run --lockstep --scenario C1`` as a command, start-up,
simulation and report, with numba's cache warm and, once, cold (the first run after an
install, which compiles every kernel). Prints JSON beside the goals.

    python benchmarks/run.py [--scenario C1] [--repeat 2] [--no-cold] [--quick]

Each run is a fresh ``python -m bench run`` process writing a run directory in a scratch
directory. The cold run points ``NUMBA_CACHE_DIR`` at an empty directory, so numba neither
finds nor disturbs the cache beside the sources. ``--quick``: the benchmarks' quick
scenario, one warm run, no cold one (the form CI runs).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
QUICK = REPO / "benchmarks" / "quick.toml"

#: the goals for C1 on 2 cores: warm cache (moonshot), and the cold cache at most
GOAL_WARM_S, MOONSHOT_WARM_S, MOONSHOT_COLD_S = 10.0, 5.0, 60.0


def timed_run(scenario: str, scratch: Path, env: dict[str, str]) -> dict:
    """One ``bench run --lockstep``: its wall time, and the simulation's from its manifest."""
    out = scratch / f"run-{time.monotonic_ns()}"
    command = [sys.executable, "-m", "bench", "run", "--lockstep", "--scenario", scenario]
    start = time.perf_counter()
    proc = subprocess.run(
        [*command, "--out", str(out)], cwd=REPO, env=env, capture_output=True, text=True
    )
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        sys.exit(f"bench run exited {proc.returncode}:\n{proc.stdout[-2000:]}{proc.stderr[-2000:]}")
    lockstep = json.loads((out / "manifest.json").read_text())["lockstep"]
    return {
        "wall_s": round(wall, 2),
        "simulation_s": round(lockstep["wall_s"], 2),
        "outside_simulation_s": round(wall - lockstep["wall_s"], 2),
        "simulated_s": round(lockstep["simulated_s"], 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="C1")
    parser.add_argument("--repeat", type=int, default=2, help="warm runs (the best counts)")
    parser.add_argument("--no-cold", action="store_true", help="skip the cold-cache run")
    parser.add_argument("--quick", action="store_true", help="the quick scenario, warm, once")
    args = parser.parse_args()
    if args.repeat < 1:
        parser.error("--repeat must be at least 1")
    scenario = str(QUICK) if args.quick else args.scenario
    repeat, cold = (1, False) if args.quick else (args.repeat, not args.no_cold)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    with tempfile.TemporaryDirectory() as scratch_dir:
        scratch = Path(scratch_dir)
        timed_run(scenario, scratch, env)  # the cache beside the sources made, if it was not
        warm = [timed_run(scenario, scratch, env) for _ in range(repeat)]
        cold_run = None
        if cold:
            cache = scratch / "numba-cache"
            cache.mkdir()
            cold_run = timed_run(scenario, scratch, {**env, "NUMBA_CACHE_DIR": str(cache)})
    best = min(warm, key=lambda r: r["wall_s"])
    c1 = not args.quick and args.scenario == "C1"
    print(
        json.dumps(
            {
                "scenario": "quick" if args.quick else args.scenario,
                "warm": warm,
                "warm_best_s": best["wall_s"],
                "goal_warm_s": GOAL_WARM_S,
                "moonshot_warm_s": MOONSHOT_WARM_S,
                "meets_goal_warm": best["wall_s"] <= GOAL_WARM_S if c1 else None,
                "cold": cold_run,
                "moonshot_cold_s": MOONSHOT_COLD_S,
                "meets_moonshot_cold": (
                    cold_run["wall_s"] <= MOONSHOT_COLD_S if c1 and cold_run else None
                ),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
