"""One rig plan for both clocks: every node process of a run builds its host from the plan
file, as the lock-step does from the plan; the run monitor's rules; the import boundaries."""

from __future__ import annotations

import ast
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from bench.codec import Catalogue, Encoder
from bench.rig.hosts import build_host
from bench.rig.monitor import NO_BRAKE_AFTER_S, RunMonitor
from bench.rig.plan import make_plan
from bench.rig.planfile import PLAN_FILE, load_plan, write_plan
from bench.rig.processes import child_specs
from bench.scenario import load_scenario

from ..conftest import REPO

BUS = ["--transport", "udp_multicast", "--udp-port", "40000"]


@pytest.mark.parametrize("secoc", [False, True], ids=["plain", "secoc"])
def test_every_node_process_builds_from_the_plan_file(
    catalogue: Catalogue, tmp_path: Path, secoc: bool
) -> None:
    scenario = load_scenario("C1")
    plan = make_plan(scenario, "C1", scenario.gateway, catalogue, secoc=secoc)
    key = tmp_path / "secoc.key" if secoc else None
    specs = {s.name: s for s in child_specs(plan, tmp_path, BUS, secoc_key=key)}
    assert list(specs) == list(plan.names)
    assert load_plan(write_plan(plan, tmp_path)) == plan
    for node in plan.nodes:
        argv = specs[node.name].argv
        if node.name == "recorder":
            assert argv[2] == "bench.recorder"
        else:
            assert argv[2:5] == ["bench.rig.node_process", str(tmp_path / PLAN_FILE), node.name]
        assert ("--secoc-key" in argv) == (secoc and node.secured), node.name
        assert ("--checkpoint" in argv) == node.resumable, node.name


def test_in_real_time_the_brake_unit_waits_out_the_rig_s_start_up(catalogue: Catalogue) -> None:
    """The driver starts last, once every node and its warm spare are up: a brake unit that
    waited only its own 5 s braked fail-safe before the scenario (seen in CI: 5.2 s)."""
    scenario = load_scenario("C1")
    for startup, wait in ((0.0, 5.0), (60.0, 65.0)):
        plan = make_plan(scenario, "C1", scenario.gateway, catalogue, startup_s=startup)
        unit = build_host(plan.node("brake_unit"), plan, catalogue).node
        assert unit.bcu.config.startup_timeout_s == wait


def test_the_sensor_window_comes_from_the_vehicle_file(catalogue: Catalogue) -> None:
    scenario = load_scenario("C1")
    plan = make_plan(scenario, "C1", scenario.gateway, catalogue)
    slow = replace(plan.vehicle, sensor=replace(plan.vehicle.sensor, window_s=0.02))
    other = make_plan(scenario, "C1", scenario.gateway, catalogue, vehicle=slow)
    delay = plan.loop_delay_s
    assert plan.node("brake_unit").settings.loop_delay_s == pytest.approx(delay + 0.01)
    assert other.node("brake_unit").settings.loop_delay_s == pytest.approx(delay + 0.02)
    assert other.node("estimator").settings.pressure_delay_s == pytest.approx(delay + 0.02)
    unit = build_host(other.node("brake_unit"), other, catalogue).node
    assert unit.wsp.config.loop_delay_s == pytest.approx(delay + 0.02)


# -- the run monitor ---------------------------------------------------------------------


class Bus:
    """Real encoded frames into a monitor, on a clock of the test's."""

    def __init__(self, catalogue: Catalogue, monitor: RunMonitor) -> None:
        self.encoder = Encoder(catalogue)
        self.monitor = monitor
        self.emergency = catalogue.code("BrakeCommand", "Mode", "EMERGENCY")
        self.running = catalogue.code("PlantStatus", "State", "RUNNING")

    def send(self, t: float, name: str, **values: float) -> None:
        self.monitor.receive(*self.encoder.encode(name, values), t)

    def brake(self, t: float) -> None:
        self.send(t, "BrakeCommand", Mode=self.emergency, Demand=100, CarMass=64000)

    def plant_status(self, t: float, flags: int) -> None:
        self.send(t, "PlantStatus", State=self.running, RxRejected=0, Overruns=0, Flags=flags)


def test_monitor_ends_a_run_when_the_train_has_stood_still_for_a_second(
    catalogue: Catalogue,
) -> None:
    monitor = RunMonitor(catalogue, load_scenario("smoke"), 4)
    bus = Bus(catalogue, monitor)
    monitor.start(0.0)
    t, speed, stopped_at = 0.0, 3.0, None
    verdict = None
    while verdict is None and t < 20.0:
        bus.brake(t)
        bus.plant_status(t, 1 << 4)
        bus.send(t, "GroundTruthTrain", Speed=speed, Distance=0)
        if speed == 0.0 and stopped_at is None:
            stopped_at = t
        speed = max(0.0, speed - 0.1)
        verdict = monitor.verdict(t)
        t = round(t + 0.01, 6)
    assert verdict is not None and verdict.ok and verdict.reason == "train stopped"
    assert t - 0.01 - stopped_at == pytest.approx(1.0, abs=0.02)


@pytest.mark.parametrize(("axles", "named"), [(4, "axles 1, 2, 4"), (2, "axles 1, 2)")])
def test_monitor_ends_a_run_whose_plant_never_brakes(
    catalogue: Catalogue, axles: int, named: str
) -> None:
    monitor = RunMonitor(catalogue, load_scenario("smoke"), axles)
    bus = Bus(catalogue, monitor)
    monitor.start(0.0)
    verdicts = []
    for k in range(1000):
        t = k * 0.01
        bus.brake(t)
        bus.plant_status(t, 0b1011)  # axles 1, 2 and 4 never got pressure
        bus.send(t, "GroundTruthTrain", Speed=50.0, Distance=0)
        verdicts.append((t, monitor.verdict(t)))
    t_end, verdict = next((t, v) for t, v in verdicts if v is not None)
    assert not verdict.ok
    assert t_end == pytest.approx(NO_BRAKE_AFTER_S, abs=0.011)
    assert named in verdict.reason  # the vehicle's axles only
    assert monitor.progress_line().endswith(f"WSP active on 0/{axles} axles")


def test_monitor_keeps_a_braking_run_going(catalogue: Catalogue) -> None:
    scenario = load_scenario("smoke")
    monitor = RunMonitor(catalogue, scenario, 4)
    bus = Bus(catalogue, monitor)
    monitor.start(0.0)
    for k in range(1000):
        t = k * 0.01
        bus.brake(t)
        bus.plant_status(t, 1 << 4 if t > 1.0 else 0)
        bus.send(t, "GroundTruthTrain", Speed=50.0, Distance=0)
        assert monitor.verdict(t) is None, t
    limit = scenario.lead_in_s + scenario.max_duration_s
    assert monitor.verdict(limit + 0.1).reason == "scenario time limit"


def test_monitor_ignores_frames_it_does_not_watch_and_bad_ones(catalogue: Catalogue) -> None:
    monitor = RunMonitor(catalogue, load_scenario("smoke"), 4)
    monitor.receive(0x7FF, b"\x00" * 8, 0.0)  # unknown identifier
    frame_id, data = Encoder(catalogue).encode("GroundTruthTrain", {"Speed": 0, "Distance": 0})
    monitor.receive(frame_id, bytes([data[0] ^ 0xFF]) + data[1:], 0.0)  # CRC failure
    assert monitor.progress.stopped_since is None
    assert monitor.receiver.counts()["rejected_crc_failure"] == 1


def test_monitor_counts_the_axles_under_wsp_from_their_latest_pressure(catalogue) -> None:
    monitor = RunMonitor(catalogue, load_scenario("smoke"), 4)
    bus = Bus(catalogue, monitor)
    fill = catalogue.code("BrakeCylinderPressure", "ValveState", "FILL")
    for axle, active in ((1, 1), (2, 1), (3, 0), (4, 1)):
        bus.send(0.0, f"BrakeCylinderPressure{axle}", Pressure=200.0, ValveState=fill,
                 WspActive=active)  # fmt: skip
    assert monitor.wsp_axles() == 3
    assert monitor.progress_line().endswith("WSP active on 3/4 axles")
    # the newest frame of an axle counts, from whichever segment; a corrupted one says nothing
    bus.send(0.1, "BrakeCylinderPressure2", Pressure=10.0, ValveState=fill, WspActive=0)
    frame_id, data = Encoder(catalogue).encode(
        "BrakeCylinderPressure4", {"Pressure": 10.0, "ValveState": fill, "WspActive": 1}
    )
    monitor.receive(frame_id, bytes([data[0] ^ 0xFF]) + data[1:], 0.1)
    assert monitor.wsp_axles() == 1


# -- import boundaries -------------------------------------------------------------------

PURE = [
    "bench.runtime",
    "plant.dynamics",
    "plant.polach",
    "plant.sensor",
    "plant.node",
    "brake_unit_emulator.bcu",
    "brake_unit_emulator.pneumatics",
    "brake_unit_emulator.wsp",
    "brake_unit_emulator.node",
    "estimator_node.paper",
    "estimator_node.kalman",
    "estimator_node.bank",
    "estimator_node.node",
    "bench.driver.node",
]


@pytest.mark.parametrize("module", PURE)
def test_importing_a_pure_module_loads_no_bus(module: str) -> None:
    # (not the socket module: the standard library's importlib.metadata loads it, which
    # numba uses for its entry points when the kernels are imported)
    code = (
        f"import sys, {module}\n"
        "loaded = [m for m in ('can', 'cantools', 'bench.transport') if m in sys.modules]\n"
        "print(','.join(loaded))"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True
    )
    assert result.stdout.strip() == "", f"{module} loads {result.stdout.strip()}"


NODE_PACKAGES = ("plant", "brake_unit_emulator", "estimator_node")
#: the only bench modules that may import a node package (the plan's renderer as hosts, the
#: analysis, which replays the estimators, and the closed loop, which wires the cores)
REACH_NODES = ("bench/rig/hosts.py", "bench/analysis/", "bench/closedloop/")


def _imports(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


def test_node_packages_meet_only_on_the_bus() -> None:
    for package in NODE_PACKAGES:
        for path in (REPO / package).rglob("*.py"):
            others = _imports(path) & (set(NODE_PACKAGES) - {package})
            assert not others, f"{path.relative_to(REPO)} imports {sorted(others)}"
    for path in (REPO / "bench").rglob("*.py"):
        rel = str(path.relative_to(REPO))
        if rel.startswith(REACH_NODES):
            continue
        reached = _imports(path) & set(NODE_PACKAGES)
        assert not reached, f"{rel} imports {sorted(reached)}"
