"""The real-time C1 run, shared by the end-to-end and the lock-step agreement tests (one
run of about two minutes per session)."""

from __future__ import annotations

import random
import subprocess
from pathlib import Path

import pytest

from ..support.cli import bench


@pytest.fixture(scope="session")
def c1_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[subprocess.CompletedProcess, Path]:
    """``bench run --scenario C1`` with real processes on udp_multicast."""
    out = tmp_path_factory.mktemp("runs") / "C1"
    port = random.randrange(20000, 60000, 2)
    # CI shares the two cores with the test runner: deadlines get 5 % slack, not the
    # default 2 %
    result = bench(
        "run",
        "--scenario",
        "C1",
        "--transport",
        "udp_multicast",
        "--udp-port",
        str(port),
        "--out",
        str(out),
        "--max-overruns",
        "0.05",
    )
    return result, out
