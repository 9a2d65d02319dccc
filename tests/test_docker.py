"""docker-compose.yml, docker-compose.rt.yml and the Dockerfile as files: the structure
compose needs, and every service's command a real entry point of this project with options
it has. The real thing runs in tests/docker (the Docker lane of .ci/run)."""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from .conftest import REPO

COMPOSE = yaml.safe_load((REPO / "docker-compose.yml").read_text())
RT = yaml.safe_load((REPO / "docker-compose.rt.yml").read_text())
SERVICES = COMPOSE["services"]
NODES = ("gateway", "plant", "brake_unit", "estimator")


def _argv(service: str) -> list[str]:
    """The service's command as compose runs it with nothing set in the environment."""
    command = SERVICES[service]["command"]
    if isinstance(command, list):
        return command
    defaults = re.sub(r"\$\{(\w+):-([^}]*)\}", lambda m: m.group(2), command)
    assert "$" not in defaults, f"{service}: a variable without a default"
    return shlex.split(defaults)


def test_services_share_the_bus_namespace_and_the_runs_directory() -> None:
    assert set(SERVICES) == {"bus", "bench", *NODES}
    bus = SERVICES["bus"]
    assert bus["cap_add"] == ["NET_ADMIN"] and not bus.get("privileged", False)
    assert "healthcheck" in bus
    for name in ("bus", "bench", *NODES):
        assert "./runs:/bench/runs" in SERVICES[name]["volumes"], name
    for name in ("bench", *NODES):
        service = SERVICES[name]
        assert service["network_mode"] == "service:bus", name
        assert service["depends_on"]["bus"]["condition"] == "service_healthy", name
        assert not service.get("privileged", False), name
        assert service["cap_add"] == ["SYS_NICE"], name  # SCHED_FIFO, nothing more


def test_nodes_are_agents_of_the_bench_run() -> None:
    for name in NODES:
        assert _argv(name) == ["bench", "agent", name], name
    argv = _argv("bench")
    assert argv[:2] == ["bench", "run"] and argv[argv.index("--scenario") + 1] == "C1"
    assert sorted(argv[argv.index("--attach") + 1].split(",")) == sorted(NODES)
    assert "--out" not in argv  # a fresh run directory each time, named like bench run's
    assert set(SERVICES["bench"]["depends_on"]) == {"bus", *NODES}
    assert "--until-run-ends" in _argv("bus")  # the namespace holder ends with the run


def test_rt_override_fits_in_dockerds_real_time_budget() -> None:
    services = RT["services"]
    assert set(services) == {"bench", *NODES}
    total = sum(int(s["cpu_rt_runtime"]) for s in services.values())
    # the lane starts dockerd with --cpu-rt-runtime=950000 (per second)
    assert total <= 950_000, total
    lane = (REPO / ".ci" / "docker-setup").read_text()
    assert "--cpu-rt-runtime=950000" in lane


def _executable(name: str) -> list[str]:
    venv_bin = Path(sys.executable).parent
    if (venv_bin / name).exists():
        return [str(venv_bin / name)]
    if name == "python":
        return [sys.executable]
    found = shutil.which(name)
    if found is None:
        pytest.fail(f"{name} is not an entry point of this project")
    return [found]


@pytest.mark.parametrize("service", sorted(SERVICES))
def test_every_command_is_a_real_entry_point(service: str) -> None:
    command = _argv(service)
    argv = [*_executable(command[0]), *command[1:]]
    # its own --help: up to the subcommand, then --help
    cut = next((i for i, a in enumerate(argv) if a.startswith("--")), len(argv))
    result = subprocess.run(
        [*argv[:cut], "--help"], cwd=REPO, capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stderr
    assert "usage" in result.stdout
    # and every option it is given exists
    for option in (a for a in command if a.startswith("--")):
        assert option in result.stdout, f"{service}: {option} unknown"


def test_dockerfile_installs_every_package_and_the_dbc() -> None:
    text = (REPO / "Dockerfile").read_text()
    for folder in ("bench", "plant", "brake_unit_emulator", "estimator_node", "dbc"):
        assert f"COPY {folder} ./{folder}" in text
    assert "ARG BASE_IMAGE=python:3.11-slim" in text and "FROM ${BASE_IMAGE}" in text
    assert "--no-index --find-links /wheelhouse -e ." in text
    assert "pip install --no-cache-dir -e ." in text


def test_live_override_publishes_the_page_on_loopback_only() -> None:
    live = yaml.safe_load((REPO / "docker-compose.live.yml").read_text())
    assert live["services"] == {"bus": {"ports": ["127.0.0.1:8050:8050"]}}
    text = (REPO / "docker-compose.live.yml").read_text()
    assert '"--live --live-host 0.0.0.0"' in text  # the command it documents
