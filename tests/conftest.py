"""Shared fixtures: the real catalogue, isolated udp_multicast ports, real child processes."""

from __future__ import annotations

import contextlib
import os
import random
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from bench.codec import Catalogue
from bench.transport.vcan import kernel_has_can, link_exists

REPO = Path(__file__).resolve().parents[1]


def vcan_available() -> bool:
    return kernel_has_can()[0] and link_exists("vcan0") and link_exists("vcan1")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if vcan_available():
        return
    skip = pytest.mark.skip(
        reason="no SocketCAN vcan0/vcan1 on this kernel "
        "(CI runs these inside ../shared/tools/vcan-vm)"
    )
    for item in items:
        if "vcan" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def catalogue() -> Catalogue:
    return Catalogue.load()


@pytest.fixture
def udp_port() -> int:
    """A base port of our own: concurrent tests and runs never share a segment."""
    return random.randrange(20000, 60000, 2)


@pytest.fixture(params=["udp_multicast", pytest.param("socketcan", marks=pytest.mark.vcan)])
def bus_args(request: pytest.FixtureRequest, udp_port: int) -> list[str]:
    """Command-line bus options for child processes, per transport under test."""
    if request.param == "udp_multicast":
        return ["--transport", "udp_multicast", "--udp-port", str(udp_port)]
    return ["--transport", "socketcan"]


class Processes:
    """Child processes of one test, each in its own session, all killed at teardown."""

    def __init__(self, workdir: Path) -> None:
        self.workdir = workdir
        self.children: list[subprocess.Popen] = []

    def spawn(self, args: list[str], name: str) -> subprocess.Popen:
        out = open(self.workdir / f"{name}.out", "w")  # noqa: SIM115 - closed with the process
        proc = subprocess.Popen(
            [sys.executable, *args],
            cwd=REPO,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        proc.log_path = self.workdir / f"{name}.out"  # type: ignore[attr-defined]
        self.children.append(proc)
        return proc

    def log(self, proc: subprocess.Popen) -> str:
        return Path(proc.log_path).read_text()  # type: ignore[attr-defined]

    def close(self) -> None:
        for proc in self.children:
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=5)


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[Processes]:
    processes = Processes(tmp_path)
    yield processes
    processes.close()


def wait_for_file(path: Path, timeout: float, proc: subprocess.Popen | None = None) -> None:
    """Wait until ``path`` exists; fail early if ``proc`` died."""
    deadline = time.monotonic() + timeout
    while not path.exists():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"process exited with {proc.returncode} before {path.name}")
        if time.monotonic() > deadline:
            raise AssertionError(f"{path} did not appear within {timeout} s")
        time.sleep(0.02)


def group_alive(pgid: int) -> list[int]:
    """PIDs still in process group ``pgid`` (zombies excluded)."""
    alive = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        state, pgrp = fields[0], int(fields[2])
        if pgrp == pgid and state != "Z":
            alive.append(int(entry.name))
    return alive
