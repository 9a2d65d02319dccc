"""Every benchmark runs: each script of ``benchmarks/`` in its ``--quick`` form, as a user
runs it (a child process from the repository's root), exits 0 and prints its JSON with the
figures it exists to give. Function, never speed: no timing is judged here (the targets
are in the scripts' output, beside the figures). CI's benchmarks lane: ``pytest -m
benchmark``, one test at a time (some of the scripts run node processes in real time).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys

import pytest

from .conftest import REPO

#: the longest a quick form may take before it counts as hung (the slowest, monitor.py's
#: two real-time runs, takes well under a minute); a stop-gap, not a judgement of speed
TIMEOUT_S = 240

pytestmark = [pytest.mark.benchmark, pytest.mark.timeout(TIMEOUT_S + 60)]


def run_quick(script: str, *extra: str) -> object:
    """``python benchmarks/<script>.py --quick [extra]``: its exit status must be 0 and its
    standard output JSON, which is returned."""
    proc = subprocess.Popen(
        [sys.executable, f"benchmarks/{script}.py", "--quick", *extra],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        out, err = proc.communicate(timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        pytest.fail(f"{script}.py --quick still running after {TIMEOUT_S} s:\n{err[-3000:]}")
    assert proc.returncode == 0, f"{script}.py --quick exit {proc.returncode}:\n{err[-3000:]}"
    try:
        return json.loads(out)
    except json.JSONDecodeError as exc:
        pytest.fail(f"{script}.py --quick printed no JSON ({exc}):\n{out[-2000:]}")


def figure(value: object) -> float:
    """A measured figure: a finite number."""
    assert isinstance(value, int | float) and not isinstance(value, bool), value
    assert math.isfinite(value), value
    return float(value)


def test_accuracy() -> None:
    rows = run_quick("accuracy")
    assert [row["condition"] for row in rows] == ["C2"]
    (row,) = rows
    assert figure(row["stop_m"]) > 0
    for method in ("paper", "kalman", "fixed-lag"):
        for key in ("median", "p95", "max", "rmse"):
            figure(row[method]["lag_removed"][key])


def test_available() -> None:
    rows = run_quick("available")
    assert sorted((row["condition"], row["wsp"]) for row in rows) == [
        ("C2", "adaptive"),
        ("C2", "classic"),
    ]
    for row in rows:
        assert {"median", "p95", "max", "coverage", "slides", "cost_us"} <= set(row)
        assert 0.0 <= figure(row["coverage"]) <= 1.0
        figure(row["cost_us"])


def test_estimator() -> None:
    result = run_quick("estimator")
    for table in ("update_us_per_sample", "bank_us_per_sample"):
        assert set(result[table]) == {"paper", "kalman", "fixed-lag"}
        for cost in result[table].values():
            assert figure(cost) > 0
    replay = result["replay"]
    assert replay["frames"] > 0 and replay["accepted"] == replay["frames"]
    assert replay["estimates"] > 0
    figure(replay["frames_per_s"])


def test_lockstep() -> None:
    result = run_quick("lockstep")
    assert result["scenario"] == "smoke"
    assert result["outcome"] == "train stopped"
    assert figure(result["simulated_s"]) > 0
    figure(result["speed_factor"])
    assert {"plant", "brake_unit", "estimator", "gateway", "driver"} <= set(
        result["us_per_simulated_ms"]
    )


def test_monitor() -> None:
    """The quick form runs without the browser (the page's own figures are the real-time
    lane's page tests' and the full benchmark's)."""
    result = run_quick("monitor")
    assert result["browser"] is False
    assert set(result["exit_status"]) == {"without", "with"}
    figure(result["monitor_cpu_s"])
    figure(result["monitor_cpu_per_simulated_s"])
    for case in ("without", "with"):
        figure(result["worst_overruns_pct"][case])
        figure(result["worst_lateness_p99_ms"][case])
        assert figure(result["runs"][case]["simulated_s"]) > 0
    assert "monitor" in result["runs"]["with"]["nodes"]
    assert "monitor" not in result["runs"]["without"]["nodes"]


def test_plant() -> None:
    result = run_quick("plant")
    for scenario in ("C1", "C2"):
        cost = result[f"step_cost_{scenario}"]
        for key in (
            "physics_us_per_step",
            "node_us_per_step",
            "node_us_per_step_called_every_10ms",
            "realtime_factor_physics",
            "realtime_factor_node",
            "realtime_factor_node_called_every_10ms",
        ):
            assert figure(cost[key]) > 0
    assert result["plant_ticks"] > 0
    for key in ("p50_ms", "p99_ms", "max_ms"):
        figure(result["plant_lateness"][key])
    assert result["other_nodes"] == ["BrakeUnit", "Estimator", "Driver"]


def test_realtime() -> None:
    result = run_quick("realtime")
    assert list(result["cases"]) == ["alone"]
    alone = result["cases"]["alone"]
    assert isinstance(alone["exit_status"], int)
    assert figure(alone["simulated_s"]) > 0
    figure(alone["worst_overruns_pct"])
    figure(alone["worst_lateness_p99_ms"])
    assert {"plant", "brake_unit", "estimator", "gateway", "driver"} <= set(alone["nodes"])
    assert set(alone["gateway_latency"]) == {"plant->vehicle", "vehicle->plant"}
    for direction in alone["gateway_latency"].values():
        figure(direction["p99_ms"])
    assert set(alone["meets_targets"]) == {"overruns", "lateness", "latency", "deadline_nodes_cpu"}
    # each deadline node's CPU is its own (not lumped under the command they share)
    for node in ("plant", "brake_unit", "estimator", "gateway", "driver"):
        assert figure(alone["nodes"][node]["cpu_s"]) > 0, node
        # its runner's share of it, and its wakes (each a tick or a timed event)
        assert 0 < figure(alone["nodes"][node]["running_cpu_s"]) < alone["nodes"][node]["cpu_s"]
        assert alone["nodes"][node]["wakes"] > 0, node
    assert 0 < figure(alone["deadline_nodes_cpu"]) < 2.0  # cores, on 2 of them
    assert 0 < figure(alone["deadline_nodes_running_cpu"]) < alone["deadline_nodes_cpu"]
    assert 0 < figure(alone["wake_floor_cpu"]) <= figure(alone["deadline_nodes_cpu"])
    assert figure(result["wake_cost_us"]) > 0


def test_receive() -> None:
    result = run_quick("receive")
    read = result["read"]
    assert read["recv_frames"] > 0 and read["read_nowait_frames"] > 0
    for key in ("recv_us", "read_nowait_us", "flood_frames_per_s"):
        assert figure(read[key]) > 0
    secoc = result["secoc"]
    for key in ("cmac_us", "sign_frame_us", "reject_forgery_us"):
        assert figure(secoc[key]) > 0
    assert secoc["forgeries_rejected"] == 900  # every forgery of the quick form's 1000 frames


def test_runtime() -> None:
    result = run_quick("runtime")
    assert set(result["lateness_1khz"]) == {"Plant", "BrakeUnit"}
    assert set(result["lateness_200hz"]) == {"Estimator", "Driver"}
    for lateness in (*result["lateness_1khz"].values(), *result["lateness_200hz"].values()):
        assert lateness["n"] > 0
        figure(lateness["p99_ms"])
    assert result["period_10ms"]["frames"] > 0
    figure(result["period_10ms"]["mean_interval_ms"])
    figure(result["period_10ms"]["error"]["p99_ms"])
    assert figure(result["codec"]["encode_decode_us_per_frame"]) > 0


def test_sweep() -> None:
    """Two points of the quick subset (the whole subset takes minutes: ``--quick`` alone)."""
    result = run_quick("sweep", "--points", "2")
    assert result["kind"] == "quick"
    assert (result["points"], result["points_of"]) == (2, 24)
    assert result["failed_points"] == []
    assert result["meets_target"] is None  # the target is the whole subset's
    assert figure(result["wall_s"]) > 0
    assert figure(result["simulated_s"]) > 0
    figure(result["speed_factor_aggregate"])
    assert figure(result["point_simulation_s_mean"]) > 0
    assert figure(result["point_analysis_s_mean"]) > 0
    assert isinstance(result["analysis_below_simulation"], bool)


def test_wsp() -> None:
    rows = run_quick("wsp")["runs"]
    assert sorted((r["condition"], r["latency_s"], r["wsp"]) for r in rows) == [
        ("C2", 0.1, "adaptive"),
        ("C2", 0.1, "classic"),
    ]
    for row in rows:
        assert figure(row["utilisation"]) > 0
        assert figure(row["stop_m"]) > 0
        assert figure(row["ideal_m"]) > 0
        assert len(row["vents"]) == len(row["utilisation_axles"]) == 4


def test_run() -> None:
    """One warm ``bench run --lockstep`` of the quick scenario, timed as a command."""
    result = run_quick("run")
    assert result["scenario"] == "quick"
    (run,) = result["warm"]
    assert figure(run["wall_s"]) > figure(run["simulation_s"]) > 0
    assert figure(run["simulated_s"]) > 0
    assert result["cold"] is None and result["meets_goal_warm"] is None
