"""docker-compose.yml and the Dockerfile, checked without a Docker engine (none runs here):
the structure compose needs, and every service's command is a real entry point of this
project that answers --help."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from .conftest import REPO

COMPOSE = yaml.safe_load((REPO / "docker-compose.yml").read_text())
SERVICES = COMPOSE["services"]
NODES = ("gateway", "plant", "brake_unit", "estimator")


def test_services_and_shared_namespace() -> None:
    assert set(SERVICES) == {"bus", "bench", *NODES}
    bus = SERVICES["bus"]
    assert bus["cap_add"] == ["NET_ADMIN"] and not bus.get("privileged", False)
    assert "healthcheck" in bus
    for name in ("bench", *NODES):
        service = SERVICES[name]
        assert service["network_mode"] == "service:bus", name
        assert service["depends_on"]["bus"]["condition"] == "service_healthy", name
        assert not service.get("privileged", False), name
        assert service["cap_add"] == ["SYS_NICE"], name  # SCHED_FIFO, nothing more


def test_bench_runs_c1_attached_to_the_node_services() -> None:
    bench = SERVICES["bench"]
    command = bench["command"]
    assert command[:2] == ["bench", "run"] and "C1" in command
    attached = command[command.index("--attach") + 1].split(",")
    assert sorted(attached) == sorted(NODES)
    assert set(bench["depends_on"]) == {"bus", *NODES}
    assert "./runs:/runs" in bench["volumes"]
    assert command[command.index("--out") + 1].startswith("/runs/")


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
    command = SERVICES[service]["command"]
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
    assert "pip install --no-cache-dir -e ." in text
