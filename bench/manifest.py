"""What every run directory's manifest.json records, real-time or lock-step alike."""

from __future__ import annotations

import platform
import sys
from dataclasses import asdict
from datetime import datetime

from bench import __version__
from bench.scenario import GatewaySetup, Scenario


def base_manifest(
    scenario: Scenario,
    scenario_ref: str,
    gateway: GatewaySetup,
    loop_delay_s: float,
    transport: dict,
    started: datetime,
) -> dict:
    import can
    import cantools
    import numpy
    import scipy

    return {
        "bench_version": __version__,
        "started": started.isoformat(),
        "command": sys.argv,
        "scenario": {"ref": scenario_ref, **asdict(scenario)},
        "gateway": asdict(gateway),
        "loop_delay_s": loop_delay_s,
        "transport": transport,
        "seed": scenario.seed,
        "versions": {
            "python": platform.python_version(),
            "python-can": can.__version__,
            "cantools": cantools.__version__,
            "numpy": numpy.__version__,
            "scipy": scipy.__version__,
        },
        "host": platform.platform(),
    }
