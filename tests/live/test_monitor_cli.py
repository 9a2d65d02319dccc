"""``bench monitor``'s own bad input: a port in use or out of range is one error line,
exit 2, before any bus is opened (the other cases are in tests/test_bad_config.py)."""

from __future__ import annotations

import socket
import subprocess
import sys

import pytest

from ..conftest import REPO


def _monitor(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "bench", "monitor", "--duration", "3", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_a_port_in_use_is_one_error_line() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        result = _monitor("--port", str(port))
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2, result.stderr
    assert lines == [f"error: --port {port} is already in use on 127.0.0.1"], lines
    assert "monitor: http" not in result.stdout


@pytest.mark.parametrize("port", ["70000", "-1"])
def test_a_port_out_of_range_is_one_error_line(port: str) -> None:
    result = _monitor(f"--port={port}")
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: --port")
