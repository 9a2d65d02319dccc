"""A run's node processes build their hosts from the run's plan file: the plan on disk, its
errors, and a real process on a real bus running a plan that no scenario file describes."""

from __future__ import annotations

import json
import pickle
import time
from dataclasses import replace
from pathlib import Path

import pytest

from bench.codec import Catalogue, Receiver
from bench.errors import ConfigError, UsageError
from bench.rig.node_process import host_from_plan, plan_node
from bench.rig.plan import make_plan
from bench.rig.planfile import FORMAT, PLAN_FILE, load_plan, write_plan
from bench.scenario import load_scenario

from ..conftest import Processes, open_test_bus, wait_for_file

#: not the speed of any scenario file: only the plan can have told the process
SPEED_KMH = 57.0


def _plan(catalogue: Catalogue):
    scenario = load_scenario("C1")
    scenario = replace(scenario, train=replace(scenario.train, initial_speed_kmh=SPEED_KMH))
    return make_plan(scenario, "C1", scenario.gateway, catalogue)


def test_a_plan_survives_the_disk(catalogue: Catalogue, tmp_path: Path) -> None:
    plan = _plan(catalogue)
    assert load_plan(write_plan(plan, tmp_path)) == plan
    assert not list(tmp_path.glob("*.tmp"))


@pytest.mark.parametrize(
    ("content", "problem"),
    [
        (None, "not found"),
        (b"not a pickle", "unreadable"),
        (b"", "unreadable"),
        ("other format", "this bench reads"),
        ("no plan", "not a rig plan"),
    ],
)
def test_a_bad_plan_file_is_a_config_error_naming_it(
    tmp_path: Path, content: bytes | str | None, problem: str
) -> None:
    path = tmp_path / PLAN_FILE
    if content == "other format":
        path.write_bytes(pickle.dumps({"format": "rig plan 0", "plan": None}))
    elif content == "no plan":
        path.write_bytes(pickle.dumps({"format": FORMAT, "plan": {"nodes": []}}))
    elif content is not None:
        path.write_bytes(content)
    with pytest.raises(ConfigError, match=problem) as caught:
        load_plan(path)
    assert str(path) in caught.value.file


def test_only_the_plan_s_host_nodes_run_as_this_command(catalogue: Catalogue) -> None:
    plan = _plan(catalogue)
    with pytest.raises(UsageError, match="no 'pump'"):
        plan_node(plan, "pump")
    with pytest.raises(UsageError, match=r"bench\.recorder"):
        plan_node(plan, "recorder")
    host, segments = host_from_plan(plan, plan_node(plan, "gateway"), catalogue)
    assert segments == ("plant", "vehicle")
    host, segments = host_from_plan(plan, plan_node(plan, "plant"), catalogue)
    assert segments == ("plant",)
    assert host.node.train.v == pytest.approx(SPEED_KMH / 3.6)


def test_a_process_runs_the_plan_not_a_scenario_file(
    procs: Processes, udp_port: int, tmp_path: Path, catalogue: Catalogue
) -> None:
    plan_path = write_plan(_plan(catalogue), tmp_path)
    bus_args = ["--transport", "udp_multicast", "--udp-port", str(udp_port)]
    ready, report = tmp_path / "ready", tmp_path / "plant.json"
    plant = procs.spawn(
        [
            *("-m", "bench.rig.node_process", str(plan_path), "plant", *bus_args),
            *("--ready-file", str(ready), "--report", str(report), "--duration", "30"),
        ],
        "plant",
    )
    wait_for_file(ready, 60, plant)
    bus = open_test_bus(bus_args, "plant", catalogue, ("GroundTruthTrain",))
    reader = Receiver(catalogue)
    speeds: list[float] = []
    try:
        deadline = time.monotonic() + 20.0
        while len(speeds) < 5 and time.monotonic() < deadline:
            msg = bus.recv(0.1)
            if msg is None:
                continue
            frame = reader.decode(msg.arbitration_id, bytes(msg.data), time.monotonic())
            if frame is not None and frame.name == "GroundTruthTrain":
                speeds.append(frame.signals["Speed"])
    finally:
        bus.shutdown()
        plant.terminate()
    assert plant.wait(timeout=20) == 0, procs.log(plant)
    assert len(speeds) == 5, procs.log(plant)
    # no brake: traction holds the plan's speed (the DBC's resolution is 2 mm/s)
    assert speeds == pytest.approx([SPEED_KMH / 3.6] * 5, abs=0.002)
    assert json.loads(report.read_text())["transport"] == "udp_multicast"
