"""Running the entry points as a user does (``bench``, ``estimator-node``): a real process
from the repository, its output captured."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def run_module(
    module: str, *args: str, env: dict[str, str] | None = None, timeout: float = 600
) -> subprocess.CompletedProcess:
    """``python -m MODULE ARGS`` from the repository, output captured."""
    return subprocess.run(
        [sys.executable, "-m", module, *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
        # a crash in native code prints the Python stack it happened in
        env={**os.environ, "PYTHONFAULTHANDLER": "1", **(env or {})},
    )


def bench(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    """``bench ARGS``."""
    return run_module("bench", *args, timeout=timeout)


def estimator_cli(
    *args: str, env: dict[str, str] | None = None, timeout: float = 120
) -> subprocess.CompletedProcess:
    """``estimator-node ARGS``."""
    return run_module("estimator_node", *args, env=env, timeout=timeout)
