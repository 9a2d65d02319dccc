"""Replay of recorded logs (every format python-can reads) and the measurement CSV mode."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import pytest

from bench.codec import Catalogue
from estimator_node.bank import EstimatorBank
from estimator_node.node import (
    apply_frame,
    assumptions_from_vehicle,
    make_estimator_factory,
    sensor_codes,
)
from estimator_node.replay import InputError, offline_csv, read_measurements, replay_log

from ..conftest import REPO
from ..support.closed_loop import ClosedLoop
from ..support.frames import vehicle_frames, write_log


@pytest.fixture(scope="module")
def run():
    loop = ClosedLoop("C2", latency=0.1, speed_noise=0.05, pressure_noise=3.0)
    trace = loop.run(limit=12.0)
    return loop, trace


def bank_for(loop) -> EstimatorBank:
    assumptions = assumptions_from_vehicle(loop.vehicle)
    return EstimatorBank(
        make_estimator_factory("paper", assumptions), assumptions, pressure_delay_s=0.21
    )


def direct(catalogue, loop, trace):
    """The node's own path: decode nothing, just the bank on the same frames."""
    from bench.codec import Receiver

    bank = bank_for(loop)
    receiver = Receiver(catalogue)
    rows = []
    for t, frame_id, data in vehicle_frames(catalogue, loop, trace):
        frame = receiver.decode(frame_id, data, t)
        est = apply_frame(bank, frame, sensor_codes(catalogue)) if frame else None
        if est is not None:
            rows.append((est.axle + 1, est.mu))
    return rows


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf", ".csv"])
def test_replay_of_each_log_format_equals_the_online_path(
    tmp_path: Path, catalogue: Catalogue, run, suffix: str
) -> None:
    loop, trace = run
    path = tmp_path / f"vehicle{suffix}"
    written = write_log(path, vehicle_frames(catalogue, loop, trace))
    rows, receiver = replay_log(path, catalogue, bank_for(loop))
    assert receiver.received == written and receiver.rejected_total == 0
    expected = direct(catalogue, loop, trace)
    assert len(rows) == len(expected)
    tolerance = 1e-4 if suffix in (".asc",) else 1e-9  # .asc keeps time stamps to 1 us
    for row, (axle, mu) in zip(rows, expected, strict=True):
        assert row.axle == axle
        assert row.mu_hat == pytest.approx(mu, abs=tolerance)
    # C2: the estimate settles on the true adhesion coefficient
    late = [r.mu_hat for r in rows if r.time > 8.0 and r.axle == 1]
    true_mu = [m[0] for t, m in zip(trace.t, trace.mu, strict=True) if t > 8.0]
    assert sum(late) / len(late) == pytest.approx(sum(true_mu) / len(true_mu), rel=0.02)


def test_replay_survives_corrupt_frames_and_counts_them(tmp_path, catalogue, run) -> None:
    loop, trace = run
    frames = list(vehicle_frames(catalogue, loop, trace))
    broken = []
    for i, (t, frame_id, data) in enumerate(frames):
        if i % 50 == 0:
            data = bytes([data[0] ^ 0x55]) + data[1:]  # CRC failure
        if i % 97 == 0:
            frame_id = 0x6FF  # unknown identifier
        broken.append((t, frame_id, data))
    path = tmp_path / "broken.log"
    write_log(path, broken)
    rows, receiver = replay_log(path, catalogue, bank_for(loop))
    assert receiver.rejected_total > 0.02 * len(frames)
    assert receiver.accepted + receiver.rejected_total + receiver.ignored == len(frames)
    assert rows and all(abs(r.mu_hat) < 1.0 for r in rows)


def write_measurements(path: Path, loop, trace) -> None:
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["time", "axle", "omega", "pressure", "load"])
        for k, t in enumerate(trace.t):
            for i in range(loop.vehicle.axles):
                writer.writerow([t, i + 1, trace.omega[k][i], trace.pressure_rx[k][i], loop.mass])


def test_offline_csv_estimates_the_adhesion(tmp_path, run) -> None:
    loop, trace = run
    path = tmp_path / "data.csv"
    write_measurements(path, loop, trace)
    bank = bank_for(loop)
    bank.fixed_delay = 0.0
    rows = offline_csv(path, bank)
    assert len(rows) == len(trace.t) * 4
    late = [r.mu_hat for r in rows if r.time > 8.0 and r.axle == 2]
    true_mu = [m[1] for t, m in zip(trace.t, trace.mu, strict=True) if t > 8.0]
    assert sum(late) / len(late) == pytest.approx(sum(true_mu) / len(true_mu), rel=0.05)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("time,axle,omega\n0,1,2\n", "missing column(s) pressure, load"),
        ("time,axle,omega,pressure,load\n0,1,x,0,64000\n", ":2: not a number"),
        ("time,axle,omega,pressure,load\n0,0,1,0,64000\n", "axle must be 1, 2"),
        ("time,axle,omega,pressure,load\n0,1,nan,0,64000\n", "non-finite"),
    ],
)
def test_bad_measurement_csv_is_a_clear_error(tmp_path, content, message) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(content)
    with pytest.raises(InputError, match=message.replace("(", r"\(").replace(")", r"\)")):
        list(read_measurements(path))


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "estimator_node", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_cli_replay_and_offline(tmp_path, catalogue, run) -> None:
    loop, trace = run
    log = tmp_path / "vehicle.log"
    write_log(log, vehicle_frames(catalogue, loop, trace))
    out = tmp_path / "estimates.csv"
    result = _cli("replay", str(log), "--out", str(out), "--pressure-delay", "0.21")
    assert result.returncode == 0, result.stderr
    lines = out.read_text().splitlines()
    assert lines[0] == "time,axle,mu_hat,F_hat,valid,refers_to,observable"
    rows, _ = replay_log(log, catalogue, bank_for(loop))
    assert len(lines) - 1 == len(rows) > 3.9 * len(trace.t)
    data = tmp_path / "data.csv"
    write_measurements(data, loop, trace)
    result = _cli("offline", "--csv", str(data), "--out", str(out), "--method", "kalman")
    assert result.returncode == 0, result.stderr
    assert len(out.read_text().splitlines()) - 1 == 4 * len(trace.t)


@pytest.mark.parametrize(
    "args",
    [
        ["replay", "/nonexistent.blf", "--out", "/tmp/x.csv"],
        ["offline", "--csv", "/nonexistent.csv", "--out", "/tmp/x.csv"],
        ["replay", "x.log", "--out", "y.csv", "--method", "kalman", "--forgetting", "3"],
        ["replay", "x.log", "--out", "y.csv", "--pressure-delay", "soon"],
    ],
)
def test_cli_offline_errors_are_one_line(args) -> None:
    result = _cli(*args)
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    last = result.stderr.strip().splitlines()[-1]  # argparse prints its usage above
    assert "error" in last
