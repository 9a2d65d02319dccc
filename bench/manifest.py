"""What every run directory's manifest.json records, real-time or lock-step alike."""

from __future__ import annotations

import platform
import sys
from dataclasses import asdict
from datetime import datetime
from importlib.metadata import version

import cantools
import numpy
import scipy

from bench import __version__
from bench.rig.plan import RigPlan


def base_manifest(plan: RigPlan, transport: dict, started: datetime) -> dict:
    """The run's set-up: the plan (scenario, gateway, every node's settings) and where it
    ran. ``transport``: how the buses were made (name, reason, segments, time scale)."""
    return {
        "bench_version": __version__,
        "started": started.isoformat(),
        "command": sys.argv,
        "scenario": {"ref": plan.scenario_ref, **asdict(plan.scenario)},
        "gateway": asdict(plan.gateway),
        "loop_delay_s": plan.loop_delay_s,
        "axles": plan.vehicle.axles,
        "nodes_plan": {n.name: asdict(n) for n in plan.nodes},
        "transport": transport,
        "seed": plan.scenario.seed,
        "secoc": plan.secoc,
        "versions": {
            "python": platform.python_version(),
            "python-can": version("python-can"),
            "cantools": cantools.__version__,
            "numpy": numpy.__version__,
            "scipy": scipy.__version__,
        },
        "host": platform.platform(),
    }
