"""Reading a run directory's logs back into arrays, decoded through the DBC.

Every frame is supervised as on the bus (bench.codec.batch gives a receiver's verdicts for a
whole log at once), so what the analysis counts as a frame is what a node would have
accepted. Time stamps are the
recorder's, one clock for both segments.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np

from bench.codec import Catalogue
from bench.codec.batch import decode_log
from bench.errors import BenchError

log = logging.getLogger(__name__)


#: the per-axle messages that tell a run's axle count where its manifest does not
AXLE_FAMILIES = ("AxleSpeed", "BrakeCylinderPressure", "AdhesionEstimate", "GroundTruthAxle")


class RunError(BenchError, ValueError):
    """A run directory is missing or unreadable."""


@dataclass
class Series:
    """One message's accepted frames: times and each signal's values."""

    t: np.ndarray
    signals: dict[str, np.ndarray]
    order: np.ndarray | None = None  # each frame's index in the segment's log

    def __getitem__(self, signal: str) -> np.ndarray:
        return self.signals[signal]

    def __len__(self) -> int:
        return len(self.t)


@dataclass
class Segment:
    name: str
    series: dict[str, Series]
    raw: dict[str, tuple[np.ndarray, np.ndarray]]  # message -> (times, counters) of all frames
    frames: int
    span_s: float
    dlc_bits: int  # worst-case bits of all frames (for the measured bus load)
    rejections: dict[str, int] = field(default_factory=dict)
    items: list[tuple[float, int, bytes]] = field(default_factory=list, repr=False)
    #: what decoded it: the meaning of the codes in its series
    catalogue: Catalogue | None = field(default=None, repr=False, compare=False)

    def get(self, name: str) -> Series | None:
        return self.series.get(name)


@dataclass
class RunData:
    run_dir: Path
    manifest: dict
    segments: dict[str, Segment]
    nodes: dict[str, dict]

    def series(self, segment: str, name: str) -> Series | None:
        return self.segments[segment].get(name)

    @property
    def axles(self) -> int:
        """The run's axle count: its manifest's (the plan's vehicle), else, for a run
        recorded before the manifest said, the most axles its logs carry one of the
        per-axle messages for (:data:`AXLE_FAMILIES`)."""
        axles = self.manifest.get("axles")
        if isinstance(axles, int) and not isinstance(axles, bool) and axles > 0:
            return axles
        counts = [0]
        for segment in self.segments.values():
            for family in AXLE_FAMILIES:
                n = 0
                while segment.get(f"{family}{n + 1}") is not None:
                    n += 1
                counts.append(n)
        return max(counts)

    @property
    def catalogue(self) -> Catalogue:
        """The catalogue the segments were decoded with: what their codes mean."""
        for segment in self.segments.values():
            if segment.catalogue is not None:
                return segment.catalogue
        raise RunError("the run's segments were not decoded through a catalogue")


def read_log(path: Path) -> list[tuple[float, int, bytes]]:
    """(time, identifier, payload) of every data frame of a log python-can reads.

    A log cut short (a recorder killed mid-line) is read up to its last whole frame."""
    frames: list[tuple[float, int, bytes]] = []
    try:
        for m in can.LogReader(str(path)):
            if not (m.is_error_frame or m.is_remote_frame):
                frames.append((m.timestamp, m.arbitration_id, bytes(m.data)))
    except OSError as exc:
        raise RunError(f"cannot read {path}: {exc}") from exc
    except (ValueError, EOFError, IndexError) as exc:
        if not frames:
            raise RunError(f"cannot read {path}: {exc}") from exc
        log.warning(
            "%s: stopped reading at a broken line after %d frames (%s)", path, len(frames), exc
        )
    return frames


def read_segment(
    name: str, frames: list[tuple[float, int, bytes]], catalogue: Catalogue
) -> Segment:
    """Decode one segment's frames (from a log, or straight from the lock-step), each
    supervised as a receiver of every message would (bench.codec.batch)."""
    decoded = decode_log(frames, catalogue)
    return Segment(
        name=name,
        series={
            n: Series(m.times, m.signals, m.order)
            for n, m in decoded.messages.items()
            if m.times.size
        },
        raw={n: (m.all_times, m.all_counters) for n, m in decoded.messages.items()},
        frames=len(frames),
        span_s=(frames[-1][0] - frames[0][0]) if len(frames) > 1 else 0.0,
        dlc_bits=decoded.bits,
        rejections={f"rejected_{r.value}": n for r, n in decoded.rejected.items() if n},
        items=frames,
        catalogue=catalogue,
    )


def load_run(
    run_dir: str | Path,
    catalogue: Catalogue | None = None,
    frames: dict[str, list[tuple[float, int, bytes]]] | None = None,
) -> RunData:
    """A run directory, its logs decoded (``frames``: each segment's frames as its log
    reads back, already in memory: a report made while the logs are still being written)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RunError(f"no run directory {run_dir}")
    manifest_path = run_dir / "manifest.json"
    try:
        manifest = json.loads(manifest_path.read_text())
    except FileNotFoundError:
        raise RunError(f"{run_dir} has no manifest.json: not a bench run") from None
    except ValueError as exc:
        raise RunError(f"{manifest_path}: not valid JSON ({exc})") from None
    if not isinstance(manifest, dict):
        raise RunError(f"{manifest_path}: expected a JSON object, got {type(manifest).__name__}")
    catalogue = catalogue or Catalogue.load()
    segments = {}
    for segment in catalogue.segments:
        if frames is not None:
            segments[segment] = read_segment(segment, frames[segment], catalogue)
            continue
        path = run_dir / f"{segment}.log"
        if not path.exists():
            raise RunError(f"{run_dir} has no {segment}.log")
        segments[segment] = read_segment(segment, read_log(path), catalogue)
    nodes = {}
    for report in sorted((run_dir / "nodes").glob("*.json")):
        try:
            nodes[report.stem] = json.loads(report.read_text())
        except ValueError:
            nodes[report.stem] = {"error": "unreadable report"}
    return RunData(run_dir, manifest, segments, nodes)
