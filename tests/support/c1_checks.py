"""What a finished C1 run directory must hold, wherever the rig ran (``bench run`` on the
host, the compose rig in containers): one set of bounds, so the two cannot drift apart."""

from __future__ import annotations

import json
from pathlib import Path

import can
import pytest

NODES = ("recorder", "gateway", "plant", "brake_unit", "estimator", "driver")


def assert_c1_run(out: Path) -> dict:
    """Outcome, every node's report, the logs, the figures and the paper's metrics within
    the bounds of the host-run tests; returns the metrics."""
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["outcome"]["ok"], manifest["outcome"]
    assert manifest["outcome"]["reason"] == "train stopped"
    for node in NODES:
        assert manifest["nodes"][node]["exit_code"] == 0, (node, manifest["nodes"][node])
        report = json.loads((out / "nodes" / f"{node}.json").read_text())
        assert report["buses_closed"] and report["ticks"] > 100, node
    text = (out / "report.md").read_text()
    table = text.split("## Nodes", 1)[1].split("\n\n", 2)[1].splitlines()
    rows = {line.split("|")[1].strip() for line in table[2:] if line.startswith("|")}
    assert rows == set(NODES), rows
    for figure in ("adhesion", "error", "speeds", "pressures", "utilisation", "lag"):
        assert (out / "figures" / f"{figure}.png").stat().st_size > 10_000, figure
        assert f"figures/{figure}.png" in text, figure
    for segment in ("plant", "vehicle"):
        assert (out / f"{segment}.blf").stat().st_size > 100_000, segment
        frames = sum(1 for _ in can.LogReader(str(out / f"{segment}.log")))
        assert frames > 50_000, (segment, frames)
    metrics = json.loads((out / "metrics.json").read_text())
    paper = metrics["accuracy"]["paper"]["lag_removed"]
    assert paper["p95"] <= 5.0 and paper["median"] <= 4.0, paper
    stop = metrics["stopping"]
    assert stop["stopped"] and 2900 < stop["stopping_distance_m"] < 6000, stop
    assert min(metrics["wsp_cycles"]) > 10, metrics["wsp_cycles"]
    for segment, load in metrics["bus_load"].items():
        assert load["load_measured"] == pytest.approx(load["load_dbc"], abs=0.03), segment
    latency = metrics["gateway_latency"]["plant->vehicle"]
    assert latency["median_ms"] == pytest.approx(100.0, abs=0.5), latency
    return metrics
