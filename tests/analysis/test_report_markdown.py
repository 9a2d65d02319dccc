"""report.md of a run, from a hand-made metrics dict, and the formatting it shares with the
sweep report."""

from __future__ import annotations

from pathlib import Path

from bench.analysis.formatting import fmt, markdown_table
from bench.analysis.logs import RunData
from bench.analysis.report import run_markdown


def test_fmt_gives_digits_to_floats_and_a_dash_to_nothing() -> None:
    assert fmt(1.23456) == "1.23"
    assert fmt(2.0, 1, " s") == "2.0 s"
    assert fmt(7, 3, " ms") == "7 ms"  # counts stay whole
    assert fmt(None, 1, " s") == "-"


def test_markdown_table() -> None:
    assert markdown_table(["a", "b"], [["1", "2"], ["3", "4"]]) == [
        "| a | b |",
        "| --- | --- |",
        "| 1 | 2 |",
        "| 3 | 4 |",
    ]


def _stats(median: float) -> dict:
    return {"median": median, "p95": 2 * median, "max": 3 * median, "rmse": 0.001, "samples": 9}


RESULT = {
    "accuracy": {
        "paper": {
            "lag_s": 0.14,
            "lag_source": "cross-correlation",
            "raw": _stats(3.0),
            "lag_removed": _stats(0.5),
            "per_axle": [_stats(0.1 * i) for i in range(1, 5)],
            "valid_only": _stats(0.4),
            "coverage": 0.987,
            "published_lag_s": 0.0,
            "online": True,
        }
    },
    "lag_tradeoff": [
        {
            "method": "fixed-lag",
            "published_lag_s": 0.05,
            "lag_behind_truth_s": 0.155,
            "median": 0.9,
            "p95": 2.5,
            "coverage": 0.98,
        }
    ],
    "accuracy_window_s": [3.0, 14.5],
    "stopping": {"speed_at_command_kmh": 80.0, "stopping_distance_m": 120.25},
    "wsp_cycles": [0, 13, 0, 0],
    "bus_load": {
        "plant": {"frames": 100, "frames_per_s": 50.4, "load_measured": 0.1, "load_dbc": 0.12}
    },
    "gateway_latency": {},
    "nodes": {
        "plant": {
            "ticks": 1000,
            "overruns": 0,
            "lateness_p99_ms": None,
            "rx_accepted": 10,
            "rx_rejected": 0,
        }
    },
    "faults": {
        "events": [{"scenario_time_s": 8.0, "node": "estimator", "what": "exited: -9"}],
    },
    "figures": ["figures/adhesion.png"],
}
MANIFEST = {
    "scenario": {"name": "tiny", "description": "made up"},
    "outcome": {"ok": True, "reason": "train stopped"},
    "gateway": {"latency_s": 0.1, "noise": [["AxleSpeed", 0.5]], "noise_scale": 1.0},
}


def test_run_markdown_sections_and_tables() -> None:
    text = run_markdown(RunData(Path("unused"), MANIFEST, {}, {}), RESULT)
    lines = text.splitlines()
    assert [line for line in lines if line.startswith("#")] == [
        "# Bench run: tiny",
        "## Accuracy (design.md section 5)",
        "## Braking",
        "## Bus",
        "## Nodes",
        "## Faults",
        "## Figures",
    ]
    assert "* gateway: 100 ms each way, noise {'AxleSpeed': 0.5}, scale 1.0" in lines
    assert "| paper (online) | 0 ms | no | 3.00 | 6.00 | 9.0 | 0.0010 | 9 |  |  |" in lines
    assert (
        "| paper (online) | 0 ms | yes (140 ms, cross-correlation) | 0.50 | 1.00 | 1.5 | 0.0010 "
        "| 9 | 0.40 / 0.80 | 98.7 % |" in lines
    )
    assert "| fixed-lag | 50 ms | 155 ms | 0.90 | 2.50 | 98.0 % |" in lines
    assert "| paper | 0.10 / 0.20 | 0.20 / 0.40 | 0.30 / 0.60 | 0.40 / 0.80 |" in lines
    assert "Window: 11.5 s, from 2 s after the brake command" in text
    assert "* stopping distance: 120.2 m in -" in lines
    assert "| plant | 100 | 50 | 10.0 % | 12.0 % |" in lines
    assert "| plant | 1000 | 0 | - | 10 | 0 |" in lines
    assert "| 8.0 | estimator | exited | None | - | - |" in lines
    assert text.endswith("## Figures\n\n![adhesion](figures/adhesion.png)\n\n")


def test_run_markdown_without_accuracy_says_so() -> None:
    text = run_markdown(RunData(Path("unused"), MANIFEST, {}, {}), {"accuracy": None})
    assert "No accuracy: the run has no braking phase with ground truth and estimates." in text
    assert "| method |" not in text
