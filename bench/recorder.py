"""The recorder: both bus segments to disk, for the analysis and for anyone's tools.

Per segment a candump ``.log`` (one line per frame, flushed every 50 ms: readable up to the
last line even if the run is killed) and a ``.blf`` (Vector binary logging format, complete
when the recorder stops cleanly). Time stamps are the kernel's receive times, all on the
recorder's one clock, and each file is in time order (see :class:`TimeOrder`). The recorder
never transmits. ``python -m bench.recorder --out DIR``.

Restarted with ``--append`` (after a crash) it carries on in the same ``.log`` (a line cut
short by the crash is dropped first) and starts a new BLF part, ``plant.1.blf``, ...: the
BLF of a killed recorder lacks its final header and is kept as it is.
"""

from __future__ import annotations

import argparse
import errno
import heapq
import math
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import can
import numpy as np

from bench.argparsing import ArgumentParser
from bench.codec import Catalogue
from bench.errors import OutputError, entry_point
from bench.runtime.process import add_bus_arguments, add_runner_arguments, run_host_process
from bench.runtime.realtime import epoch_offset

FLUSH_EVERY_S = 0.05
#: How far behind the newest time stamp of a segment a frame may arrive and still be written
#: in its place: frames of different senders reach one socket up to ~2 ms out of their
#: kernel stamps' order on a loaded machine (seen: 1.9 ms), 10 x that is held back.
REORDER_WINDOW_S = 0.020
#: At most this many frames held per segment (a flood at the transport's full rate fills
#: 20 ms with ~1000); beyond it the oldest are written at once.
REORDER_MAX_FRAMES = 10_000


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


def last_stamp(path: Path) -> float:
    """The time stamp of a candump log's last line (-inf for none): where an appended log
    must carry on from."""
    if not path.exists():
        return -math.inf
    with open(path, "rb") as handle:
        size = handle.seek(0, 2)
        handle.seek(max(0, size - 4096))
        lines = handle.read().splitlines()
    for line in reversed(lines):
        if line.startswith(b"(") and b")" in line:
            try:
                return float(line[1 : line.index(b")")])
            except ValueError:
                continue
    return -math.inf


class TimeOrder:
    """One segment's frames back in kernel time-stamp order, through a bounded buffer.

    Kernel stamps rather than the recorder's own clock at receipt: the recorder reads its
    sockets once per 10 ms tick, so a receipt stamp would be up to a tick (and any stall)
    late, differently per segment, and the gateway latency the analysis measures by
    matching frames across the two segments would carry that error. The kernel stamps to
    the microsecond, but frames of different senders can sit in one socket slightly out of
    their stamps' order. So frames are held until the segment's newest stamp (or, on a
    segment that was quiet for a tick, the recorder's clock) is ``window`` past them, then
    written in stamp order. Keyed on the newest stamp read, not on the clock, a backlog in
    the socket (a flood) does not make its frames late. A frame that arrives after a later
    one was written (more than ``window`` late, or pushed out by ``limit``) is written at
    the last written stamp and counted as ``late``: the file never goes back in time.

    What is held is lost if the recorder is killed: at most ``window`` of frames on top of
    the unflushed 50 ms; a clean stop writes it all (:meth:`drain`)."""

    def __init__(
        self,
        window: float = REORDER_WINDOW_S,
        limit: int = REORDER_MAX_FRAMES,
        floor: float = -math.inf,
    ) -> None:
        self.window = window
        self.limit = limit
        self.floor = floor  # the last stamp written: nothing goes out earlier
        self.newest = -math.inf
        self.late = 0
        self._heap: list[tuple[float, int, int, bytes]] = []
        self._seq = 0  # equal stamps keep their order of arrival

    def __len__(self) -> int:
        return len(self._heap)

    def push(self, stamp: float, frame_id: int, data: bytes) -> None:
        if stamp < self.floor:
            self.late += 1
            stamp = self.floor
        self.newest = max(self.newest, stamp)
        heapq.heappush(self._heap, (stamp, self._seq, frame_id, data))
        self._seq += 1

    def pop_ready(self, now: float | None = None) -> list[tuple[float, int, bytes]]:
        """The frames whose place is settled, in order: ``window`` behind the newest stamp,
        or behind ``now`` (same clock) when the caller knows the socket is empty."""
        horizon = self.newest if now is None else max(self.newest, now)
        return self._pop(horizon - self.window, len(self._heap) - self.limit)

    def drain(self) -> list[tuple[float, int, bytes]]:
        """Everything held, in order (a clean stop)."""
        return self._pop(math.inf, 0)

    def _pop(self, horizon: float, excess: int) -> list[tuple[float, int, bytes]]:
        heap = self._heap
        out = []
        while heap and (heap[0][0] <= horizon or len(out) < excess):
            stamp, _, frame_id, data = heapq.heappop(heap)
            out.append((stamp, frame_id, data))
        if out:
            self.floor = out[-1][0]
        return out


def in_time_order(
    items: Sequence[tuple[float, int, bytes]],
    window: float = REORDER_WINDOW_S,
    limit: int = REORDER_MAX_FRAMES,
) -> list[tuple[float, int, bytes]] | None:
    """A whole segment's frames in the order a :class:`TimeOrder` writes them when pushed
    one by one and drained, where that order is a stable sort by stamp: no frame is more
    than ``window`` older than one before it (none is late) and no ``window`` holds
    ``limit`` frames (none is pushed out early). None where that does not hold."""
    if not items:
        return []
    stamps = np.fromiter((item[0] for item in items), np.float64, len(items))
    if (np.maximum.accumulate(stamps) - stamps > window).any():
        return None
    order = np.argsort(stamps, kind="stable")
    ranked = stamps[order]
    if (np.searchsorted(ranked, ranked + window, "right") - np.arange(len(ranked))).max() >= limit:
        return None
    if (order[1:] > order[:-1]).all():
        return list(items)  # the common case: already in order
    return [items[i] for i in order.tolist()]


class SegmentWriters:
    """candump and BLF writers of every segment; pure file I/O, no bus: frames are written
    as given (the caller orders them). ``resumed_at``: per segment, the last stamp of the
    log appended to (-inf for a new one)."""

    def __init__(
        self, run_dir: Path, segments: Sequence[str], blf: bool = True, append: bool = False
    ) -> None:
        run_dir.mkdir(parents=True, exist_ok=True)
        self.resumed_at = dict.fromkeys(segments, -math.inf)
        if append:
            for s in segments:
                drop_partial_line(log_path(run_dir, s))
                self.resumed_at[s] = last_stamp(log_path(run_dir, s))
        self.text = {
            s: can.CanutilsLogWriter(str(log_path(run_dir, s)), channel=s, append=append)
            for s in segments
        }
        self.blf = (
            {
                s: can.BLFWriter(
                    str(blf_part(run_dir, s) if append else log_path(run_dir, s, ".blf"))
                )
                for s in segments
            }
            if blf
            else {}
        )
        self.frames = dict.fromkeys(segments, 0)

    def write(self, segment: str, frames: Sequence[tuple[float, int, bytes]]) -> None:
        """Write ``(epoch time, frame id, payload)`` frames, in the order given."""
        text, blf = self.text[segment], self.blf.get(segment)
        for epoch_time, frame_id, data in frames:
            msg = can.Message(
                timestamp=epoch_time,
                arbitration_id=frame_id,
                data=data,
                is_extended_id=False,
                channel=segment,
            )
            text.on_message_received(msg)
            if blf is not None:
                blf.on_message_received(msg)
        self.frames[segment] += len(frames)

    def flush(self) -> None:
        for writer in self.text.values():
            writer.file.flush()

    def close(self) -> None:
        for writer in (*self.text.values(), *self.blf.values()):
            writer.stop()


class RecorderHost:
    """Runner host that writes everything it receives, per segment in time order
    (:class:`TimeOrder`); it sends nothing.

    ``writers`` may be a function making them: the files are then created on the first
    tick, once the buses are open (a recorder that cannot open its buses writes nothing)."""

    tick_period = 0.010
    #: it ticks only to flush: SCHED_FIFO would let its file writes and BLF compression
    #: (milliseconds at a time) hold up nodes that keep deadlines (``--rt-priority auto``)
    keeps_deadlines = False

    def __init__(
        self,
        writers: SegmentWriters | Callable[[], SegmentWriters],
        segments: Sequence[str],
        window: float = REORDER_WINDOW_S,
        offset: float | None = None,
    ) -> None:
        """``segments``: those it records, the catalogue's; ``offset``: epoch time minus the
        runner's clock (default: measured now)."""
        self._writers = None
        self._make_writers = writers
        self.overruns = 0
        self.finished = False
        self._offset = epoch_offset() if offset is None else offset
        self._last_flush = -1e9
        self.window = window
        self._order = {s: TimeOrder(window) for s in segments}
        self._heard = dict.fromkeys(segments, False)
        self.received = dict.fromkeys(segments, 0)

    @property
    def writers(self) -> SegmentWriters:
        if self._writers is None:
            made = self._make_writers
            self._writers = made if isinstance(made, SegmentWriters) else made()
            for segment, order in self._order.items():  # an appended log carries on
                order.floor = max(order.floor, self._writers.resumed_at.get(segment, -math.inf))
        return self._writers

    def close(self) -> None:
        """Write what is held, then close the files."""
        if self._writers is None:
            return
        for segment, order in self._order.items():
            self._write(segment, order.drain())
        self._writers.close()

    def receive(self, segment: str, frame_id: int, data: bytes, timestamp: float) -> None:
        order = self._order[segment]
        if self._writers is None:
            _ = self.writers  # the files and an appended log's floor, before the first frame
        order.push(timestamp + self._offset, frame_id, data)
        self._heard[segment] = True
        self.received[segment] += 1
        if len(order) > order.limit:
            self._write(segment, order.pop_ready())

    def record(self, segment: str, items: Sequence[tuple[float, int, bytes]]) -> None:
        """A segment's frames all at once (a simulated run's, after it), written in the
        order :meth:`receive` one by one would write them: sorted where that is the same
        (:func:`in_time_order`), else received one by one."""
        order = self._order[segment]
        if self._writers is None:
            _ = self.writers  # an appended log's floor, before the first frame
        ordered = in_time_order(items, self.window, order.limit) if not len(order) else None
        if ordered and self._offset:
            ordered = [(stamp + self._offset, fid, data) for stamp, fid, data in ordered]
        if ordered and ordered[0][0] < order.floor:
            ordered = None  # some go before an appended log's end: each is placed as it comes
        if ordered is None:
            for stamp, frame_id, data in items:
                self.receive(segment, frame_id, data, stamp)
            return
        self.received[segment] += len(ordered)
        if ordered:
            order.newest = max(order.newest, ordered[-1][0])
            order.floor = ordered[-1][0]
            self._write(segment, ordered)

    def step(self, now: float) -> list:
        clock = now + self._offset
        for segment, order in self._order.items():
            # a segment that brought nothing since the last tick had an empty socket: what
            # is held can go out by the clock
            self._write(segment, order.pop_ready(None if self._heard[segment] else clock))
            self._heard[segment] = False
        if now - self._last_flush >= FLUSH_EVERY_S:
            self.writers.flush()
            self._last_flush = now
        return []

    def _write(self, segment: str, frames: list[tuple[float, int, bytes]]) -> None:
        if frames:
            self.writers.write(segment, frames)

    def stats(self) -> dict[str, object]:
        """``frames``: received per segment (all of them written by a clean stop);
        ``late``: those written at an earlier frame's stamp (:class:`TimeOrder`)."""
        return {
            "node": "Recorder",
            "frames": dict(self.received),
            "late": {s: o.late for s, o in self._order.items()},
            "reorder_window_s": self.window,
        }


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog="bench-recorder",
        description="Record every bus segment to candump .log (durable) and .blf files.",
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
    made: list[RecorderHost] = []

    def make(catalogue: Catalogue) -> tuple[RecorderHost, tuple[str, ...]]:
        # the files are created once the buses are open: a bad bus or DBC leaves --out empty
        segments = catalogue.segments
        host = RecorderHost(
            lambda: SegmentWriters(args.out, segments, blf=not args.no_blf, append=args.append),
            segments,
        )
        made.append(host)
        return host, segments

    try:
        return run_host_process(args, make, "Recorder")
    finally:
        for host in made:
            host.close()


if __name__ == "__main__":
    sys.exit(main())
