"""Lock-step speed: simulated seconds per wall second for a seed condition, with the time
spent in each host per simulated millisecond (where the CPU goes). Prints JSON.

    python benchmarks/lockstep.py [--scenario C1] [--repeat 1] [--quick]

``--quick``: the smoke scenario (a stop from 60 km/h) once, and once instrumented.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from collections import Counter
from pathlib import Path

# the repository first: benchmarks/plant.py would shadow the plant package
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.codec import Catalogue
from bench.rig.lockstep import Lockstep
from bench.rig.plan import make_plan
from bench.scenario import load_scenario

TARGET = 100.0


def timed_hosts(sim: Lockstep, spent: Counter) -> None:
    """Wrap every host's step and receive with a timer (about 0.3 us per call)."""
    for sim_host in sim.hosts:
        host = sim_host.host
        for method in ("step", "receive"):
            inner = getattr(host, method)

            def timed(*args, _inner=inner, _key=sim_host.name):
                start = time.perf_counter()
                try:
                    return _inner(*args)
                finally:
                    spent[_key] += time.perf_counter() - start

            setattr(host, method, timed)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", help="(default C1; smoke with --quick)")
    parser.add_argument("--repeat", type=int, default=1, help="runs (the best is reported)")
    parser.add_argument("--quick", action="store_true", help="the smoke scenario")
    args = parser.parse_args()
    args.scenario = args.scenario or ("smoke" if args.quick else "C1")
    catalogue = Catalogue.load()
    scenario = load_scenario(args.scenario)
    plan = make_plan(scenario, args.scenario, scenario.gateway, catalogue)
    runs = []
    for _ in range(args.repeat):
        sim = Lockstep(plan, catalogue)
        result = sim.run()
        runs.append(result)
    best = max(runs, key=lambda r: r.speed_factor)
    # a separate, instrumented run for the breakdown (the timers slow it a little)
    spent: Counter = Counter()
    sim = Lockstep(plan, catalogue)
    timed_hosts(sim, spent)
    profiled = sim.run()
    per_ms = {
        name: round(1e3 * seconds / profiled.simulated_s, 2)
        for name, seconds in spent.most_common()
    }
    print(
        json.dumps(
            {
                "scenario": args.scenario,
                "simulated_s": round(best.simulated_s, 3),
                "wall_s": round(best.wall_s, 3),
                "speed_factor": round(best.speed_factor, 1),
                "target_speed_factor": TARGET,
                "meets_target": best.speed_factor >= TARGET,
                "speed_factors": [round(r.speed_factor, 1) for r in runs],
                "outcome": best.reason,
                "us_per_simulated_ms": per_ms,
                "us_per_simulated_ms_total": round(sum(per_ms.values()), 1),
                "python": platform.python_version(),
                "machine": platform.machine(),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
