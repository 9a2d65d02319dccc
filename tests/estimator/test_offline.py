"""Replay of recorded logs (every format python-can reads) and the measurement CSV mode."""

from __future__ import annotations

import csv
from dataclasses import astuple
from pathlib import Path

import can
import numpy as np
import pytest

from bench.closedloop.frames import vehicle_frames, write_log
from bench.closedloop.rig import ClosedLoop
from bench.codec import Catalogue
from estimator_node.bank import EstimatorBank
from estimator_node.node import (
    apply_frame,
    assumptions_from_vehicle,
    make_estimator_factory,
    sensor_codes,
)
from estimator_node.replay import (
    CSV_COLUMNS,
    InputError,
    Report,
    offline_csv,
    read_measurements,
    replay_log,
)

from ..conftest import REPO
from ..support.cli import estimator_cli as _cli


@pytest.fixture(scope="module")
def run():
    loop = ClosedLoop("C2", latency=0.1, speed_noise=0.05, pressure_noise=3.0)
    trace = loop.run(limit=12.0)
    return loop, trace


def bank_for(loop) -> EstimatorBank:
    assumptions = assumptions_from_vehicle(loop.vehicle, sample_s=loop.sample_s)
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
        ("time,axle,omega,pressure,load\n0,nan,1,0,64000\n", "axle must be 1, 2"),
    ],
)
def test_bad_measurement_csv_is_a_clear_error(tmp_path, content, message) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(content)
    with pytest.raises(InputError, match=message.replace("(", r"\(").replace(")", r"\)")):
        list(read_measurements(path))


def test_cli_replay_and_offline(tmp_path, catalogue, run) -> None:
    loop, trace = run
    log = tmp_path / "vehicle.log"
    write_log(log, vehicle_frames(catalogue, loop, trace))
    out = tmp_path / "estimates.csv"
    result = _cli("replay", str(log), "--out", str(out), "--pressure-delay", "0.21")
    assert result.returncode == 0, result.stderr
    lines = out.read_text().splitlines()
    assert lines[0] == (
        "time,axle,mu_hat,F_hat,valid,refers_to,observable,mu_available,available_valid"
    )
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


# -- bad input is taken as the bus takes it: counted rejections, or a clear error ----------


def _rows(path: Path) -> list[list[str]]:
    with path.open(newline="") as handle:
        return list(csv.reader(handle))


def _write(path: Path, rows: list[list]) -> None:
    with path.open("w", newline="") as handle:
        csv.writer(handle).writerows(rows)


def test_offline_rejects_bad_rows_by_reason_and_they_change_nothing(tmp_path, run) -> None:
    """Rows with a value outside the DBC's range, NaN, or a time that goes backwards for
    their axle are rejected whole and counted by reason, with the first line of each; the
    estimates are those of the file without them."""
    loop, trace = run
    clean = tmp_path / "clean.csv"
    write_measurements(clean, loop, trace)
    rows = _rows(clean)
    t = float(rows[801][0])  # a row of axle 1, well into the run
    bad_rows = [
        [t + 0.001, 1, -1.0, 300.0, loop.mass],  # omega below 0
        [t + 0.002, 2, 1e9, 300.0, loop.mass],  # omega far above 300 rad/s
        [t + 0.003, 3, 100.0, -2.0, loop.mass],  # negative pressure
        [t + 0.004, 4, 100.0, 1200.0, loop.mass],  # above 1000 kPa
        [t + 0.005, 1, 100.0, "nan", loop.mass],
        [t + 0.006, 2, 100.0, 300.0, 500.0],  # a car of 500 kg
        [t - 1.0, 3, 100.0, 300.0, loop.mass],  # axle 3 goes back in time
        [t, 1, 100.0, 300.0, loop.mass],  # axle 1 at a time it already had
    ]
    bad = tmp_path / "bad.csv"
    _write(bad, [*rows[:802], *bad_rows, *rows[802:]])
    report = Report()
    estimates = offline_csv(bad, bank_for_csv(loop), report=report)
    assert report.read == len(rows) - 1 + len(bad_rows)
    assert report.rejected == {
        "omega_out_of_range [0, 300]": 2,
        "pressure_out_of_range [0, 1000]": 2,
        "non_finite": 1,
        "load_out_of_range [10000, 120000]": 1,
        "time_backwards": 1,
        "repeated_time": 1,
    }
    assert report.first_line["omega_out_of_range [0, 300]"] == 803
    assert report.first_line["repeated_time"] == 810
    # field by field, NaN (no available adhesion yet) equal to NaN
    clean_estimates = offline_csv(clean, bank_for_csv(loop))
    np.testing.assert_equal([astuple(r) for r in estimates], [astuple(r) for r in clean_estimates])


def bank_for_csv(loop) -> EstimatorBank:
    bank = bank_for(loop)
    bank.fixed_delay = 0.0
    return bank


def test_cli_offline_reports_the_rejections(tmp_path, run) -> None:
    loop, trace = run
    data = tmp_path / "data.csv"
    write_measurements(data, loop, trace)
    rows = _rows(data)
    _write(data, [*rows[:3], [rows[2][0], 2, 10.0, -5.0, loop.mass], *rows[3:]])
    result = _cli("offline", "--csv", str(data), "--out", str(tmp_path / "e.csv"))
    assert result.returncode == 0, result.stderr
    line = result.stdout.strip().splitlines()[-1]
    assert line.startswith(f"{4 * len(trace.t)} estimates from {len(rows)} rows")
    assert (
        f"({len(rows) - 1} accepted, 1 rejected: 1 pressure_out_of_range [0, 1000] "
        "(first at line 4))"
    ) in line
    assert "pressure delay 0.000 s (given, 0.000 s)" in line


def test_the_ranges_are_the_dbcs(tmp_path, run) -> None:
    """A catalogue whose pressure range ends at 200 kPa rejects what the bench's takes."""
    loop, trace = run
    dbc = tmp_path / "narrow.dbc"
    text = (REPO / "dbc" / "bench.dbc").read_text()
    dbc.write_text(
        text.replace(
            '(0.1,0) [0|1000] "kPa" Plant,Estimator', '(0.1,0) [0|200] "kPa" Plant,Estimator'
        )
    )
    data = tmp_path / "data.csv"
    write_measurements(data, loop, trace)
    high = sum(p > 200.0 for row in trace.pressure_rx for p in row)
    assert high > 100
    result = _cli(
        "offline", "--csv", str(data), "--out", str(tmp_path / "e.csv"), "--dbc", str(dbc)
    )
    assert result.returncode == 0, result.stderr
    assert f"{high} pressure_out_of_range [0, 200]" in result.stdout


def test_nothing_usable_is_an_error(tmp_path) -> None:
    data = tmp_path / "data.csv"
    _write(data, [list(CSV_COLUMNS), [0.0, 1, 100.0, -1.0, 60000], [0.01, 1, 100.0, -1.0, 60000]])
    result = _cli("offline", "--csv", str(data), "--out", str(tmp_path / "e.csv"))
    assert result.returncode == 2
    assert result.stderr.strip().splitlines()[-1] == (
        f"error: {data}: no usable row (2 read, 2 rejected: 2 pressure_out_of_range "
        "[0, 1000] (first at line 2))"
    )


def test_replay_rejects_frames_whose_time_goes_backwards(tmp_path, catalogue, run) -> None:
    """A frame stamped before the previous one of its message is rejected and counted;
    the bus would never deliver it."""
    loop, trace = run
    frames = list(vehicle_frames(catalogue, loop, trace))
    moved = 0
    for i in range(1000, len(frames), 500):
        t, frame_id, data = frames[i]
        frames[i] = (t - 0.5, frame_id, data)
        moved += 1
    log = tmp_path / "back.log"
    write_log(log, frames)
    report = Report()
    replay_log(log, catalogue, bank_for(loop), report=report)
    assert report.rejected == {"time_backwards": moved}
    result = _cli("replay", str(log), "--out", str(tmp_path / "e.csv"), "--pressure-delay", "0.21")
    assert result.returncode == 0, result.stderr
    assert f"{moved} time_backwards" in result.stdout.splitlines()[-1]


@pytest.fixture(scope="module")
def blf(tmp_path_factory, catalogue, run) -> tuple[Path, int, bytes]:
    """A BLF of the run (about four containers) and the bytes a killed logger leaves."""
    loop, trace = run
    path = tmp_path_factory.mktemp("blf") / "vehicle.blf"
    frames = list(vehicle_frames(catalogue, loop, trace))
    writer = can.BLFWriter(str(path))
    for t, frame_id, data in frames:
        writer.on_message_received(
            can.Message(timestamp=t, arbitration_id=frame_id, data=data, is_extended_id=False)
        )
    writer.file.flush()
    killed = path.read_bytes()  # what is on disk before stop() writes the final header
    writer.stop()
    return path, len(frames), killed


@pytest.mark.parametrize("cut", [0.01, 0.1, 0.3])
def test_replay_of_a_truncated_blf_says_so(tmp_path, blf, cut: float) -> None:
    path, written, _ = blf
    data = path.read_bytes()
    short = tmp_path / "vehicle.blf"
    short.write_bytes(data[: round(len(data) * (1 - cut))])
    result = _cli(
        "replay", str(short), "--out", str(tmp_path / "e.csv"), "--pressure-delay", "0.21"
    )
    assert result.returncode == 0, result.stderr
    warning = result.stderr.strip().splitlines()[-1]
    prefix = f"warning: vehicle.blf is truncated: {short.stat().st_size} of the {len(data)} bytes"
    assert warning.startswith(prefix), warning
    read = int(warning.split("; read ")[1].split(" frames")[0])
    assert warning.endswith(f"the header announces {written}")
    assert 0.5 * written < read < written
    assert f"estimates from {read} frames" in result.stdout


def test_replay_of_a_blf_whose_logger_was_killed_says_so(tmp_path, blf) -> None:
    _, written, killed = blf
    path = tmp_path / "vehicle.blf"
    path.write_bytes(killed)
    result = _cli("replay", str(path), "--out", str(tmp_path / "e.csv"), "--pressure-delay", "0.21")
    assert result.returncode == 0, result.stderr
    warning = result.stderr.strip().splitlines()[-1]
    assert warning.startswith("warning: vehicle.blf was not closed by its logger"), warning
    read = int(warning.split("read ")[1].split(" frames")[0])
    assert 0 < read < written


@pytest.mark.parametrize("where", ["container header", "compressed data"])
def test_replay_of_a_blf_corrupt_mid_file_is_a_clear_error(tmp_path, blf, where: str) -> None:
    path, _, _ = blf
    data = bytearray(path.read_bytes())
    second = data.index(b"LOBJ", data.index(b"LOBJ") + 4)  # the second container
    if where == "container header":
        data[second : second + 4] = b"XXXX"
    else:
        data[second + 40 : second + 140] = bytes(100)
    bad = tmp_path / "vehicle.blf"
    bad.write_bytes(bytes(data))
    result = _cli("replay", str(bad), "--out", str(tmp_path / "e.csv"), "--pressure-delay", "0.21")
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith(f"error: cannot read log {bad}: corrupt data after "), last


def test_replay_of_a_candump_log_cut_mid_line_says_so(tmp_path, catalogue, run) -> None:
    loop, trace = run
    log = tmp_path / "vehicle.log"
    written = write_log(log, vehicle_frames(catalogue, loop, trace))
    text = log.read_text()
    log.write_text(text[: text.rindex("(") + 6])  # the last line stops in its time stamp
    result = _cli("replay", str(log), "--out", str(tmp_path / "e.csv"), "--pressure-delay", "0.21")
    assert result.returncode == 0, result.stderr
    assert result.stderr.strip().splitlines()[-1] == (
        f"warning: vehicle.log is truncated: its last line is incomplete; read {written - 1} frames"
    )


def test_replay_of_something_that_is_not_a_log_is_a_clear_error(tmp_path) -> None:
    for name, content in (("short.blf", b"LOGG" + bytes(40)), ("junk.log", b"hello world\n" * 3)):
        path = tmp_path / name
        path.write_bytes(content)
        result = _cli("replay", str(path), "--out", str(tmp_path / "e.csv"))
        assert result.returncode == 2, result.stdout
        assert "Traceback" not in result.stderr
        assert result.stderr.strip().splitlines()[-1].startswith(f"error: cannot read log {path}")
