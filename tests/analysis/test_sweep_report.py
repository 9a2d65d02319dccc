"""A sweep directory's heat maps, tables and files, from hand-made rows."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from bench.analysis.plotting import plt
from bench.analysis.sweep_figures import error_grid, error_heatmap, utilisation_heatmap
from bench.analysis.sweep_report import sweep_markdown, write_results


def _row(condition: str, latency: float, noise: float, seed: int = 0, p95: float = 4.0) -> dict:
    return {
        "condition": condition,
        "latency_ms": latency,
        "noise_scale": noise,
        "seed": seed,
        "simulated_s": 10.0,
        "stopping_distance_m": 120.4,
        "wsp_cycles": 2.25,
        "paper_median": p95 / 3,
        "paper_p95": p95,
        "wsp": "adaptive",
        "utilisation": 80.0,
        "stop_vs_ideal": 1.2,
        "longest_lock_s": 0.0,
    }


ROWS = [
    _row("C2", 0, 0, p95=2.0),
    _row("C2", 0, 1, p95=4.0),
    _row("C2", 100, 0, p95=6.0),
    _row("C2", 100, 1, p95=8.0),
    _row("C1", 0, 0, p95=12.0),
    {**_row("C1", 100, 1), "paper_median": math.nan, "paper_p95": math.nan},
]
SETTINGS = {"methods": ["paper"], "points": 7, "wall_s": 12.3, "executor": "local", "jobs": 2}


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def test_error_grid_is_noise_by_latency_and_averages_seeds() -> None:
    rows = [*ROWS, _row("C2", 100, 1, seed=1, p95=10.0)]
    grid = error_grid(rows, "C2", "paper_p95", [0, 100], [0, 1])
    assert grid.tolist() == [[2.0, 6.0], [4.0, 9.0]]
    c1 = error_grid(rows, "C1", "paper_p95", [0, 100], [0, 1])
    assert c1[0, 0] == 12.0 and np.isnan(c1[0, 1]) and np.isnan(c1[1, 1])


def test_heatmap_has_a_panel_per_condition_on_one_scale_and_frames_the_paper_bound() -> None:
    fig = error_heatmap(ROWS, "paper", "p95")
    *panels, colorbar = fig.get_axes()
    assert [ax.get_title() for ax in panels] == ["C1", "C2"]
    assert colorbar.get_ylabel() == "%"
    assert {ax.get_images()[0].get_clim() for ax in panels} == {(0.0, 12.0)}
    c1, c2 = panels
    assert [t.get_text() for t in c1.texts] == ["12.0"]  # the NaN cells stay empty
    assert [t.get_text() for t in c2.texts] == ["2.0", "6.0", "4.0", "8.0"]
    assert len(c2.patches) == 2 and not c1.patches  # 2 and 4 % are within 5 %
    assert "framed" in fig.get_suptitle()


def test_median_map_frames_nothing() -> None:
    fig = error_heatmap(ROWS, "paper", "median")
    assert not any(ax.patches for ax in fig.get_axes())
    assert "framed" not in fig.get_suptitle()


def test_utilisation_map_is_on_a_0_to_100_scale_and_frames_the_goal() -> None:
    rows = [
        {**_row("C1", 0, 0), "utilisation": 91.0},
        {**_row("C1", 100, 0), "utilisation": 70.0},
    ]
    fig = utilisation_heatmap(rows)
    panel, _colorbar = fig.get_axes()
    assert panel.get_images()[0].get_clim() == (0.0, 100.0)
    assert [t.get_text() for t in panel.texts] == ["91.0", "70.0"]
    assert len(panel.patches) == 1  # 91 % reaches the goal, 70 % does not
    assert "85 %" in fig.get_suptitle()


def test_markdown_has_a_line_per_point_and_a_dash_for_what_is_missing() -> None:
    rows = [*ROWS, {"condition": "C3", "latency_ms": 0, "noise_scale": 0, "seed": 0, "error": "E"}]
    text = sweep_markdown(rows, SETTINGS, ["figures/paper-p95.png"])
    lines = text.splitlines()
    assert lines[0] == "# Sweep"
    assert lines[2].startswith("7 of 7 lock-step points, 12 s wall (local, 2 workers), 60 s")
    assert "1 failed" in lines[2]
    assert lines[4] == (
        "| condition | WSP | latency ms | noise | seed | paper median % | paper p95 % "
        "| stop m | WSP cycles/axle | utilisation % | stop / ideal | longest lock s |"
    )
    assert lines[6] == "| C2 | adaptive | 0 | 0 | 0 | 0.67 | 2.00 | 120 | 2 | 80.0 | 1.20 | 0.00 |"
    assert "| C1 | adaptive | 100 | 1 | 0 | - | - | 120 | 2 | 80.0 | 1.20 | 0.00 |" in lines
    assert "| C3 | - | 0 | 0 | 0 | - | - | - | - | - | - | - |" in lines
    assert lines[-1] == "![paper-p95](figures/paper-p95.png)"


def test_two_wsps_are_compared_point_by_point(tmp_path: Path) -> None:
    rows = [
        {**_row("C1", 100, 1), "wsp": "classic", "utilisation": 66.0, "longest_lock_s": 0.4},
        {**_row("C1", 100, 1), "wsp": "adaptive", "utilisation": 88.5, "longest_lock_s": 0.1},
    ]
    text = sweep_markdown(rows, SETTINGS, [])
    assert "## WSPs side by side" in text
    assert "| C1 | 100 | 1 | 0 | 88.5 | 66.0 | 0.10 | 0.40 | -22.5 |" in text
    write_results(tmp_path, rows, SETTINGS)
    names = sorted(p.name for p in (tmp_path / "figures").iterdir())
    assert "utilisation-adaptive.png" in names and "utilisation-classic.png" in names


def test_write_results_writes_the_sweep_directory(tmp_path: Path) -> None:
    rows = [*ROWS, {"condition": "C3", "latency_ms": 0, "noise_scale": 0, "seed": 0, "error": "E"}]
    write_results(tmp_path, rows, SETTINGS)
    with (tmp_path / "results.csv").open() as handle:
        table = list(csv.DictReader(handle))
    assert len(table) == 7 and table[-1]["error"] == "E" and table[-1]["paper_p95"] == ""
    data = json.loads((tmp_path / "results.json").read_text())
    assert data["settings"] == SETTINGS and data["points"][5]["paper_p95"] is None
    assert sorted(p.name for p in (tmp_path / "figures").iterdir()) == [
        "paper-median.png",
        "paper-p95.png",
        "utilisation.png",
    ]
    report = (tmp_path / "report.md").read_text()
    assert (
        "![paper-p95](figures/paper-p95.png)\n![paper-median](figures/paper-median.png)" in report
    )
