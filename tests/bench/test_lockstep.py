"""The lock-step simulator: deterministic, frames at their deadlines, the same run directory
as a real-time run, and metrics that agree with one (C1 at 100 ms)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from bench.analysis.logs import read_log
from bench.analysis.report import make_report
from bench.codec import Catalogue
from bench.rig.lockstep import Lockstep, LockstepResult, run_to_directory
from bench.rig.plan import make_plan
from bench.rig.planfile import load_plan
from bench.runtime.host import NodeHost
from bench.scenario import load_scenario
from bench.vehicle import load_vehicle, vehicle_path

from ..support.segments import THREE, dbc_with_segments
from .conftest import bench


def simulate(catalogue: Catalogue, name: str = "smoke", **changes) -> LockstepResult:
    scenario = replace(load_scenario(name), **changes)
    setup = scenario.gateway
    return Lockstep(make_plan(scenario, name, setup, catalogue), catalogue).run()


@pytest.fixture(scope="module")
def smoke(catalogue: Catalogue) -> LockstepResult:
    return simulate(catalogue)


def test_same_seed_gives_the_same_frames_bit_for_bit(catalogue: Catalogue, smoke) -> None:
    again = simulate(catalogue)
    assert smoke.stopped and smoke.reason == "train stopped"
    for segment in ("plant", "vehicle"):
        assert len(smoke.frames[segment]) > 10_000
        assert again.frames[segment] == smoke.frames[segment], segment


def test_another_seed_gives_other_noise(catalogue: Catalogue, smoke) -> None:
    other = simulate(catalogue, seed=load_scenario("smoke").seed + 1)
    assert other.frames["vehicle"] != smoke.frames["vehicle"]
    # the plant segment carries no injected noise, but the sensors' own noise is seeded too
    assert len(other.frames["plant"]) == pytest.approx(len(smoke.frames["plant"]), rel=0.05)


def _times(frames, catalogue: Catalogue, name: str) -> np.ndarray:
    frame_id = catalogue[name].frame_id
    return np.array([t for t, fid, _ in frames if fid == frame_id])


def test_periodic_frames_leave_on_their_dbc_grid(catalogue: Catalogue, smoke) -> None:
    for name in ("AxleSpeed1", "GroundTruthTrain", "BrakeCylinderPressure3"):
        spec = catalogue[name]
        times = _times(smoke.frames[spec.origin], catalogue, name)
        steps = np.diff(times)
        assert len(times) > 100, name
        assert steps == pytest.approx(spec.cycle_time, abs=1e-9), name


def test_gateway_releases_at_the_configured_latency(catalogue: Catalogue, smoke) -> None:
    """Forwarded frames arrive exactly one latency after the original (no noise on the
    payload of a heartbeat-free stream: match by order)."""
    latency = load_scenario("smoke").gateway.latency_s
    for name in ("AxleSpeed2", "BrakeCylinderPressure1"):
        spec = catalogue[name]
        sent = _times(smoke.frames[spec.origin], catalogue, name)
        arrived = _times(smoke.frames[spec.forwarded_to], catalogue, name)
        n = min(len(sent), len(arrived))
        assert n > 100
        assert arrived[:n] - sent[:n] == pytest.approx(latency, abs=1e-9), name


def test_every_host_counts_every_frame_of_its_segments(catalogue: Catalogue, smoke) -> None:
    """Frames a host does not take are counted in bulk after the run, not one by one: its
    counts must still be those of every frame of its segments that it did not send, as the
    recorded buses hold them."""
    scenario = load_scenario("smoke")
    sim = Lockstep(make_plan(scenario, "smoke", scenario.gateway, catalogue), catalogue)
    result = sim.run()
    assert result.frames == smoke.frames
    status = catalogue["GatewayStatus"].frame_id
    for slot in sim.hosts:
        host = slot.host
        if isinstance(host, NodeHost):
            ids = {m.frame_id for m in catalogue.sent_by(host.node.name)}
            sent = {(segment, fid) for segment in slot.segments for fid in ids}
            takes = {(segment, fid) for segment in slot.segments for fid in host.receiver._tracks}
            counts = result.stats[slot.name]["rx"]
        else:  # the gateway: its status, and what it forwards, on the segment it goes to
            sent = {(segment, status) for segment in slot.segments}
            sent |= {(stream.target, fid) for (_, fid), stream in host.model.streams.items()}
            takes = set(host.model.streams)
            counts = result.stats[slot.name]["unrouted"]
        heard = [
            (segment, fid)
            for segment in slot.segments
            for _, fid, _ in result.frames[segment]
            if (segment, fid) not in sent
        ]
        taken = sum(1 for key in heard if key in takes)
        assert 0 < taken < len(heard) or slot.name == "driver", slot.name
        assert slot.received == len(heard), slot.name
        if isinstance(host, NodeHost):
            assert counts["received"] == len(heard), slot.name
            assert counts["accepted"] == taken, slot.name  # a clean run rejects none
            assert counts["ignored"] == len(heard) - taken, slot.name
        else:
            assert counts["ignored"] == len(heard) - taken
            assert sum(s["received"] for s in host.model.stats().values()) == taken


def test_the_hosts_are_the_bench_node_hosts(catalogue: Catalogue) -> None:
    """The same node objects as the processes run, behind the same host class."""
    from brake_unit_emulator.node import BrakeUnitNode
    from estimator_node.node import EstimatorNode
    from plant.node import PlantNode

    scenario = load_scenario("smoke")
    sim = Lockstep(make_plan(scenario, "smoke", scenario.gateway, catalogue), catalogue)
    by_name = {h.name: h.host for h in sim.hosts}
    assert isinstance(by_name["plant"].node, PlantNode)
    assert isinstance(by_name["brake_unit"].node, BrakeUnitNode)
    assert isinstance(by_name["estimator"].node, EstimatorNode)
    for name in ("plant", "brake_unit", "estimator", "driver"):
        assert type(by_name[name]) is NodeHost, name


# -- against a real-time run ------------------------------------------------------------


@pytest.fixture(scope="session")
def c1_lockstep(tmp_path_factory: pytest.TempPathFactory) -> tuple[object, Path]:
    out = tmp_path_factory.mktemp("lockstep") / "C1"
    return bench("run", "--lockstep", "--scenario", "C1", "--out", str(out)), out


def _files(run: Path) -> set[str]:
    return {
        str(p.relative_to(run))
        for p in run.rglob("*")
        # process logs, pid files, checkpoints and the plan they build from belong to
        # processes, not to the run's data
        if p.is_file() and p.suffix not in (".out", ".ready", ".ckpt", ".pickle")
    }


@pytest.mark.realtime
@pytest.mark.timeout(900)
def test_lockstep_run_directory_matches_a_real_time_one(c1_run, c1_lockstep) -> None:
    (realtime, rt_dir), (lockstep, ls_dir) = c1_run, c1_lockstep
    assert realtime.returncode == 0, realtime.stderr[-2000:]
    assert lockstep.returncode == 0, lockstep.stdout[-2000:] + lockstep.stderr[-2000:]
    assert "x real time" in lockstep.stdout
    assert _files(ls_dir) == _files(rt_dir)
    # the nodes of the real-time run built from the plan the lock-step builds from
    assert load_plan(rt_dir / "plan.pickle").scenario == load_scenario("C1")
    rt_metrics = json.loads((rt_dir / "metrics.json").read_text())
    ls_metrics = json.loads((ls_dir / "metrics.json").read_text())
    assert ls_metrics.keys() == rt_metrics.keys()
    manifest = json.loads((ls_dir / "manifest.json").read_text())
    assert manifest["transport"]["name"] == "lockstep"
    assert manifest["lockstep"]["speed_factor"] > 1.0
    assert manifest["seed"] == json.loads((rt_dir / "manifest.json").read_text())["seed"]
    # the logs are the recorder's formats, readable by python-can
    assert len(read_log(ls_dir / "vehicle.log")) == ls_metrics["bus_load"]["vehicle"]["frames"]
    rt_report = (rt_dir / "report.md").read_text()
    ls_report = (ls_dir / "report.md").read_text()
    headings = [line for line in rt_report.splitlines() if line.startswith("#")]
    assert headings == [line for line in ls_report.splitlines() if line.startswith("#")]


def _summary(run: Path) -> dict:
    metrics = json.loads((run / "metrics.json").read_text())
    return {
        "median": metrics["accuracy"]["paper"]["lag_removed"]["median"],
        "stop": metrics["stopping"]["stopping_distance_m"],
        "cycles": metrics["wsp_cycles"],
        "utilisation": metrics["wsp"]["utilisation"]["car"],
        "air": metrics["wsp"]["air_consumed_nl"],
    }


AGREEMENT = """C1 at 100 ms, same seed, adaptive WSP, two real-time runs (processes on
udp_multicast, this 2-core machine) against the lock-step: median error 0.70 / 0.71 %
against 0.73 %, stopping distance 3117 / 3118 m against 3109 m (0.26-0.29 %), WSP vents per
axle [84, 100, 77, 86] / [87, 92, 91, 92] against [76, 85, 94, 95], and a third run gave
[84, 84, 81, 71]. The stop and the estimate agree; the vent count per axle does not, and
cannot: each axle vents some 90 times, shallowly, and a millisecond's difference in when a
frame is seen moves a vent by a sample, which changes the count on each axle by up to 19 in
either direction and the mean by up to 9 %. With the classic WSP the real-time runs stopped
2-3 % longer than the lock-step (its deep slides made the stop sensitive to the nodes' rare
stalls)."""


@pytest.mark.realtime
@pytest.mark.timeout(900)
def test_lockstep_agrees_with_real_time(c1_run, c1_lockstep) -> None:
    """What real time can promise on a machine that does other things besides: the median
    error within 0.3 pp and the stop within 1 % (measured 0.03 pp and 0.3 %), and what the
    WSP achieved, the car's adhesion utilisation, within 2 pp (measured 94.66 / 94.67 %).
    Not the air or the vent count: each axle vents some 90 times, shallowly, and a frame
    seen a millisecond later moves a vent; a real-time C1 beside other work vented
    [106, 110, 104, 111] times per axle and used 313 NL against the lock-step's
    [76, 85, 94, 95] and 255 NL, with the same stop and estimate. The lock-step pins those
    bit for bit (test_lockstep_regression.py); the +-1 vent per axle is the strict
    expected failure below.
    """
    rt, ls = _summary(c1_run[1]), _summary(c1_lockstep[1])
    assert abs(ls["median"] - rt["median"]) <= 0.3, (rt, ls)
    assert ls["stop"] == pytest.approx(rt["stop"], rel=0.01), (rt, ls)
    assert abs(ls["utilisation"] - rt["utilisation"]) <= 0.02, (rt, ls)


@pytest.mark.realtime
@pytest.mark.timeout(900)
@pytest.mark.xfail(strict=True, reason="about 90 shallow vents per axle: " + AGREEMENT)
def test_wsp_cycle_counts_within_one(c1_run, c1_lockstep) -> None:
    rt, ls = _summary(c1_run[1]), _summary(c1_lockstep[1])
    assert all(abs(a - b) <= 1 for a, b in zip(ls["cycles"], rt["cycles"], strict=True))


def test_lockstep_refuses_real_time_only_options(tmp_path: Path) -> None:
    for args in (
        ["--time-scale", "0.5"],
        ["--attach", "plant"],
        ["--transport", "socketcan"],
        ["--rt-priority", "off"],
    ):
        result = bench("run", "--lockstep", *args, "--out", str(tmp_path / "never"), timeout=60)
        assert result.returncode == 2, (args, result.stderr)
        assert args[0] in result.stderr and "does not apply" in result.stderr
        assert "Traceback" not in result.stderr
    assert not (tmp_path / "never").exists()


@pytest.mark.acceptance
@pytest.mark.timeout(900)
def test_c1_on_the_bench_estimates_the_available_adhesion(c1_lockstep) -> None:
    """Issue 14 on the bench's C1 (seed 0, nominal impairment): the estimator's available
    adhesion on the bus within 10 % (p95) of the plant's once a slide has shown the peak
    (measured 2.57 %), and the fixed-lag method within the 3 % moonshot (measured 1.90 %)."""
    _, out = c1_lockstep
    metrics = json.loads((out / "metrics.json").read_text())
    available = metrics["available"]
    assert available["valid"] and available["axles_with_an_estimate"] == 4, available
    assert available["p95"] <= 10.0, available
    assert available["coverage_after_first"] >= 0.95, available
    fixed = metrics["accuracy"]["fixed-lag"]
    assert fixed["published_lag_s"] == pytest.approx(0.1)
    assert fixed["lag_removed"]["p95"] <= 3.0, fixed


def test_the_frames_kept_for_the_report_are_the_logs_as_they_read_back(
    catalogue: Catalogue, tmp_path: Path
) -> None:
    """``bench run --lockstep`` reports on the frames as its logs will read back (stamp for
    stamp, to the microsecond, in the order written) while a child process writes them."""

    scenario = load_scenario("smoke")
    plan = make_plan(scenario, "smoke", scenario.gateway, catalogue)
    result = run_to_directory(plan, catalogue, tmp_path / "run", blf=False, logs_aside=True)
    assert result.logs.pid is not None  # being written by another process
    result.logs.wait()
    assert result.logged is not None
    for segment, kept in result.logged.items():
        on_disk = read_log(tmp_path / "run" / f"{segment}.log")
        assert len(kept) == len(on_disk) > 1000
        assert kept == on_disk, segment


def test_a_log_writer_that_failed_is_an_error_not_a_silent_gap() -> None:
    """The logs written aside: a child that did not finish them (here one that exits 3) is
    an OutputError naming it once waited for; waiting again does not wait twice."""
    import os

    from bench.errors import OutputError
    from bench.rig.lockstep import LogWriting

    pid = os.fork()
    if pid == 0:
        os._exit(3)
    writing = LogWriting(pid)
    with pytest.raises(OutputError, match="exited with 3"):
        writing.wait()
    writing.wait()  # already reaped: nothing to wait for


def test_a_vehicle_of_two_wheelsets_runs_the_whole_rig(catalogue: Catalogue, tmp_path) -> None:
    """Every node takes its axle count from the plan's vehicle (a whole train, next, has
    many more): a two-wheelset car stops, with frames of its two axles only."""
    scenario = load_scenario("smoke")
    text = vehicle_path(scenario.vehicle).read_text()
    assert "\ncount = 4\n" in text
    vehicle_file = tmp_path / "two_wheelsets.toml"
    vehicle_file.write_text(text.replace("\ncount = 4\n", "\ncount = 2\n"))
    plan = make_plan(
        scenario, "smoke", scenario.gateway, catalogue, vehicle=load_vehicle(vehicle_file)
    )
    result = Lockstep(plan, catalogue).run()
    assert result.stopped and result.reason == "train stopped"
    sent = {
        catalogue.by_id[fid].name for segment in result.frames.values() for _, fid, _ in segment
    }
    for family in ("AxleSpeed", "BrakeCylinderPressure", "GroundTruthAxle", "AdhesionEstimate"):
        assert {f"{family}1", f"{family}2"} <= sent, family
        assert not {f"{family}3", f"{family}4"} & sent, family
    # the messages with a slot per axle go out too, the absent axles' slots 0 (and, for
    # the estimate, not valid): every host encoded all it computed
    assert {"GroundTruthAvailable", "AdhesionAvailableEstimate"} <= sent
    for name, stats in result.stats.items():
        assert not stats.get("tx_errors"), (name, stats.get("last_error"))
    estimate = catalogue["AdhesionAvailableEstimate"]
    last = next(
        data for _, fid, data in reversed(result.frames["vehicle"]) if fid == estimate.frame_id
    )
    values = estimate.codec.unpack(last)
    assert values["Valid3"] == values["Valid4"] == 0
    assert values["MuAvailable3"] == values["MuAvailable4"] == 0
    assert len(result.stats["estimator"]["node_stats"]["updates"]) == 2
    assert min(result.stats["estimator"]["node_stats"]["updates"]) > 1000


def test_a_third_segment_of_the_dbc_runs_the_whole_rig(catalogue: Catalogue, smoke, tmp_path):
    """Every part takes the segments from the DBC (a whole train, next, has several): with
    a third segment that only the gateway and the recorder sit on, the plant's and the
    vehicle's frames are the same, bit for bit, the third carries the gateway's status, and
    the run directory and its report have a log of each segment."""
    three = Catalogue.load(
        dbc_with_segments(tmp_path / "three.dbc", THREE, {"Gateway": 3, "Recorder": 3})
    )
    scenario = load_scenario("smoke")
    plan = make_plan(scenario, "smoke", scenario.gateway, three)
    out = tmp_path / "run"
    result = run_to_directory(plan, three, out)
    assert result.stopped and result.reason == "train stopped"
    for segment in ("plant", "vehicle"):
        assert result.frames[segment] == smoke.frames[segment], segment
    status = three["GatewayStatus"].frame_id
    assert {fid for _, fid, _ in result.frames["train"]} == {status}
    on_plant = [f for f in result.frames["plant"] if f[1] == status]
    assert result.frames["train"] == on_plant
    assert {p.name for p in out.glob("*.log")} == {"plant.log", "vehicle.log", "train.log"}
    manifest = json.loads((out / "manifest.json").read_text())
    assert set(manifest["transport"]["segments"]) == {"plant", "vehicle", "train"}
    metrics = make_report(out, three)
    assert set(metrics["bus_load"]) == {"plant", "vehicle", "train"}
    assert metrics["stopping"]["stopped"]
