"""The README's ``docker compose`` command for real: the image, a C1 run to completion in
containers, a second run in a row and a run made to fail, each judged from the outside
(exit status, the run directory, the containers left). Marked ``docker``: ``.ci/run``'s
Docker lane runs these after it has started dockerd and built the image (see
``.ci/docker-lane``); elsewhere they skip, saying why."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import threading
import time
import urllib.request
import uuid
from pathlib import Path

import pytest

from ..conftest import REPO, wait_until
from ..support.c1_checks import assert_c1_run

pytestmark = pytest.mark.docker

IMAGE = "braking-hil-bench"
#: a user who is not root owns the clone's ./runs (the lane runs as root, like a container)
OWNER = 1234
NODE_SERVICES = ("bus", "gateway", "plant", "brake_unit", "estimator", "bench")


def _compose_command() -> list[str] | None:
    """``docker compose`` (v2) where the plugin is there, else Debian's ``docker-compose``."""
    probe = subprocess.run(["docker", "compose", "version"], capture_output=True, text=True)
    if probe.returncode == 0:
        return ["docker", "compose"]
    return ["docker-compose"] if shutil.which("docker-compose") else None


def _rt_override() -> bool:
    """cgroup v1 with real-time group scheduling: containers get SCHED_FIFO only through
    docker-compose.rt.yml (the lane starts dockerd with --cpu-rt-runtime for it)."""
    return Path("/sys/fs/cgroup/cpu/cpu.rt_runtime_us").exists()


class Rig:
    """A copy of the compose files in a directory of the test's own, with its own project."""

    def __init__(self, root: Path, compose: list[str]) -> None:
        self.root = root
        self.project = f"hil{uuid.uuid4().hex[:8]}"
        for name in ("docker-compose.yml", "docker-compose.rt.yml", "docker-compose.live.yml"):
            shutil.copy(REPO / name, root / name)
        self.runs = root / "runs"
        self.runs.mkdir()
        if os.geteuid() == 0:
            os.chown(self.runs, OWNER, OWNER)
        files = ["-f", "docker-compose.yml"]
        if _rt_override():
            files += ["-f", "docker-compose.rt.yml"]
        self.compose = [*compose, "-p", self.project, *files]

    def command(self, live: bool = False, rt: bool = True) -> list[str]:
        """The README's command: ``up --exit-code-from bench bench`` (images prebuilt);
        ``rt=False``: without the real-time overlay, as a host's first try runs it."""
        files = ["-f", "docker-compose.live.yml"] if live else []
        compose = (
            self.compose
            if rt
            else [*self.compose[: self.compose.index("-f")], "-f", "docker-compose.yml"]
        )
        return [*compose, *files, "up", "--no-build", "--exit-code-from", "bench", "bench"]

    def up(self, rt: bool = True, **env: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            self.command(rt=rt),
            cwd=self.root,
            env={**os.environ, **env},
            capture_output=True,
            text=True,
            timeout=900,
        )

    def running(self, service: str | None = None) -> list[str]:
        """The project's running containers (``service``: that service's only)."""
        filters = ["--filter", f"label=com.docker.compose.project={self.project}"]
        if service is not None:
            filters += ["--filter", f"label=com.docker.compose.service={service}"]
        out = subprocess.run(
            ["docker", "ps", *filters, "--format", "{{.Names}}"],
            capture_output=True,
            text=True,
            check=True,
        )
        return out.stdout.split()

    def wait_all_ended(self, timeout: float = 30.0) -> None:
        wait_until(lambda: not self.running(), timeout, f"{self.project}'s containers to end")

    def run_dirs(self) -> list[Path]:
        return sorted(p for p in self.runs.iterdir() if p.is_dir())

    def down(self) -> None:
        subprocess.run([*self.compose, "down", "--remove-orphans"], cwd=self.root, check=False)


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory):
    compose = _compose_command()
    why = None
    if shutil.which("docker") is None:
        why = "no docker client"
    elif subprocess.run(["docker", "info"], capture_output=True).returncode != 0:
        why = "no Docker engine answers (the Docker lane of .ci/run starts one)"
    elif compose is None:
        why = "neither `docker compose` nor `docker-compose`"
    elif subprocess.run(["docker", "image", "inspect", IMAGE], capture_output=True).returncode:
        why = f"no {IMAGE} image (the lane builds it: .ci/docker-lane)"
    if why:
        if os.environ.get("BENCH_REQUIRE_DOCKER"):
            pytest.fail(f"the Docker lane cannot run: {why}")
        pytest.skip(why)
    rig = Rig(tmp_path_factory.mktemp("compose"), compose)
    yield rig
    rig.down()


@pytest.fixture(scope="module")
def c1(rig: Rig) -> tuple[subprocess.CompletedProcess, Path]:
    # as the host's C1 (tests/bench/conftest.py): the lane shares the two cores with the
    # test runner and dockerd, so deadlines get 5 % slack, not the default 2 %
    result = rig.up(BENCH_ARGS="--max-overruns 0.05")
    dirs = rig.run_dirs()
    assert len(dirs) == 1, (dirs, result.stdout[-3000:])
    return result, dirs[0]


@pytest.mark.timeout(900)
def test_c1_in_containers_passes_the_host_checks(rig: Rig, c1) -> None:
    result, out = c1
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-2000:]
    assert out.name.startswith("C1-")
    metrics = assert_c1_run(out)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["attached"] == ["brake_unit", "estimator", "gateway", "plant"]
    # every attached node was started by its agent for this run, not by an earlier one
    for name in manifest["attached"]:
        claim = (out / "nodes" / f"{name}.claim").read_text().split()
        assert claim[0] == manifest["run_id"], name
    if _rt_override():
        for name in ("gateway", "plant", "brake_unit", "estimator", "driver"):
            assert manifest["realtime"][name].startswith("SCHED_FIFO"), manifest["realtime"]
    print("compose C1:", json.dumps(metrics["accuracy"]["paper"]["lag_removed"]))


@pytest.mark.timeout(900)
def test_every_service_ends_with_the_run_and_files_belong_to_the_user(rig: Rig, c1) -> None:
    _, out = c1
    rig.wait_all_ended()
    assert not (rig.runs / ".attach.json").exists()
    owner = OWNER if os.geteuid() == 0 else os.geteuid()
    wrong = [p for p in [out, *out.rglob("*")] if p.stat().st_uid != owner]
    assert wrong == [], wrong[:5]


def _live_snapshot(url: str) -> dict | None:
    """The first update of the live page's stream, None while nothing serves it."""
    try:
        with urllib.request.urlopen(url + "events", timeout=5) as stream:
            for line in stream:
                if line.startswith(b"data: "):
                    return json.loads(line[6:])
    except OSError:
        return None
    return None


@pytest.mark.timeout(900)
def test_a_second_run_in_a_row_is_a_fresh_rig_in_a_fresh_directory(rig: Rig, c1) -> None:
    """The same command again (for smoke, watched live through docker-compose.live.yml)."""
    _, first = c1
    rig.wait_all_ended()
    env = {**os.environ, "SCENARIO": "smoke", "BENCH_ARGS": "--live --live-host 0.0.0.0"}
    log = rig.root / "second-run.out"
    with open(log, "w") as out, subprocess.Popen(
        rig.command(live=True), cwd=rig.root, env=env, stdout=out, stderr=subprocess.STDOUT
    ) as up:  # fmt: skip
        seen: dict = {}

        def live() -> bool:
            snap = _live_snapshot("http://127.0.0.1:8050/")
            if snap is not None and snap["frames"]["plant"] > 1000:
                seen.update(snap)
            return bool(seen) or up.poll() is not None

        wait_until(live, 120, "the live page of the compose run")
        up.wait(timeout=600)
    output = log.read_text()
    assert seen, output[-3000:]  # the page served from inside the rig, frames counted
    assert up.returncode == 0, output[-4000:]
    dirs = rig.run_dirs()
    assert len(dirs) == 2 and first in dirs
    (second,) = [d for d in dirs if d != first]
    manifest = json.loads((second / "manifest.json").read_text())
    assert manifest["outcome"]["ok"] and manifest["run_id"] != "", manifest["outcome"]
    for name in manifest["attached"]:
        assert (second / "nodes" / f"{name}.claim").read_text().split()[0] == manifest["run_id"]
    metrics = json.loads((second / "metrics.json").read_text())
    # a reused train would already stand still: a stop from 60 km/h is tens of metres
    assert metrics["stopping"]["stopping_distance_m"] > 50, metrics["stopping"]
    rig.wait_all_ended()


@pytest.mark.timeout(300)
def test_a_run_made_to_fail_returns_non_zero_and_leaves_nothing_running(rig: Rig, c1) -> None:
    rig.wait_all_ended()
    before = rig.run_dirs()
    result = rig.up(SCENARIO="no-such-scenario")
    assert result.returncode != 0, result.stdout[-3000:]
    assert "no-such-scenario" in result.stdout + result.stderr
    rig.wait_all_ended()
    assert rig.run_dirs() == before


def _refused_here() -> None:
    if not _rt_override():
        pytest.skip(
            "SCHED_FIFO is refused to containers only on cgroup v1 with real-time group "
            "scheduling; this host gives it with SYS_NICE"
        )


def _stall_once(rig: Rig, service: str, seconds: float) -> tuple[threading.Thread, list]:
    """Freeze one service's container for ``seconds`` (``docker pause``: the cgroup
    freezer) once the bench's progress line shows the scenario running: a node whose next
    step ends long after its deadline whatever the machine's speed. The list gets True once
    it was done."""
    done: list[bool] = []

    def stall() -> None:
        # the bench container may be an earlier run's, restarted: only what it says now
        since = str(int(time.time()) - 1)
        target: list[str] = []

        def underway() -> bool:
            frozen, bench = rig.running(service), rig.running("bench")
            if not (frozen and bench):
                return False
            logs = subprocess.run(
                ["docker", "logs", "--since", since, bench[0]], capture_output=True, text=True
            )
            target[:] = frozen
            return " t=" in logs.stdout + logs.stderr

        wait_until(underway, 240, "the scenario to run")
        subprocess.run(["docker", "pause", target[0]], check=True)
        time.sleep(seconds)  # the stall itself: a fault of this length, not a wait
        subprocess.run(["docker", "unpause", target[0]], check=True)
        done.append(True)

    thread = threading.Thread(target=stall, daemon=True)
    thread.start()
    return thread, done


@pytest.mark.timeout(300)
def test_refused_real_time_fails_with_one_line_naming_the_cause_and_the_remedy(
    rig: Rig, c1
) -> None:
    """The README's plain command on a cgroup-v1 host with real-time group scheduling (these
    machines): without the rt overlay no container gets a real-time budget and every node is
    refused SCHED_FIFO, and the run goes at half speed. A run that then misses deadlines
    (``--max-overruns 0``: none to spare) fails, and its one failure line says why and what
    to do on this host. The nodes may well keep their deadlines on the normal scheduler of a
    quiet machine (they wake only where they must), so the plant's container is frozen for
    80 ms while the scenario runs: less than the three heartbeats that would make it a
    failed node, more than enough for missed deadlines."""
    _refused_here()
    rig.wait_all_ended()
    stall, stalled = _stall_once(rig, "plant", 0.08)
    result = rig.up(rt=False, SCENARIO="smoke", BENCH_ARGS="--max-overruns 0 --no-report")
    stall.join(timeout=30)
    out = result.stdout + result.stderr
    assert stalled == [True], out[-3000:]
    assert result.returncode == 1, out[-3000:]
    failed = [line for line in out.splitlines() if "FAILED:" in line]
    assert len(failed) == 1, out[-3000:]
    line = failed[0]
    assert "deadlines missed" in line
    assert "ran on the normal scheduler because SCHED_FIFO was refused" in line
    assert "--cpu-rt-runtime=950000" in line and "docker-compose.rt.yml" in line
    rig.wait_all_ended()
