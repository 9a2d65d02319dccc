"""The recorder: both bus segments to disk, for the analysis and for anyone's tools.

Per segment a candump ``.log`` (one line per frame, flushed every 50 ms: readable up to the
last line even if the run is killed) and a ``.blf`` (Vector binary logging format, complete
when the recorder stops cleanly). Time stamps are the kernel's receive times, all on the
recorder's one clock. The recorder never transmits. ``python -m bench.recorder --out DIR``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import can

from bench.codec.catalogue import SEGMENTS
from bench.runtime.process import (
    EXIT_USAGE,
    add_bus_arguments,
    add_runner_arguments,
    fail,
    run_host_process,
)
from bench.runtime.realtime import epoch_offset

FLUSH_EVERY_S = 0.05


def log_path(run_dir: Path, segment: str, suffix: str = ".log") -> Path:
    return Path(run_dir) / f"{segment}{suffix}"


class SegmentWriters:
    """candump and BLF writers of both segments; pure file I/O, no bus."""

    def __init__(self, run_dir: Path, blf: bool = True) -> None:
        run_dir.mkdir(parents=True, exist_ok=True)
        self.text = {
            s: can.CanutilsLogWriter(str(log_path(run_dir, s)), channel=s) for s in SEGMENTS
        }
        self.blf = (
            {s: can.BLFWriter(str(log_path(run_dir, s, ".blf"))) for s in SEGMENTS} if blf else {}
        )
        self.frames = dict.fromkeys(SEGMENTS, 0)

    def write(self, segment: str, epoch_time: float, frame_id: int, data: bytes) -> None:
        msg = can.Message(
            timestamp=epoch_time,
            arbitration_id=frame_id,
            data=data,
            is_extended_id=False,
            channel=segment,
        )
        self.text[segment].on_message_received(msg)
        writer = self.blf.get(segment)
        if writer is not None:
            writer.on_message_received(msg)
        self.frames[segment] += 1

    def flush(self) -> None:
        for writer in self.text.values():
            writer.file.flush()

    def close(self) -> None:
        for writer in (*self.text.values(), *self.blf.values()):
            writer.stop()


class RecorderHost:
    """Runner host that writes everything it receives; it sends nothing."""

    tick_period = 0.010

    def __init__(self, writers: SegmentWriters) -> None:
        self.writers = writers
        self.overruns = 0
        self.finished = False
        self._offset = epoch_offset()
        self._last_flush = -1e9

    def receive(self, segment: str, frame_id: int, data: bytes, timestamp: float) -> None:
        self.writers.write(segment, timestamp + self._offset, frame_id, data)

    def step(self, now: float) -> list:
        if now - self._last_flush >= FLUSH_EVERY_S:
            self.writers.flush()
            self._last_flush = now
        return []

    def stats(self) -> dict[str, object]:
        return {"node": "Recorder", "frames": dict(self.writers.frames)}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="bench-recorder",
        description="Record both bus segments to candump .log (durable) and .blf files.",
    )
    parser.add_argument("--out", type=Path, required=True, help="run directory")
    parser.add_argument("--no-blf", action="store_true", help="candump logs only")
    add_bus_arguments(parser)
    add_runner_arguments(parser)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        writers = SegmentWriters(args.out, blf=not args.no_blf)
    except OSError as exc:
        return fail(f"cannot write to {args.out}: {exc.strerror}", EXIT_USAGE)
    try:
        return run_host_process(
            args, lambda _catalogue: (RecorderHost(writers), SEGMENTS), "Recorder"
        )
    finally:
        writers.close()


if __name__ == "__main__":
    sys.exit(main())
