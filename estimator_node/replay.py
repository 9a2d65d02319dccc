"""Offline estimation: from a recorded CAN log, or from a plain CSV of measurements.

Both run the very estimator bank the node runs, as fast as the CPU allows, on the samples'
own time stamps, and return one row per speed sample: (time, axle, mu_hat, F_hat, valid,
refers_to, observable). ``time`` is the speed sample's, ``refers_to`` the time the estimate
is of (``time`` minus the method's fixed lag; equal for the causal methods).

* **Log** (any format python-can reads: candump ``.log``, ``.asc``, ``.blf``, ``.csv``, ...)
  encoded with ``dbc/bench.dbc``: every frame is supervised like on the bus (CRC, counter,
  ranges), and a frame stamped earlier than the previous one of its message is rejected
  too (``time_backwards``); ``channel`` keeps only the frames of one log channel. A BLF cut
  short (or whose logger never closed it) and a candump log ending mid-line are read up to
  the cut, with a warning; data that cannot be read mid-file is an error.
* **CSV** of measurements, for data from other rigs: a header line and the columns ``time``
  (s), ``axle`` (1..n), ``omega`` (wheel angular speed, rad/s), ``pressure`` (brake cylinder,
  kPa gauge) and ``load`` (car mass, kg). Each row is one axle sampled at one time; the
  pressure is taken as measured at the same time as the speed unless a delay is given.
  A row is rejected whole, and counted by reason, when a value is not finite or outside
  its signal's range in the DBC (``AxleSpeed.Omega``, ``BrakeCylinderPressure.Pressure``,
  ``BrakeCommand.CarMass``: what the bus would carry) or its time is not after the axle's
  previous row; text that is not a number, a bad axle or a missing column is an error.

Either way, nothing usable at all, or no speed sample that could be paired with a pressure,
is an error that says why (:class:`InputError`), not an empty result. With the delay left to
the data (``auto``), the whole file is looked at before the first estimate
(:func:`find_delay_first`); :func:`replay_frames` alone is causal, as the node is.
"""

from __future__ import annotations

import csv
import math
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np
from can.io.blf import FILE_HEADER_SIZE, BLFParseError

from bench.codec import Catalogue, Frame, Receiver
from bench.errors import BenchError, OutputError
from estimator_node.bank import Estimate, EstimatorBank
from estimator_node.node import SPEED, SensorCodes, bank_input, feed, sensor_codes

CSV_COLUMNS = ("time", "axle", "omega", "pressure", "load")
OUT_COLUMNS = (
    "time",
    "axle",
    "mu_hat",
    "F_hat",
    "valid",
    "refers_to",
    "observable",
    "mu_available",
    "available_valid",
)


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
    mu_available: float = math.nan
    available_valid: bool = False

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
            estimate.available,
            estimate.available_valid,
        )


@dataclass
class Report:
    """What a replay or CSV run read and rejected beyond the bus receiver's own counters,
    and what it warns about: the command's summary line."""

    read: int = 0  # frames (log) or rows (CSV) read
    rejected: dict[str, int] = field(default_factory=dict)  # reason -> count
    first_line: dict[str, int] = field(default_factory=dict)  # CSV: reason -> first line
    warnings: list[str] = field(default_factory=list)

    def reject(self, reason: str, line: int | None = None) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        if line is not None:
            self.first_line.setdefault(reason, line)

    def reasons(self, receiver: Receiver | None = None) -> dict[str, int]:
        """Rejections by reason, the receiver's included (timeouts are not frames)."""
        out = dict(self.rejected)
        if receiver is not None:
            for reason, n in receiver.rejected.items():
                if n and reason.value != "timeout":
                    out[reason.value] = out.get(reason.value, 0) + n
        return dict(sorted(out.items(), key=lambda item: -item[1]))

    def describe(self, receiver: Receiver | None = None) -> str:
        """``12 rejected: 10 crc_failure, 2 time_backwards (first at line 7)`` or
        ``0 rejected``."""
        reasons = self.reasons(receiver)
        if not reasons:
            return "0 rejected"
        parts = []
        for reason, n in reasons.items():
            line = self.first_line.get(reason)
            parts.append(f"{n} {reason}" + (f" (first at line {line})" if line else ""))
        return f"{sum(reasons.values())} rejected: {', '.join(parts)}"


def replay_log(
    path: str | Path,
    catalogue: Catalogue,
    bank: EstimatorBank,
    channel: str | None = None,
    report: Report | None = None,
) -> tuple[list[Row], Receiver]:
    """Run the bank over a CAN log; returns the rows and the receiver (its counters).
    ``report`` collects the other rejections and the warnings (a truncated file)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"log file not found: {path}")
    report = report if report is not None else Report()
    frames = read_log(path, channel, report)
    if bank.delay_estimator is not None:
        find_delay_first(bank, _log_samples(frames, catalogue, bank.assumptions.axles))
    rows, receiver = replay_frames(frames, catalogue, bank, report)
    n = bank.assumptions.axles
    if not sum(bank.speeds):
        raise InputError(
            f"{path}: no speed sample to estimate from: none of AxleSpeed1..{n} was accepted "
            f"({report.read} frames read, {receiver.accepted} accepted, "
            f"{receiver.ignored} ignored, {report.describe(receiver)})"
        )
    reason = bank.unpaired_reason()
    if reason is not None:
        raise InputError(f"{path}: {reason}")
    return rows, receiver


#: what python-can's readers raise on bytes or text they cannot parse
_READ_ERRORS = (ValueError, OSError, EOFError, struct.error, zlib.error, BLFParseError)


def read_log(path: Path, channel: str | None, report: Report) -> list[tuple[float, int, bytes]]:
    """The data frames of a log as (time, identifier, payload). A file cut short is read up
    to the cut (a warning in ``report``); data that cannot be read before the end is an
    error."""
    try:
        reader = can.LogReader(str(path))
    except _READ_ERRORS as exc:
        raise InputError(f"cannot read log {path}: {_describe(exc)}") from exc
    frames: list[tuple[float, int, bytes]] = []
    read = 0
    problem: Exception | None = None
    try:
        for msg in reader:
            read += 1
            if not (msg.is_error_frame or msg.is_remote_frame) and (
                channel is None or str(msg.channel) == channel
            ):
                frames.append((msg.timestamp, msg.arbitration_id, bytes(msg.data)))
    except _READ_ERRORS as exc:
        problem = exc
    finally:
        stop = getattr(reader, "stop", None)
        if callable(stop):
            stop()
    report.read = read
    if isinstance(reader, can.BLFReader):
        warning = _blf_cut(path, reader, read, problem)
    elif problem is not None and path.suffix.lower() == ".log":
        warning = _candump_cut(path, read)
    else:
        warning = None
    if problem is not None and warning is None:
        raise InputError(
            f"cannot read log {path}: unreadable data after {read} frames ({_describe(problem)})"
        )
    if warning is not None:
        report.warnings.append(warning)
    return frames


def _describe(exc: Exception) -> str:
    text = str(exc)
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _blf_cut(path: Path, reader: can.BLFReader, read: int, problem: Exception | None) -> str | None:
    """A warning if the BLF ends before its header says it does (or its header was never
    written at the end); raises for data that is corrupt rather than cut."""
    size = path.stat().st_size
    announced, objects = reader.file_size, reader.object_count
    if announced <= FILE_HEADER_SIZE < size:
        warning = (
            f"{path.name} was not closed by its logger (its header announces no data): "
            f"read {read} frames, the file may end early"
        )
    elif size < announced:
        warning = (
            f"{path.name} is truncated: {size} of the {announced} bytes its header "
            f"announces; read {read} frames, the header announces {objects}"
        )
    elif read < objects:
        warning = f"{path.name}: read {read} frames, its header announces {objects}"
    else:
        warning = None
    if problem is not None and (warning is None or not isinstance(problem, struct.error)):
        raise InputError(
            f"cannot read log {path}: corrupt data after {read} frames ({_describe(problem)})"
        )
    return warning


def _candump_cut(path: Path, read: int) -> str | None:
    """A warning if the line python-can could not parse is the last one (a cut file)."""
    try:
        lines = [line for line in path.read_text(errors="replace").splitlines() if line.strip()]
    except OSError:
        return None
    if len(lines) != read + 1:
        return None
    return f"{path.name} is truncated: its last line is incomplete; read {read} frames"


def find_delay_first(
    bank: EstimatorBank, samples: Iterable[tuple[bool, int, float, float]]
) -> None:
    """``--pressure-delay auto`` on a file: all of it is there, so the bank's delay
    estimator sees the whole file before the first estimate is made (the node, online,
    finds the delay as the data come, and uses its fallback until then). ``samples``:
    (is a speed, axle 0-based, time, omega or pressure) in arrival order. The bank then
    feeds the same samples again; the estimator ignores them (not newer than its own)."""
    estimator = bank.delay_estimator
    if estimator is None:
        return
    a = bank.assumptions
    for is_speed, axle, t, value in samples:
        if is_speed:
            v = value * a.wheel_radius_m
            estimator.add_speed(axle, t, value, a.brake_force(1.0, v, v))
        else:
            estimator.add_pressure(axle, t, value)


def _log_samples(
    frames: list[tuple[float, int, bytes]], catalogue: Catalogue, axles: int
) -> Iterator[tuple[bool, int, float, float]]:
    """The speeds and pressures of a log's frames that a receiver accepts."""
    speeds = {catalogue[f"AxleSpeed{i + 1}"].frame_id: i for i in range(axles)}
    pressures = {catalogue[f"BrakeCylinderPressure{i + 1}"].frame_id: i for i in range(axles)}
    receiver = Receiver(catalogue, [catalogue.by_id[i].name for i in (*speeds, *pressures)])
    fault = sensor_codes(catalogue).fault
    last: dict[int, float] = {}
    for ts, frame_id, data in frames:
        if ts < last.get(frame_id, -math.inf):
            continue
        last[frame_id] = ts
        frame = receiver.decode(frame_id, data, ts)
        if frame is None:
            continue
        if frame_id in speeds:
            if int(frame.signals["SensorStatus"]) != fault:
                yield True, speeds[frame_id], ts, frame.signals["Omega"]
        elif frame_id in pressures:
            yield False, pressures[frame_id], ts, frame.signals["Pressure"]


def replay_frames(
    frames: Iterable[tuple[float, int, bytes]],
    catalogue: Catalogue,
    bank: EstimatorBank,
    report: Report | None = None,
) -> tuple[list[Row], Receiver]:
    """Run the bank over (time, identifier, payload) frames, supervised as on the bus: one
    row per speed sample. A frame stamped earlier than the previous one of its identifier is
    rejected (``time_backwards`` in ``report``)."""
    accepted, receiver = supervise(frames, catalogue, bank.assumptions.axles, report)
    return run_bank(BankInputs.of_frames(accepted), bank, sensor_codes(catalogue)), receiver


def supervise(
    frames: Iterable[tuple[float, int, bytes]],
    catalogue: Catalogue,
    axles: int,
    report: Report | None = None,
) -> tuple[list[Frame], Receiver]:
    """The frames an estimator of ``axles`` axles accepts, decoded and supervised as on the
    bus (once, for any number of banks to run on); those stamped before the previous frame
    of their identifier are rejected (``time_backwards`` in ``report``)."""
    subscribe = (
        [f"AxleSpeed{i + 1}" for i in range(axles)]
        + [f"BrakeCylinderPressure{i + 1}" for i in range(axles)]
        + ["BrakeCommand"]
    )
    receiver = Receiver(catalogue, subscribe)
    accepted = []
    last: dict[int, float] = {}
    for ts, frame_id, data in frames:
        if ts < last.get(frame_id, -math.inf):
            if report is not None:
                report.reject("time_backwards")
            continue
        last[frame_id] = ts
        frame = receiver.decode(frame_id, data, ts)
        if frame is not None:
            accepted.append(frame)
    return accepted, receiver


@dataclass(frozen=True, eq=False)
class BankInputs:
    """A bank's inputs in the order they came, as columns: each accepted frame's kind
    (``estimator_node.node.SPEED``, ``PRESSURE`` or ``LOAD``), 0-based axle, time stamp,
    value (omega, pressure or car mass) and a speed's SensorStatus (0 for the others).
    Decoded once, replayed by any number of banks."""

    kind: np.ndarray
    axle: np.ndarray
    t: np.ndarray
    value: np.ndarray
    status: np.ndarray

    def __post_init__(self) -> None:
        if len({len(c) for c in self.columns()}) > 1:
            raise ValueError(f"columns of different lengths: {[len(c) for c in self.columns()]}")

    @classmethod
    def of_frames(cls, frames: Iterable[Frame]) -> BankInputs:
        """The inputs of accepted frames (of other messages: none)."""
        rows = []
        for frame in frames:
            entry = bank_input(frame.name)
            if entry is None:
                continue
            kind, axle, signal = entry
            signals = frame.signals
            status = int(signals["SensorStatus"]) if kind == SPEED else 0
            rows.append((kind, axle, frame.timestamp, float(signals[signal]), status))
        return cls.of_rows(rows)

    @classmethod
    def of_rows(cls, rows: list[tuple[int, int, float, float, int]]) -> BankInputs:
        kind, axle, t, value, status = zip(*rows, strict=True) if rows else ((),) * 5
        return cls(
            np.array(kind, np.int64),
            np.array(axle, np.int64),
            np.array(t, np.float64),
            np.array(value, np.float64),
            np.array(status, np.int64),
        )

    def __len__(self) -> int:
        return len(self.t)

    def where(self, keep: np.ndarray) -> BankInputs:
        """The inputs where ``keep`` (a boolean mask) is True, in their order."""
        return BankInputs(*(column[keep] for column in self.columns()))

    def columns(self) -> tuple[np.ndarray, ...]:
        return self.kind, self.axle, self.t, self.value, self.status

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, BankInputs):
            return NotImplemented
        return all(
            np.array_equal(a, b, equal_nan=True)
            for a, b in zip(self.columns(), other.columns(), strict=True)
        )


def run_bank(inputs: BankInputs, bank: EstimatorBank, sensor: SensorCodes) -> list[Row]:
    """The bank over its inputs: a row per speed sample (a sample waiting for its pressure
    is answered when the pressure comes, or held at the end). Its followers
    (``bank.follow``) are handed the same inputs: ``Follower.estimates`` afterwards."""
    rows: list[Row] = []
    bank.on_estimate = lambda estimate: rows.append(Row.of(estimate))
    try:
        columns = (c.tolist() for c in inputs.columns())
        for kind, axle, t, value, status in zip(*columns, strict=True):
            feed(bank, kind, axle, t, value, status, sensor)
        bank.finish()
    finally:
        bank.on_estimate = None
    return rows


def read_measurements(path: str | Path) -> Iterator[tuple[int, float, int, float, float, float]]:
    """Rows of a measurement CSV, their text checked: (line, time, axle 1-based, omega,
    pressure, load). Values are not judged here (see :func:`offline_csv`); NaN passes."""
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
) -> Iterator[tuple[int, float, int, float, float, float]]:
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
        t, axle, omega, pressure, load = values
        if not math.isfinite(axle) or axle != int(axle) or axle < 1:
            raise InputError(f"{path}:{line}: axle must be 1, 2, ... (got {record['axle']})")
        yield line, t, int(axle), omega, pressure, load


def csv_limits(catalogue: Catalogue) -> dict[str, tuple[float, float]]:
    """The DBC's range of each CSV value: what the bus would carry."""
    return {
        "omega": _range(catalogue, "AxleSpeed1", "Omega"),
        "pressure": _range(catalogue, "BrakeCylinderPressure1", "Pressure"),
        "load": _range(catalogue, "BrakeCommand", "CarMass"),
    }


def _range(catalogue: Catalogue, message: str, signal: str) -> tuple[float, float]:
    spec = catalogue[message].signal(signal)
    return spec.minimum, spec.maximum


def offline_csv(
    path: str | Path,
    bank: EstimatorBank,
    catalogue: Catalogue | None = None,
    report: Report | None = None,
) -> list[Row]:
    """Run the bank over a measurement CSV (rows sorted by time first). Rows with a value
    that is not finite or outside the DBC's range, or whose time is not after the axle's
    previous row, are rejected and counted in ``report`` by reason."""
    path = Path(path)
    n = bank.assumptions.axles
    limits = csv_limits(catalogue if catalogue is not None else Catalogue.load())
    report = report if report is not None else Report()
    last: dict[int, float] = {}
    samples = []
    for line, t, axle, omega, pressure, load in read_measurements(path):
        report.read += 1
        if axle > n:
            raise InputError(f"{path}:{line}: axle {axle} but the vehicle has {n} axles")
        problem = _row_problem(t, omega, pressure, load, limits)
        previous = last.get(axle, -math.inf)
        if problem is None and t <= previous:
            problem = "time_backwards" if t < previous else "repeated_time"
        if problem is not None:
            report.reject(problem, line)
            continue
        last[axle] = t
        samples.append((t, axle, omega, pressure, load))
    if not samples:
        raise InputError(f"{path}: no usable row ({report.read} read, {report.describe()})")
    samples.sort(key=lambda r: r[0])
    if bank.delay_estimator is not None:
        find_delay_first(
            bank,
            (
                item
                for t, axle, omega, pressure, _ in samples
                for item in ((False, axle - 1, t, pressure), (True, axle - 1, t, omega))
            ),
        )
    rows: list[Row] = []
    bank.on_estimate = lambda estimate: rows.append(Row.of(estimate))
    try:
        for t, axle, omega, pressure, load in samples:
            bank.set_mass(load)
            bank.pressure(axle - 1, t, pressure)
            bank.speed(axle - 1, t, omega)
        bank.finish()
    finally:
        bank.on_estimate = None
    reason = bank.unpaired_reason()
    if reason is not None:
        raise InputError(f"{path}: {reason}")
    return rows


def _row_problem(
    t: float, omega: float, pressure: float, load: float, limits: dict[str, tuple[float, float]]
) -> str | None:
    if not all(math.isfinite(v) for v in (t, omega, pressure, load)):
        return "non_finite"
    for name, value in (("omega", omega), ("pressure", pressure), ("load", load)):
        low, high = limits[name]
        if not low <= value <= high:
            return f"{name}_out_of_range [{low:g}, {high:g}]"
    return None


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
                        f"{row.mu_available:.6f}" if row.available_valid else "",
                        int(row.available_valid),
                    ]
                )
                count += 1
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {exc.strerror or exc}") from None
    return count
