"""Shared fixtures: the real catalogue, isolated udp_multicast ports, real child processes,
waiting on conditions, and a check that no test leaves a process or a bus behind."""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import random
import signal
import subprocess
import sys
import time
import weakref
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import pytest

from bench.codec import Catalogue
from bench.transport import select_transport
from bench.transport.vcan import kernel_has_can, link_exists

REPO = Path(__file__).resolve().parents[1]
#: the bench DBC's bus segments (plant, vehicle)
SEGMENTS = Catalogue.load().segments

#: The leak check's own test runs pytest on a leaking test file.
pytest_plugins = ["pytester"]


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


#: the speed of a node process driven by a test's own sender on SocketCAN: in CI that is
#: the vcan lane's VM, whose emulated CPU is ~15x slower than this machine, where a node
#: at full speed is behind its deadlines and its 3-cycle input timeouts fire at random
SOCKETCAN_TIME_SCALE = 0.25


def time_scale_for(bus_args: list[str]) -> float:
    """``--time-scale`` for a node under a test's own sender on these bus options (the
    test's periods are divided by it, its times multiplied)."""
    return SOCKETCAN_TIME_SCALE if "socketcan" in bus_args else 1.0


def open_test_bus(
    bus_args: list[str], segment: str, catalogue: Catalogue | None = None, watch: tuple = ()
) -> can.BusABC:
    """This test's own bus on ``segment`` of the transport ``bus_args`` name; with
    ``watch`` (message names of ``catalogue``) it receives only those (kernel filters on
    SocketCAN), so a slow harness does not fall behind frames it does not judge."""
    port = int(bus_args[bus_args.index("--udp-port") + 1]) if "--udp-port" in bus_args else None
    bus = select_transport(bus_args[1], SEGMENTS, udp_port=port).open(segment)
    if watch:
        ids = [catalogue[name].frame_id for name in watch]
        bus.set_filters([{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids])
    return bus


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


def wait_until(predicate: Callable[[], object], timeout: float, what: str) -> None:
    """Poll ``predicate`` until it is true; AssertionError naming ``what`` after ``timeout``
    seconds. For a condition a test would otherwise sleep "long enough" for."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"waited {timeout} s for {what}")
        time.sleep(0.02)


def wait_for_file(path: Path, timeout: float, proc: subprocess.Popen | None = None) -> None:
    """Wait until ``path`` exists; fail early if ``proc`` died."""

    def there() -> bool:
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"process exited with {proc.returncode} before {path.name}")
        return path.exists()

    wait_until(there, timeout, f"{path} to appear")


def udp_queued(pid: int) -> int | None:
    """Bytes waiting in the receive queues of process ``pid``'s UDP sockets (None: no such
    socket, or the process is gone): 0 once it has read everything sent to it."""
    try:
        inodes = {
            os.readlink(f"/proc/{pid}/fd/{fd}")[8:-1]
            for fd in os.listdir(f"/proc/{pid}/fd")
            if os.readlink(f"/proc/{pid}/fd/{fd}").startswith("socket:[")
        }
    except OSError:
        return None
    queued, found = 0, False
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        with contextlib.suppress(OSError), open(table) as handle:
            next(handle)
            for line in handle:
                fields = line.split()
                if fields[9] in inodes:  # inode column
                    found = True
                    queued += int(fields[4].split(":")[1], 16)  # tx_queue:rx_queue
    return queued if found else None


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


# -- no test leaves a process or a bus behind ----------------------------------------------

PR_SET_CHILD_SUBREAPER = 36
#: How long processes a test stopped may take to go (a node stopping on SIGTERM writes its
#: report first); polled, so a clean test waits no longer than its processes need.
LEAK_GRACE_S = 5.0


#: lanes whose tests keep time with the wall clock: never two of them at once on the cores
#: (the benchmarks lane's scripts time themselves, and some run node processes in real time)
WALL_CLOCK_MARKERS = ("realtime", "vcan", "docker", "benchmark")


def selects_wall_clock_tests(markexpr: str) -> bool:
    """Would this ``-m`` expression take a test of a wall-clock lane? (The default run's
    expression names them only to leave them out.)"""
    if not markexpr.strip():
        return True
    from _pytest.mark.expression import Expression

    compiled = Expression.compile(markexpr)
    return any(compiled.evaluate(lambda name, m=m: name == m) for m in WALL_CLOCK_MARKERS)


@pytest.hookimpl(tryfirst=True)
def pytest_configure(config: pytest.Config) -> None:
    """The default run spreads its tests over the cores (pytest-xdist, ``-n auto`` in the
    project's addopts); a wall-clock lane does not: a real-time rig beside another test
    would be judged on cores it does not have. The test process adopts orphans (a killed
    supervisor's nodes) instead of init, so that the leak check sees a test's grandchildren
    too."""
    if getattr(config.option, "numprocesses", None) and selects_wall_clock_tests(
        config.option.markexpr or ""
    ):
        config.option.numprocesses = 0
        config.option.dist = "no"
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        libc.prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0)


def _process_table() -> dict[int, tuple[int, str, int]]:
    """pid -> (parent pid, state, start time in clock ticks) of every process."""
    table = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as handle:
                stat = handle.read()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        table[int(entry)] = (int(fields[1]), fields[0], int(fields[19]))
    return table


def live_descendants(root: int | None = None) -> set[tuple[int, int]]:
    """(pid, start time) of every running (not zombie) descendant of ``root`` (default:
    this process); the start time tells a reused pid apart."""
    root = os.getpid() if root is None else root
    table = _process_table()
    children: dict[int, list[int]] = {}
    for pid, (ppid, _, _) in table.items():
        children.setdefault(ppid, []).append(pid)
    out, todo = set(), list(children.get(root, ()))
    while todo:
        pid = todo.pop()
        todo.extend(children.get(pid, ()))
        _, state, start = table[pid]
        if state not in ("Z", "X"):
            out.add((pid, start))
    return out


#: Helpers a library starts once for the whole test process and keeps until it exits: not
#: the test's to stop (multiprocessing's, started by the first pool that needs them).
SESSION_HELPERS = (
    "from multiprocessing.resource_tracker import main",
    "from multiprocessing.forkserver import main",
)


def command_line(pid: int) -> str | None:
    """The command line of ``pid``, None once it is gone; empty while an exec is writing it
    and once an exiting process has released its memory."""
    try:
        raw = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return None
    return raw.replace(b"\0", b" ").decode(errors="replace").strip()


def leaked_processes(
    before: set[tuple[int, int]], grace: float = LEAK_GRACE_S
) -> list[tuple[int, str]]:
    """Descendants that were not there ``before`` and are still running after ``grace``
    seconds (polled), as (pid, command line); :data:`SESSION_HELPERS` are not leaks."""

    def new() -> list[tuple[int, str]]:
        out = []
        for pid, _ in sorted(live_descendants() - before):
            command = command_line(pid)
            if command is not None and not any(h in command for h in SESSION_HELPERS):
                out.append((pid, command))
        return out

    deadline = time.monotonic() + grace
    while (leaked := new()) and time.monotonic() < deadline:
        time.sleep(0.05)
    return leaked


#: Every python-can bus this process has constructed, while it lives. python-can keeps no
#: registry of its buses (but for the virtual interface), so the base class's constructor,
#: which every interface calls last, adds each one here; a bus that only a reference cycle
#: still holds stays in the set until the garbage collector frees it, and is found too.
#: (Finding them among ``gc.get_objects()`` did the same at 0.1-0.2 s a test.)
_BUSES: weakref.WeakSet[can.BusABC] = weakref.WeakSet()
_bus_init = can.BusABC.__init__


def _registering_init(self: can.BusABC, *args: object, **kwargs: object) -> None:
    _bus_init(self, *args, **kwargs)
    _BUSES.add(self)


can.BusABC.__init__ = _registering_init  # type: ignore[method-assign]


def open_buses() -> list[can.BusABC]:
    """Every python-can bus of this process not shut down."""
    return [bus for bus in list(_BUSES) if not getattr(bus, "_is_shutdown", True)]


@pytest.fixture(autouse=True)
def no_leaks() -> Iterator[None]:
    """Fail a test that leaves a child process or an open bus behind (and clean up after
    it). Function-scoped and set up first: what session and module fixtures started is
    there before and is not the test's; the test's own fixtures are torn down before it."""
    processes = live_descendants()
    buses = weakref.WeakSet(open_buses())
    yield
    leaked = leaked_processes(processes)
    problems = [f"process left running: {pid}: {command}" for pid, command in leaked]
    for pid, _ in leaked:
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)
    for bus in open_buses():
        if bus not in buses:
            problems.append(f"bus not shut down: {type(bus).__name__} {bus.channel_info}")
            with contextlib.suppress(Exception):
                bus.shutdown()
    if problems:
        pytest.fail("; ".join(problems), pytrace=False)
