"""``bench run`` end to end with real processes on a real bus, and its clean shutdown."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from ..conftest import REPO, group_alive
from ..support.c1_checks import assert_c1_run
from ..support.flood import fifo_allowed
from .conftest import bench


@pytest.mark.realtime
@pytest.mark.timeout(900)
def test_c1_completes_with_every_node_healthy(c1_run) -> None:
    result, out = c1_run
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["outcome"]["ok"] and manifest["outcome"]["reason"] == "train stopped"
    assert manifest["transport"]["name"] == "udp_multicast"
    fifo = fifo_allowed()
    for node in ("recorder", "gateway", "plant", "brake_unit", "estimator", "driver"):
        assert manifest["nodes"][node]["exit_code"] == 0, node
        report = json.loads((out / "nodes" / f"{node}.json").read_text())
        assert report["buses_closed"] and report["ticks"] > 100
        assert 0.0 < report["cpu_s"] < report["wall_s"] * 2, (node, report["cpu_s"])
        # each stall: when (the node clock) and how much was lost, over the 1 ms threshold
        assert len(report["stalls"]) <= 1000
        assert all(lost > 0.001 and t > 0 for t, lost in report["stalls"]), node
        if report["overruns"] <= 1000:
            assert len(report["stalls"]) >= report["overruns"], node
        # --rt-priority auto: SCHED_FIFO where permitted, for every node that keeps deadlines
        policy = manifest["realtime"][node]
        assert policy == report["rt_policy"], node
        if node == "recorder":
            assert policy == "SCHED_OTHER (auto: keeps no deadlines)"
        else:
            assert policy.startswith("SCHED_FIFO" if fifo else "SCHED_OTHER"), (node, policy)
    # the brake unit waited for the driver (which starts last) without braking fail-safe
    unit = json.loads((out / "nodes" / "brake_unit.json").read_text())["host"]["node_stats"]
    assert unit["failsafe_events"] == 0
    # every heartbeat reached the recorder
    statuses = {0x701: 0, 0x702: 0, 0x703: 0, 0x704: 0, 0x705: 0}
    for segment in ("plant", "vehicle"):
        for msg in can.LogReader(str(out / f"{segment}.log")):
            if msg.arbitration_id in statuses:
                statuses[msg.arbitration_id] += 1
    assert all(count > 50 for count in statuses.values()), statuses


@pytest.mark.realtime
@pytest.mark.timeout(900)
def test_c1_report_has_the_paper_metrics(c1_run) -> None:
    _, out = c1_run
    metrics = json.loads((out / "metrics.json").read_text())
    for method in ("paper", "kalman"):
        acc = metrics["accuracy"][method]
        assert 0.0 < acc["lag_s"] < 0.5
        for key in ("median", "p95", "max", "rmse", "samples"):
            assert key in acc["lag_removed"] and key in acc["raw"]
        assert len(acc["per_axle"]) == 4
    stop = metrics["stopping"]
    assert stop["stopped"] and 2900 < stop["stopping_distance_m"] < 6000
    assert min(metrics["wsp_cycles"]) > 10
    for segment, load in metrics["bus_load"].items():
        assert load["load_measured"] == pytest.approx(load["load_dbc"], abs=0.03), segment
    latency = metrics["gateway_latency"]["plant->vehicle"]
    assert latency["median_ms"] == pytest.approx(100.0, abs=0.5)
    report = (out / "report.md").read_text()
    for figure in ("adhesion", "error", "speeds", "pressures"):
        assert (out / "figures" / f"{figure}.png").stat().st_size > 10_000
        assert f"figures/{figure}.png" in report
    assert (out / "plant.blf").stat().st_size > 0 and (out / "vehicle.blf").stat().st_size > 0


@pytest.mark.realtime
@pytest.mark.timeout(900)
def test_c1_p95_within_5_percent(c1_run) -> None:
    """The paper's claim, end to end on the bench (measured 2.79 % with the adaptive WSP;
    12.9-15.9 % with the classic one, whose slides ran deep under the 200 ms loop)."""
    _, out = c1_run
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["accuracy"]["paper"]["lag_removed"]["p95"] <= 5.0


@pytest.mark.realtime
@pytest.mark.timeout(900)
def test_c1_wsp_uses_the_available_adhesion(c1_run) -> None:
    """The WSP-test measures, printed and reported (measured: utilisation 94.4 %, 1.08 x the
    ideal stop, no lock)."""
    result, out = c1_run
    wsp = json.loads((out / "metrics.json").read_text())["wsp"]
    assert wsp["utilisation"]["car"] >= 0.85
    assert min(wsp["utilisation"]["axles"]) >= 0.85
    assert max(wsp["longest_lock_s"]) <= 0.2
    assert 1.0 < wsp["stop_vs_ideal"] < 1.2
    assert "adhesion utilisation" in result.stdout and "x the ideal" in result.stdout
    assert "adhesion utilisation" in (out / "report.md").read_text()
    assert (out / "figures" / "utilisation.png").stat().st_size > 10_000


@pytest.mark.realtime
@pytest.mark.timeout(900)
def test_c1_estimate_tracks(c1_run) -> None:
    """What holds end to end while sliding: half the samples within 4 %."""
    _, out = c1_run
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["accuracy"]["paper"]["lag_removed"]["median"] <= 4.0


@pytest.mark.realtime
@pytest.mark.timeout(900)
def test_c1_run_directory_passes_the_checks_the_compose_rig_gets(c1_run) -> None:
    """The docker lane judges its C1 run with ``assert_c1_run``: it holds here first."""
    _, out = c1_run
    assert_c1_run(out)


@pytest.mark.realtime
@pytest.mark.timeout(300)
def test_sigint_leaves_no_process_and_a_readable_log(tmp_path: Path, udp_port: int) -> None:
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "bench",
            "run",
            "--scenario",
            "C1",
            "--transport",
            "udp_multicast",
            "--udp-port",
            str(udp_port),
            "--out",
            str(out),
            "--no-report",
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    deadline = time.monotonic() + 120
    while not (out / "nodes" / "driver.ready").exists():
        assert proc.poll() is None, proc.stdout.read()
        assert time.monotonic() < deadline, "the run did not start"
        time.sleep(0.2)
    time.sleep(3.0)  # a duration: three seconds of the running rig's traffic in the logs
    os.kill(proc.pid, signal.SIGINT)
    output, _ = proc.communicate(timeout=60)
    assert proc.returncode == 130, output
    assert "interrupted" in output
    pids = [int(p.read_text()) for p in (out / "nodes").glob("*.ready")]
    assert len(pids) == 6
    for pid in pids:
        assert group_alive(pid) == [], pid
    frames = list(can.LogReader(str(out / "plant.log")))
    assert len(frames) > 1000
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["outcome"]["interrupted"] is True


@pytest.mark.vcan
@pytest.mark.timeout(900)
def test_smoke_run_over_socketcan(tmp_path: Path) -> None:
    """The whole rig over vcan. The VM's CPU is ~15x slower and its kernels run as Python,
    so the rig runs at a twentieth of real time there, from 30 km/h; deadlines are not
    judged. At a tenth the rig took most of the VM's two cores: in one run the brake unit
    overran 4607 of 7056 ticks, its WSP vented on stale speeds and the estimate was 61 % off
    (median); at a twentieth, 142 of 6129 and 1.9 %, in about the same wall time (the start-up
    takes fewer simulated seconds). Its node processes take 15-20 s
    each to start there, five at once on two emulated cores (one CI run saw no heartbeat
    within the default 60 s while the host was busy): they get 180 s. A node that fails
    aborts the run, so no warm spare is started (five more processes to start there: with
    them start-up took 98 s of the 308 s of a run)."""
    scenario = tmp_path / "slow.toml"
    smoke = (REPO / "bench" / "scenarios" / "smoke.toml").read_text()
    scenario.write_text(smoke.replace("initial_speed_kmh = 60", "initial_speed_kmh = 30"))
    out = tmp_path / "smoke"
    result = bench(
        "run",
        "--scenario",
        str(scenario),
        "--transport",
        "socketcan",
        "--out",
        str(out),
        "--time-scale",
        "0.05",
        "--max-overruns",
        "1.0",
        "--startup-timeout",
        "180",
        "--on-node-failure",
        "abort",
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-2000:]
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["transport"]["name"] == "socketcan"
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["stopping"]["stopped"]
    overruns = {
        node: json.loads((out / "nodes" / f"{node}.json").read_text())["overruns"]
        for node in ("plant", "brake_unit", "estimator", "gateway", "driver")
    }
    accuracy = metrics["accuracy"]["paper"]["lag_removed"]
    assert accuracy["median"] < 5.0, (accuracy, overruns)


def test_bad_scenario_or_flags_start_nothing(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[gateway]\nlatency_ms = -5\n")
    for args, message in (
        (["--scenario", str(bad)], "gateway.latency_ms: must be >= 0"),
        (["--scenario", "C1", "--noise", "AxleSpeed.Speed=1"], "has no signal 'Speed'"),
        (["--scenario", "C1", "--latency", "100"], "with a unit"),
        (["--scenario", "C1", "--transport", "nonsense"], "unknown transport"),
    ):
        result = bench("run", *args, "--out", str(tmp_path / "never"), timeout=60)
        assert result.returncode == 2, (args, result.stderr)
        assert message in result.stderr, (args, result.stderr)
        assert "Traceback" not in result.stderr
    assert not (tmp_path / "never").exists()


def test_existing_run_directory_is_not_overwritten(tmp_path: Path) -> None:
    out = tmp_path / "taken"
    out.mkdir()
    (out / "plant.log").write_text("precious\n")
    result = bench("run", "--out", str(out), "--transport", "udp_multicast", timeout=60)
    assert result.returncode == 2 and "not empty" in result.stderr
    assert (out / "plant.log").read_text() == "precious\n"


def test_report_of_a_missing_run_is_a_clear_error(tmp_path: Path) -> None:
    result = bench("report", str(tmp_path / "nothing"), timeout=60)
    assert result.returncode == 2 and "no run directory" in result.stderr


def test_scenarios_listed() -> None:
    result = bench("scenarios", timeout=60)
    assert result.returncode == 0
    for name in ("C1", "C2", "C3", "C4", "C5", "adhesion_drop"):
        assert f"\n{name} " in "\n" + result.stdout
    shown = bench("scenarios", "--show", "C3", timeout=60)
    assert 'mode = "service"' in shown.stdout
