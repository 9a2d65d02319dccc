"""Where the live page's frames come from: the bus (a runner host, like the recorder's) or
the logs of a recorded run played back at a chosen speed."""

from __future__ import annotations

import heapq
import json
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import can

from bench.errors import UsageError
from bench.live.state import LiveState
from bench.runtime.realtime import epoch_offset


class LiveHost:
    """Runner host that feeds every frame of both segments into a :class:`LiveState`;
    it sends nothing. The page server reads the state from its own threads."""

    tick_period = 0.05
    #: it only listens and serves a page: no SCHED_FIFO (``--rt-priority auto``)
    keeps_deadlines = False

    def __init__(
        self,
        state: LiveState,
        on_start: Callable[[], None] | None = None,
        events: Path | None = None,
    ) -> None:
        """``on_start``: called on the first tick, once the buses are open; ``events``: a
        supervisor's failure events file, read on every tick (:class:`EventsFile`)."""
        self.state = state
        self.lock = threading.Lock()
        self.overruns = 0
        self.finished = False
        self._offset = epoch_offset()
        self._on_start = on_start
        self._events = EventsFile(events) if events is not None else None

    def receive(self, segment: str, frame_id: int, data: bytes, timestamp: float) -> None:
        epoch = timestamp + self._offset
        with self.lock:
            self.state.receive(segment, frame_id, data, epoch)
            self.state.newest_frame_epoch = epoch

    def step(self, _now: float) -> list:
        if self._on_start is not None:
            self._on_start()
            self._on_start = None
        if self._events is not None:
            for event in self._events.new():
                with self.lock:
                    self.state.node_failed(event["node"], event["detected_epoch"])
        return []

    def snapshot(self, cursor: dict) -> dict:
        with self.lock:
            out = self.state.snapshot(time.time(), cursor)
        out["mode"] = "live"
        return out

    def stats(self) -> dict[str, object]:
        return {"node": "Monitor", "frames": dict(self.state.frames)}


class EventsFile:
    """The new lines of a supervisor's events file (``events.jsonl``): one failure each,
    as a JSON object with ``node`` and ``detected_epoch``. A missing file is no event yet;
    a line that is not such an object (cut short, or someone else's) is skipped and
    counted."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.offset = 0
        self.skipped = 0

    def new(self) -> list[dict]:
        try:
            with open(self.path, "rb") as handle:
                handle.seek(self.offset)
                chunk = handle.read()
        except OSError:
            return []
        end = chunk.rfind(b"\n") + 1  # a line still being written waits for its end
        self.offset += end
        events = []
        for line in chunk[:end].splitlines():
            try:
                event = json.loads(line)
                node, epoch = str(event["node"]), float(event["detected_epoch"])
            except (ValueError, TypeError, KeyError):
                self.skipped += 1
                continue
            events.append({"node": node, "detected_epoch": epoch})
        return events


def log_files(run_dir: Path, segments: Sequence[str]) -> dict[str, Path]:
    """The candump logs of a run directory, per segment; a clear error if there are none."""
    if not run_dir.is_dir():
        raise UsageError("RUN_DIR", f"{run_dir} is not a directory")
    found = {s: run_dir / f"{s}.log" for s in segments if (run_dir / f"{s}.log").is_file()}
    if not found:
        raise UsageError(
            "RUN_DIR", f"{run_dir} has no {' or '.join(f'{s}.log' for s in segments)}: no run"
        )
    return found


def _frames(path: Path, segment: str) -> Iterator[tuple[float, str, int, bytes]]:
    for msg in can.LogReader(str(path)):
        if not msg.is_error_frame and not msg.is_remote_frame:
            yield msg.timestamp, segment, msg.arbitration_id, bytes(msg.data)


class Playback:
    """A recorded run through the same state as the bus: both logs merged in time order,
    fed at ``speed`` times real time; ``control`` pauses, resumes and changes the speed."""

    def __init__(self, run_dir: Path, state: LiveState, speed: float = 1.0) -> None:
        if not 0.0 < speed <= 1000.0:
            raise UsageError("--speed", f"must be in (0, 1000], got {speed}")
        self.files = log_files(run_dir, state.catalogue.segments)
        self.state = state
        self.lock = threading.Lock()
        self.speed = speed
        self.paused = False
        self.finished = False
        self.played = 0
        self._play_t: float | None = None  # bus time reached
        self._wall: float | None = None

    def control(self, request: dict) -> dict:
        with self.lock:
            if "pause" in request:
                self.paused = bool(request["pause"])
            if "speed" in request:
                speed = float(request["speed"])
                if not 0.0 < speed <= 1000.0:
                    raise ValueError(f"speed must be in (0, 1000], got {speed}")
                self.speed = speed
            return self._status()

    def _status(self) -> dict:
        return {"paused": self.paused, "speed": self.speed, "finished": self.finished}

    def snapshot(self, cursor: dict) -> dict:
        with self.lock:
            now = self._play_t if self._play_t is not None else 0.0
            out = self.state.snapshot(now, cursor)
            out["mode"] = "playback"
            out["playback"] = self._status()
        return out

    def run(self, stop: threading.Event) -> None:
        """Play to the end (or until ``stop``), pacing by the wall clock."""
        merged = heapq.merge(*(_frames(p, s) for s, p in self.files.items()))
        pending = next(merged, None)
        if pending is None:
            self.finished = True
            return
        with self.lock:
            self._play_t = pending[0]
        last = time.monotonic()
        while pending is not None and not stop.is_set():
            now = time.monotonic()
            with self.lock:
                if not self.paused:
                    self._play_t += (now - last) * self.speed
                last = now
                target = self._play_t
                while pending is not None and pending[0] <= target:
                    t, segment, frame_id, data = pending
                    self.state.receive(segment, frame_id, data, t)
                    self.played += 1
                    pending = next(merged, None)
            stop.wait(0.02)
        with self.lock:
            self.finished = pending is None
