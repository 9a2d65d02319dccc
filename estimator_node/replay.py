"""Offline estimation: from a recorded CAN log, or from a plain CSV of measurements.

Both run the very estimator bank the node runs, as fast as the CPU allows, on the samples'
own time stamps, and return one row per speed sample: (time, axle, mu_hat, F_hat, valid,
refers_to, observable). ``time`` is the speed sample's, ``refers_to`` the time the estimate
is of (``time`` minus the method's fixed lag; equal for the causal methods).

* **Log** (any format python-can reads: candump ``.log``, ``.asc``, ``.blf``, ``.csv``, ...)
  encoded with ``dbc/bench.dbc``: every frame is supervised like on the bus (CRC, counter,
  ranges); ``channel`` keeps only the frames of one log channel.
* **CSV** of measurements, for data from other rigs: a header line and the columns ``time``
  (s), ``axle`` (1..n), ``omega`` (wheel angular speed, rad/s), ``pressure`` (brake cylinder,
  kPa gauge) and ``load`` (car mass, kg). Each row is one axle sampled at one time; the
  pressure is taken as measured at the same time as the speed unless a delay is given.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import can

from bench.codec import Catalogue, Frame, Receiver
from bench.errors import BenchError, OutputError
from estimator_node.bank import Estimate, EstimatorBank
from estimator_node.node import SensorCodes, apply_frame, sensor_codes

CSV_COLUMNS = ("time", "axle", "omega", "pressure", "load")
OUT_COLUMNS = ("time", "axle", "mu_hat", "F_hat", "valid", "refers_to", "observable")


class InputError(BenchError, ValueError):
    """A log or CSV cannot be read; the message names the file (and line)."""


@dataclass(frozen=True)
class Row:
    time: float
    axle: int  # 1-based
    mu_hat: float
    force: float
    valid: bool
    refers_to: float
    observable: bool
    produced: bool = True  # converged on fresh inputs (observable or not): not written

    @classmethod
    def of(cls, estimate: Estimate) -> Row:
        return cls(
            estimate.time,
            estimate.axle + 1,
            estimate.mu,
            estimate.force,
            estimate.valid,
            estimate.refers_to,
            estimate.observable,
            estimate.converged and not estimate.stale,
        )


def replay_log(
    path: str | Path, catalogue: Catalogue, bank: EstimatorBank, channel: str | None = None
) -> tuple[list[Row], Receiver]:
    """Run the bank over a CAN log; returns the rows and the receiver (its counters)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"log file not found: {path}")
    try:
        reader = can.LogReader(str(path))
    except (ValueError, OSError) as exc:
        raise InputError(f"cannot read log {path}: {exc}") from exc
    try:
        frames = [
            (msg.timestamp, msg.arbitration_id, bytes(msg.data))
            for msg in reader
            if not (msg.is_error_frame or msg.is_remote_frame)
            and (channel is None or str(msg.channel) == channel)
        ]
    except (ValueError, OSError, EOFError) as exc:
        raise InputError(f"cannot read log {path}: {exc}") from exc
    finally:
        stop = getattr(reader, "stop", None)
        if callable(stop):
            stop()
    return replay_frames(frames, catalogue, bank)


def replay_frames(
    frames: Iterable[tuple[float, int, bytes]], catalogue: Catalogue, bank: EstimatorBank
) -> tuple[list[Row], Receiver]:
    """Run the bank over (time, identifier, payload) frames, supervised as on the bus."""
    accepted, receiver = supervise(frames, catalogue, bank.assumptions.axles)
    return run_bank(accepted, bank, sensor_codes(catalogue)), receiver


def supervise(
    frames: Iterable[tuple[float, int, bytes]], catalogue: Catalogue, axles: int
) -> tuple[list[Frame], Receiver]:
    """The frames an estimator of ``axles`` axles accepts, decoded and supervised as on the
    bus (once, for any number of banks to run on)."""
    subscribe = (
        [f"AxleSpeed{i + 1}" for i in range(axles)]
        + [f"BrakeCylinderPressure{i + 1}" for i in range(axles)]
        + ["BrakeCommand"]
    )
    receiver = Receiver(catalogue, subscribe)
    accepted = []
    for ts, frame_id, data in frames:
        frame = receiver.decode(frame_id, data, ts)
        if frame is not None:
            accepted.append(frame)
    return accepted, receiver


def run_bank(frames: Iterable[Frame], bank: EstimatorBank, sensor: SensorCodes) -> list[Row]:
    """The bank over accepted frames: a row per speed sample."""
    rows: list[Row] = []
    for frame in frames:
        estimate = apply_frame(bank, frame, sensor)
        if estimate is not None:
            rows.append(Row.of(estimate))
    return rows


def read_measurements(path: str | Path) -> Iterator[tuple[float, int, float, float, float]]:
    """Rows of a measurement CSV, checked: (time, axle 1-based, omega, pressure, load)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"CSV file not found: {path}")
    try:
        with path.open(newline="") as handle:
            yield from _measurements(path, csv.DictReader(handle))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise InputError(f"cannot read {path}: {exc}") from None


def _measurements(
    path: Path, reader: csv.DictReader
) -> Iterator[tuple[float, int, float, float, float]]:
    missing = [c for c in CSV_COLUMNS if c not in (reader.fieldnames or [])]
    if missing:
        raise InputError(
            f"{path}: missing column(s) {', '.join(missing)} (need {', '.join(CSV_COLUMNS)})"
        )
    for line, record in enumerate(reader, start=2):
        try:
            values = [float(record[c]) for c in CSV_COLUMNS]
        except (TypeError, ValueError):
            raise InputError(f"{path}:{line}: not a number in {record}") from None
        if not all(math.isfinite(v) for v in values):
            raise InputError(f"{path}:{line}: non-finite value in {record}")
        t, axle, omega, pressure, load = values
        if axle != int(axle) or axle < 1:
            raise InputError(f"{path}:{line}: axle must be 1, 2, ... (got {record['axle']})")
        yield t, int(axle), omega, pressure, load


def offline_csv(path: str | Path, bank: EstimatorBank) -> list[Row]:
    """Run the bank over a measurement CSV (rows sorted by time first)."""
    n = bank.assumptions.axles
    samples = sorted(read_measurements(path), key=lambda r: r[0])
    rows: list[Row] = []
    for t, axle, omega, pressure, load in samples:
        if axle > n:
            raise InputError(f"{path}: axle {axle} but the vehicle has {n} axles")
        bank.set_mass(load)
        bank.pressure(axle - 1, t, pressure)
        estimate = bank.speed(axle - 1, t, omega)
        if estimate is not None:
            rows.append(Row.of(estimate))
    return rows


def write_rows(path: str | Path, rows: Iterable[Row]) -> int:
    """Write the estimate CSV; returns the number of rows."""
    path = Path(path)
    count = 0
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow(OUT_COLUMNS)
            for row in rows:
                writer.writerow(
                    [
                        f"{row.time:.6f}",
                        row.axle,
                        f"{row.mu_hat:.6f}",
                        f"{row.force:.2f}",
                        int(row.valid),
                        f"{row.refers_to:.6f}",
                        int(row.observable),
                    ]
                )
                count += 1
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {exc.strerror or exc}") from None
    return count
