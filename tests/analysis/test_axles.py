"""The analysis takes a run's axle count from the run (its manifest, the plan's vehicle),
not from a constant: a whole train comes with more of them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bench.analysis.evaluate import evaluate, wsp_cycles
from bench.analysis.logs import load_run
from bench.codec import Catalogue
from bench.rig.lockstep import run_to_directory
from bench.rig.plan import make_plan
from bench.scenario import load_scenario


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    catalogue = Catalogue.load()
    scenario = load_scenario("smoke")
    plan = make_plan(scenario, "smoke", scenario.gateway, catalogue)
    out = tmp_path_factory.mktemp("axles") / "run"
    run_to_directory(plan, catalogue, out, blf=False)
    return out


def _with_manifest(run_dir: Path, tmp_path: Path, **change: object) -> Path:
    """A copy of the run's logs with its manifest changed (None: the key removed)."""
    copy = tmp_path / "run"
    copy.mkdir()
    for name in ("plant.log", "vehicle.log"):
        (copy / name).write_bytes((run_dir / name).read_bytes())
    manifest = json.loads((run_dir / "manifest.json").read_text())
    for key, value in change.items():
        if value is None:
            manifest.pop(key, None)
        else:
            manifest[key] = value
    (copy / "manifest.json").write_text(json.dumps(manifest))
    return copy


def test_the_manifest_states_the_vehicles_axles(run_dir: Path, catalogue: Catalogue) -> None:
    manifest = json.loads((run_dir / "manifest.json").read_text())
    assert manifest["axles"] == 4  # the default car
    run = load_run(run_dir, catalogue)
    assert run.axles == 4
    metrics = evaluate(run, catalogue)
    assert len(metrics["accuracy"]["paper"]["per_axle"]) == 4


def test_an_older_manifest_counts_the_axles_with_ground_truth(
    run_dir: Path, tmp_path: Path, catalogue: Catalogue
) -> None:
    assert load_run(_with_manifest(run_dir, tmp_path, axles=None), catalogue).axles == 4


def test_the_per_axle_results_follow_the_count(
    run_dir: Path, tmp_path: Path, catalogue: Catalogue
) -> None:
    """A run of two axles (here: the same logs, the manifest saying two) is judged on two."""
    run = load_run(_with_manifest(run_dir, tmp_path, axles=2), catalogue)
    assert run.axles == 2
    metrics = evaluate(run, catalogue)
    assert len(metrics["accuracy"]["paper"]["per_axle"]) == 2
    assert len(wsp_cycles(run)) == 2
    assert len(metrics["wsp"]["utilisation"]["axles"]) == 2
