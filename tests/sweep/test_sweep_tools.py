"""``bench sweep`` and its executors: determinism, a dask.distributed LocalCluster, the
files it writes and the errors it gives."""

from __future__ import annotations

import csv
import json
import math
import socket
from pathlib import Path

import pytest

from bench.sweep import Point, run_point, run_points

from ..support.cli import bench

SMOKE = (Point("smoke", 0, 0), Point("smoke", 100, 1))


def _without_timing(row: dict) -> dict:
    """The row without its wall times, NaN (a measure the point has none of) as None so that
    two rows compare equal when their NaNs came from different processes."""
    return {
        k: None if isinstance(v, float) and math.isnan(v) else v
        for k, v in row.items()
        if k not in ("wall_s", "analysis_s")
    }


@pytest.fixture(scope="module")
def local_rows() -> list[dict]:
    return run_points(SMOKE, jobs=2)


@pytest.mark.acceptance
def test_a_point_is_deterministic(local_rows) -> None:
    again = run_point(SMOKE[1])
    assert _without_timing(again) == _without_timing(local_rows[1])


@pytest.mark.acceptance
def test_the_impairment_reaches_the_estimate(local_rows) -> None:
    quiet, impaired = local_rows
    assert quiet["stopped"] and impaired["stopped"]
    assert quiet["paper_p95"] < impaired["paper_p95"]  # the noise shows in the error
    assert quiet["kalman_p95"] < impaired["kalman_p95"]
    assert quiet["fixed-lag_p95"] < impaired["fixed-lag_p95"]
    for row in local_rows:
        assert row["paper_finite"] and row["kalman_finite"] and row["fixed-lag_finite"]
        assert row["fixed-lag_published_lag_s"] == pytest.approx(0.1)
        assert 0.0 < row["fixed-lag_coverage"] <= 1.0
        # the accuracy against lag: the fixed-lag method at each lag, further behind the
        # truth the longer its lag
        behind = [row[f"fixed-lag@{ms}_lag_behind_truth_s"] for ms in (20, 50, 100, 150, 200)]
        assert behind == sorted(behind) and behind[-1] - behind[0] > 0.15


@pytest.mark.dask
@pytest.mark.timeout(300)
def test_dask_local_cluster_gives_the_local_results(local_rows) -> None:
    import distributed  # the [dask] extra, which the dask lane installs

    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        rows = run_points(SMOKE, executor="dask", scheduler=cluster.scheduler_address)
    assert [_without_timing(r) for r in rows] == [_without_timing(r) for r in local_rows]


@pytest.mark.acceptance
@pytest.mark.timeout(600)
def test_bench_sweep_writes_csv_json_heat_maps_and_report(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    result = bench(
        "sweep",
        "--latency",
        "0,100ms",
        "--noise",
        "0,2",
        "--conditions",
        "smoke",
        "--jobs",
        "2",
        "--out",
        str(out),
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert "4 points" in result.stdout
    with (out / "results.csv").open() as handle:
        table = list(csv.DictReader(handle))
    assert [(float(r["latency_ms"]), float(r["noise_scale"])) for r in table] == [
        (0, 0),
        (0, 2),
        (100, 0),
        (100, 2),
    ]
    data = json.loads((out / "results.json").read_text())
    assert data["settings"]["points"] == 4 and len(data["points"]) == 4
    for row, saved in zip(data["points"], table, strict=True):
        assert float(saved["paper_p95"]) == pytest.approx(row["paper_p95"])
    report = (out / "report.md").read_text()
    assert (out / "figures" / "lag.png").stat().st_size > 10_000
    assert "The fixed-lag method's p95 is below the paper's method's at" in report
    for method in ("paper", "kalman", "fixed-lag"):
        for stat in ("p95", "median"):
            figure = out / "figures" / f"{method}-{stat}.png"
            assert figure.stat().st_size > 10_000
            assert f"figures/{method}-{stat}.png" in report
    assert report.count("| smoke |") == 4


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--latency", "100"], "give a unit"),
        (["--latency", "0,-5ms"], "latency must be >= 0"),
        (["--noise", "one"], "expected numbers"),
        (["--conditions", "C9"], "C9"),
        (["--methods", "magic"], "unknown magic"),
        (["--lags", "300ms"], "at most 255 ms"),
        (["--lags", "0,100ms"], "above 0"),
        (["--seeds", "0"], "--seeds must be >= 1"),
        (["--executor", "dask"], "needs --scheduler"),
    ],
)
def test_bad_sweep_options_are_one_clear_error(tmp_path: Path, args, message) -> None:
    result = bench("sweep", *args, "--out", str(tmp_path / "never"), timeout=60)
    assert result.returncode == 2, result.stderr
    assert message in result.stderr
    assert "Traceback" not in result.stderr
    assert not (tmp_path / "never").exists()


@pytest.mark.dask
@pytest.mark.timeout(120)
def test_unreachable_scheduler_is_a_clear_error(tmp_path: Path) -> None:
    result = bench(
        "sweep",
        "--conditions",
        "smoke",
        "--latency",
        "0ms",
        "--noise",
        "0",
        "--executor",
        "dask",
        "--scheduler",
        f"tcp://127.0.0.1:{_free_port()}",
        "--connect-timeout",
        "2",
        "--out",
        str(tmp_path / "never"),
        timeout=90,
    )
    assert result.returncode == 2, result.stderr[-2000:]
    assert "cannot reach the dask scheduler" in result.stderr
    assert "Traceback" not in result.stderr
