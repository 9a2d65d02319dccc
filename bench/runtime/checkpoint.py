"""Checkpoints of a node's state, so a node process killed mid-run can carry on.

A node is a pure object, so its whole state pickles (0.2 ms for the plant). The real-time
runner takes one every ``CHECKPOINT_EVERY_S`` and a :class:`CheckpointWriter` thread puts it
in a file, atomically (a reader never sees half of one): writing it took 0.6-1.5 ms, more
than the plant's tick, and made most of the nodes' missed deadlines. A restarted process
given ``--resume`` loads it and catches up from there. Only the bench's own run directory
is ever read: unpickling runs code, so a checkpoint file is as trusted as the bench's
source.
"""

from __future__ import annotations

import os
import pickle
import threading
from pathlib import Path
from typing import Any

from bench.errors import BenchError

CHECKPOINT_EVERY_S = 0.5
FORMAT = 1


class CheckpointError(BenchError, ValueError):
    """A checkpoint that cannot be read back (missing, truncated, another format)."""


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """Write ``state`` to ``path`` atomically (write a temporary file, then rename)."""
    data = pickle.dumps({"format": FORMAT, **state}, protocol=pickle.HIGHEST_PROTOCOL)
    _write_atomically(path, data)


def _write_atomically(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as handle:
        handle.write(data)
    os.replace(tmp, path)


class CheckpointWriter:
    """Snapshots taken on the node's tick, written to ``path`` by a thread of their own.

    :meth:`submit` pickles at once (the state of that tick, whatever the node does next)
    and hands the bytes over; a snapshot not yet written when the next comes is replaced
    by it (only the newest matters). :meth:`close` writes the last one and stops the
    thread. Failures (OSError) are counted, and the first is kept for the log."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.written = 0
        self.failed = 0
        self.replaced = 0
        self.first_error = ""
        self._pending: bytes | None = None
        self._closed = False
        self._wake = threading.Condition()
        self._thread = threading.Thread(target=self._run, name="checkpoint", daemon=True)
        self._thread.start()

    def submit(self, state: dict[str, Any]) -> None:
        data = pickle.dumps({"format": FORMAT, **state}, protocol=pickle.HIGHEST_PROTOCOL)
        with self._wake:
            if self._pending is not None:
                self.replaced += 1
            self._pending = data
            self._wake.notify()

    def close(self, timeout: float = 5.0) -> None:
        with self._wake:
            self._closed = True
            self._wake.notify()
        self._thread.join(timeout)

    def _run(self) -> None:
        while True:
            with self._wake:
                while self._pending is None and not self._closed:
                    self._wake.wait()
                data, self._pending = self._pending, None
                if data is None:
                    return  # closed, nothing left to write
            try:
                _write_atomically(self.path, data)
                self.written += 1
            except OSError as exc:
                self.failed += 1
                self.first_error = self.first_error or str(exc)


def load_checkpoint(path: Path) -> dict[str, Any]:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise CheckpointError(f"no checkpoint at {path}") from None
    except OSError as exc:
        raise CheckpointError(f"cannot read checkpoint {path}: {exc.strerror}") from None
    try:
        state = pickle.loads(data)  # our own run directory only, see above
    except Exception as exc:
        raise CheckpointError(f"checkpoint {path} is unreadable: {exc}") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint {path} is not a bench checkpoint (format {FORMAT})")
    return state
