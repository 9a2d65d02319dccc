"""``estimator-node offline`` and ``replay`` with the fixed-lag method: its lag in the rows,
as the bus carries it in ``AdhesionEstimate.Lag``; flags that do not apply are refused."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from bench.closedloop.frames import vehicle_frames, write_log
from bench.closedloop.rig import ClosedLoop

from ..support.cli import estimator_cli as _cli


@pytest.fixture(scope="module")
def run():
    loop = ClosedLoop("C2", latency=0.1, speed_noise=0.05, pressure_noise=3.0)
    return loop, loop.run(limit=8.0)


def _rows(path: Path) -> list[dict]:
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def test_replay_rows_say_which_time_each_estimate_is_of(tmp_path, catalogue, run) -> None:
    loop, trace = run
    log = tmp_path / "vehicle.log"
    write_log(log, vehicle_frames(catalogue, loop, trace))
    out = tmp_path / "fixed.csv"
    result = _cli(
        "replay",
        str(log),
        "--out",
        str(out),
        "--method",
        "fixed-lag",
        "--lag",
        "0.05",
        "--pressure-delay",
        "0.21",
    )
    assert result.returncode == 0, result.stderr
    rows = _rows(out)
    assert len(rows) > 3.8 * len(trace.t)  # all but the first pressure delay
    for row in rows:
        assert float(row["refers_to"]) == pytest.approx(float(row["time"]) - 0.05, abs=2e-6)
    valid = [r for r in rows if r["valid"] == "1"]
    assert len(valid) > 0.8 * len(rows)  # a full window after 0.1 s, then all of it
    first = min(float(r["time"]) for r in valid)
    assert first - float(rows[0]["time"]) == pytest.approx(0.1, abs=0.021)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--method", "paper", "--lag", "0.05"], "--lag"),
        (["--method", "fixed-lag", "--lag", "0.3"], "at most 0.255"),
        (["--method", "fixed-lag", "--lag", "0"], "--lag"),
        (["--method", "fixed-lag", "--forgetting", "3"], "--forgetting"),
    ],
)
def test_flags_of_another_method_or_a_lag_the_bus_cannot_carry_are_refused(
    tmp_path, args, message
) -> None:
    data = tmp_path / "data.csv"
    data.write_text("time,axle,omega,pressure,load\n0,1,100,0,64000\n")
    result = _cli("offline", "--csv", str(data), "--out", str(tmp_path / "o.csv"), *args)
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    assert message in result.stderr.strip().splitlines()[-1]
    assert not (tmp_path / "o.csv").exists()
