"""The autouse leak check of tests/conftest.py: it must fail a test that leaves a process or
a bus behind, and only such a test."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import can
import pytest

from .conftest import REPO, command_line, leaked_processes, live_descendants, open_buses, wait_until


def test_a_child_left_running_is_found_and_one_that_ends_is_not() -> None:
    before = live_descendants()
    child = subprocess.Popen(["sleep", "30"])
    try:
        assert leaked_processes(before, grace=0.2) == [(child.pid, "sleep 30")]
    finally:
        child.kill()
        child.wait()
    assert leaked_processes(before, grace=0.2) == []


def test_an_orphaned_grandchild_is_found() -> None:
    """Its parent gone, the grandchild is adopted by the test process, not by init."""
    before = live_descendants()
    subprocess.run(["sh", "-c", "sleep 30 > /dev/null 2>&1 &"], check=True)
    leaked = leaked_processes(before, grace=0.2)
    assert len(leaked) == 1 and leaked[0][1] == "sleep 30", leaked
    pid = leaked[0][0]
    os.kill(pid, signal.SIGKILL)
    wait_until(lambda: not leaked_processes(before, grace=0.0), 5.0, "the orphan to die")


def test_multiprocessing_helpers_are_the_session_s() -> None:
    before = live_descendants()
    helper = subprocess.Popen(
        [sys.executable, "-c", "from multiprocessing.resource_tracker import main; input()"],
        stdin=subprocess.PIPE,
    )
    try:
        # Popen returns once the exec has closed the child's descriptors, which the kernel
        # does before it writes the new command line: until then /proc reads it empty.
        wait_until(lambda: command_line(helper.pid), 5.0, "the helper's command line")
        assert helper.pid in {pid for pid, _ in live_descendants() - before}
        assert leaked_processes(before, grace=0.0) == []
    finally:
        helper.kill()
        helper.wait()


def test_a_bus_not_shut_down_is_found() -> None:
    bus = can.Bus(interface="virtual", channel="leak-check")
    try:
        assert bus in open_buses()
    finally:
        bus.shutdown()
    assert bus not in open_buses()


LEAKY = """
import subprocess
import sys

import can
import pytest


SLOW = (
    "import signal, sys, time; "
    "signal.signal(signal.SIGTERM, lambda *_: (time.sleep(0.5), sys.exit(0))); "
    "print('ready', flush=True); time.sleep(60)"
)


@pytest.fixture(scope="session")
def server():
    proc = subprocess.Popen(["sleep", "60"])  # the session's, ended at its end
    yield proc
    proc.kill()
    proc.wait()


def test_leaves_a_process(server):
    subprocess.Popen(["sleep", "60"])


def test_leaves_a_bus(server):
    test_leaves_a_bus.bus = can.Bus(interface="virtual", channel="leaky")


def test_clean(server):
    proc = subprocess.Popen(["sleep", "60"])
    proc.kill()
    proc.wait()
    bus = can.Bus(interface="virtual", channel="clean")
    bus.shutdown()


def test_stops_slowly(server):
    proc = subprocess.Popen(
        [sys.executable, "-c", SLOW], stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout.readline() == "ready\\n"
    proc.terminate()  # gone within the grace, not waited for here
"""


@pytest.mark.timeout(120)
def test_it_fails_exactly_the_leaking_tests(
    pytester: pytest.Pytester, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("PYTHONPATH", str(REPO))
    pytester.makeconftest("from tests.conftest import no_leaks, pytest_configure  # noqa: F401")
    pytester.makepyfile(test_leaky=LEAKY)
    result = pytester.runpytest_subprocess("-p", "no:cacheprovider")
    result.assert_outcomes(passed=4, errors=2)
    result.stdout.fnmatch_lines(
        [
            "*ERROR at teardown of test_leaves_a_process*",
            "*process left running: * sleep 60*",
            "*ERROR at teardown of test_leaves_a_bus*",
            "*bus not shut down: VirtualBus*",
        ]
    )
    assert "test_clean" not in "".join(line for line in result.outlines if "ERROR" in line)
