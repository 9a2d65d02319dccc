"""The recorder: both bus segments to disk, for the analysis and for anyone's tools.

Per segment a candump ``.log`` (one line per frame, flushed every 50 ms: readable up to the
last line even if the run is killed) and a ``.blf`` (Vector binary logging format, complete
when the recorder stops cleanly). Time stamps are the kernel's receive times, all on the
recorder's one clock. The recorder never transmits. ``python -m bench.recorder --out DIR``.

Restarted with ``--append`` (after a crash) it carries on in the same ``.log`` (a line cut
short by the crash is dropped first) and starts a new BLF part, ``plant.1.blf``, ...: the
BLF of a killed recorder lacks its final header and is kept as it is.
"""

from __future__ import annotations

import argparse
import errno
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import can

from bench.argparsing import ArgumentParser
from bench.codec.catalogue import SEGMENTS
from bench.errors import OutputError, entry_point
from bench.runtime.process import add_bus_arguments, add_runner_arguments, run_host_process
from bench.runtime.realtime import epoch_offset

FLUSH_EVERY_S = 0.05


def log_path(run_dir: Path, segment: str, suffix: str = ".log") -> Path:
    return Path(run_dir) / f"{segment}{suffix}"


def blf_part(run_dir: Path, segment: str) -> Path:
    """The first free BLF part name: ``plant.blf``, then ``plant.1.blf``, ``plant.2.blf``..."""
    path = log_path(run_dir, segment, ".blf")
    part = 0
    while path.exists():
        part += 1
        path = log_path(run_dir, segment, f".{part}.blf")
    return path


def drop_partial_line(path: Path) -> int:
    """Cut a file back to its last complete line (what a crash mid-write leaves); returns
    the bytes dropped."""
    if not path.exists():
        return 0
    with open(path, "rb+") as handle:
        size = handle.seek(0, 2)
        if size == 0:
            return 0
        tail = max(0, size - 4096)
        handle.seek(tail)
        chunk = handle.read()
        if chunk.endswith(b"\n"):
            return 0
        cut = chunk.rfind(b"\n")
        keep = tail + cut + 1 if cut >= 0 else (0 if tail == 0 else tail)
        handle.truncate(keep)
        return size - keep


class SegmentWriters:
    """candump and BLF writers of both segments; pure file I/O, no bus."""

    def __init__(self, run_dir: Path, blf: bool = True, append: bool = False) -> None:
        run_dir.mkdir(parents=True, exist_ok=True)
        if append:
            for s in SEGMENTS:
                drop_partial_line(log_path(run_dir, s))
        self.text = {
            s: can.CanutilsLogWriter(str(log_path(run_dir, s)), channel=s, append=append)
            for s in SEGMENTS
        }
        self.blf = (
            {
                s: can.BLFWriter(
                    str(blf_part(run_dir, s) if append else log_path(run_dir, s, ".blf"))
                )
                for s in SEGMENTS
            }
            if blf
            else {}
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
    """Runner host that writes everything it receives; it sends nothing.

    ``writers`` may be a function making them: the files are then created on the first
    tick, once the buses are open (a recorder that cannot open its buses writes nothing)."""

    tick_period = 0.010

    def __init__(
        self,
        writers: SegmentWriters | Callable[[], SegmentWriters],
        epoch_offset_s: float | None = None,
    ) -> None:
        """``epoch_offset_s``: added to the nodes' clock to stamp the logs (default: the
        wall clock's offset from the monotonic clock; a simulation passes 0)."""
        self._writers = writers if isinstance(writers, SegmentWriters) else None
        self._make_writers = writers
        self.overruns = 0
        self.finished = False
        self._offset = epoch_offset() if epoch_offset_s is None else epoch_offset_s
        self._last_flush = -1e9

    @property
    def writers(self) -> SegmentWriters:
        if self._writers is None:
            self._writers = self._make_writers()  # type: ignore[operator]
        return self._writers

    def close(self) -> None:
        if self._writers is not None:
            self._writers.close()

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
    parser = ArgumentParser(
        prog="bench-recorder",
        description="Record both bus segments to candump .log (durable) and .blf files.",
    )
    parser.add_argument("--out", type=Path, required=True, help="run directory")
    parser.add_argument("--no-blf", action="store_true", help="candump logs only")
    parser.add_argument(
        "--append",
        action="store_true",
        help="carry on after a crash: append to the .log files, start new .blf parts",
    )
    add_bus_arguments(parser)
    add_runner_arguments(parser)
    return parser


def _writable_directory(path: Path) -> None:
    try:
        path.mkdir(parents=True, exist_ok=True)
        if not os.access(path, os.W_OK | os.X_OK):
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES))
    except OSError as exc:
        raise OutputError(f"cannot write to {path}: {exc.strerror}") from None


@entry_point
def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    _writable_directory(args.out)
    # the files are created once the buses are open: a bad bus or DBC leaves --out empty
    host = RecorderHost(lambda: SegmentWriters(args.out, blf=not args.no_blf, append=args.append))
    try:
        return run_host_process(args, lambda _catalogue: (host, SEGMENTS), "Recorder")
    finally:
        host.close()


if __name__ == "__main__":
    sys.exit(main())
