"""Running the ``estimator-node`` entry point as a user does: a real process, its output."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def estimator_cli(
    *args: str, env: dict[str, str] | None = None, timeout: float = 120
) -> subprocess.CompletedProcess:
    """``python -m estimator_node ARGS`` from the repository, output captured."""
    return subprocess.run(
        [sys.executable, "-m", "estimator_node", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, **(env or {})},
    )
