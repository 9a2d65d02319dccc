"""Coverage and the valid-only errors, on a recorded run whose wheels lock.

A low-adhesion patch without wheel-slide protection on the lock-step, written to disk like
``bench run``, analysed by ``bench report``'s code; the coverage is then recounted from the
candump log with cantools alone (not the bench's codec or analysis).
"""

from __future__ import annotations

import json
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from bench.analysis.report import make_report
from bench.codec import Catalogue
from bench.paths import default_dbc_path
from bench.rig.lockstep import run_to_directory
from bench.rig.plan import make_plan
from bench.scenario import load_scenario

#: whole braking stops, judged as the paper and a WSP test judge them (pytest -m acceptance)
pytestmark = pytest.mark.acceptance

SCENARIO = """
name = "patch-no-wsp"
description = "a low-adhesion patch without WSP: the wheels lock on it, turn again after it"
[train]
initial_speed_kmh = 160
load = "full"
[adhesion]
condition = "high"
[[adhesion.zone]]
after_s = 6
until_s = 12
condition = "low"
[driver]
max_duration_s = 30
[[brake]]
at_s = 0
mode = "emergency"
[brake_unit]
wsp = "off"
[gateway]
latency_ms = 100
[gateway.noise]
"AxleSpeed.Omega" = 0.05
"BrakeCylinderPressure.Pressure" = 3.0
"""


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> tuple[Path, dict]:
    folder = tmp_path_factory.mktemp("coverage")
    path = folder / "c1-no-wsp.toml"
    path.write_text(SCENARIO)
    scenario = load_scenario(path)
    catalogue = Catalogue.load()
    plan = make_plan(scenario, str(path), scenario.gateway, catalogue)
    run_dir = folder / "run"
    run_to_directory(plan, catalogue, run_dir, blf=False)
    make_report(run_dir, catalogue)
    return run_dir, json.loads((run_dir / "metrics.json").read_text())


def _log(run_dir: Path, segment: str, db) -> dict[str, list[tuple[float, dict]]]:
    out: dict[str, list[tuple[float, dict]]] = {}
    with can.LogReader(str(run_dir / f"{segment}.log")) as reader:
        for msg in reader:
            try:
                spec = db.get_message_by_frame_id(msg.arbitration_id)
            except KeyError:
                continue
            out.setdefault(spec.name, []).append(
                (msg.timestamp, db.decode_message(msg.arbitration_id, msg.data))
            )
    return out


def test_coverage_and_valid_only_errors_of_a_run_whose_wheels_lock(run) -> None:
    run_dir, metrics = run
    db = cantools.database.load_file(str(default_dbc_path()))
    vehicle, plant = _log(run_dir, "vehicle", db), _log(run_dir, "plant", db)
    start, end = metrics["accuracy_window_s"]
    paper = metrics["accuracy"]["paper"]
    lag = paper["lag_s"]
    # recount: the share of the truth's samples in the window (mu >= 0.01) whose estimate,
    # lag later, was Valid
    counted = scored = 0
    for i in range(1, 5):
        truth = plant[f"GroundTruthAxle{i}"]
        t_truth = np.array([t for t, _ in truth])
        mu = np.array([d["Mu"] for _, d in truth])
        est = vehicle[f"AdhesionEstimate{i}"]
        t_est = np.array([t for t, _ in est])
        valid = np.array([d["Valid"] for _, d in est], dtype=float)
        grid = np.arange(start, end, 0.01)
        keep = np.interp(grid, t_truth, mu) >= 0.01
        flag = np.interp(grid + lag, t_est, valid)
        scored += int(keep.sum())
        counted += int((keep & (flag >= 1.0)).sum())
    assert paper["coverage"] == pytest.approx(counted / scored, abs=0.005)
    # the wheels locked: a good part of the window had no valid estimate, for every method
    for method in ("paper", "kalman", "fixed-lag"):
        acc = metrics["accuracy"][method]
        assert 0.05 < acc["coverage"] < 0.9, method
        every, valid = acc["lag_removed"], acc["valid_only"]
        assert valid["samples"] < every["samples"]
        assert valid["max"] < every["max"], method  # the locked samples are the worst
    report = (run_dir / "report.md").read_text()
    assert "valid only: median / p95 %" in report
    assert (run_dir / "figures" / "lag.png").stat().st_size > 10_000


def test_metrics_name_the_online_method_and_its_published_lag(run) -> None:
    _, metrics = run
    assert metrics["online_method"] == "paper"
    acc = metrics["accuracy"]
    assert acc["paper"]["online"] and not acc["kalman"]["online"]
    assert acc["fixed-lag"]["published_lag_s"] == pytest.approx(0.1)
    lags = sorted(
        p["published_lag_s"] for p in metrics["lag_tradeoff"] if p["method"] == "fixed-lag"
    )
    assert lags == pytest.approx([0.02, 0.05, 0.1, 0.15, 0.2])
