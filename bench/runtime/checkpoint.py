"""Checkpoints of a node's state, so a node process killed mid-run can carry on.

A node is a pure object, so its whole state pickles (well under a millisecond for the
plant). The real-time runner writes one every ``CHECKPOINT_EVERY_S`` to a file, atomically
(a reader never sees half of one); a restarted process given ``--resume`` loads it and
catches up from there. Only the bench's own run directory is ever read: unpickling runs
code, so a checkpoint file is as trusted as the bench's source.
"""

from __future__ import annotations

import os
import pickle
from pathlib import Path
from typing import Any

from bench.errors import BenchError

CHECKPOINT_EVERY_S = 0.5
FORMAT = 1


class CheckpointError(BenchError, ValueError):
    """A checkpoint that cannot be read back (missing, truncated, another format)."""


def save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """Write ``state`` to ``path`` atomically (write a temporary file, then rename)."""
    tmp = path.with_name(path.name + ".tmp")
    data = pickle.dumps({"format": FORMAT, **state}, protocol=pickle.HIGHEST_PROTOCOL)
    with open(tmp, "wb") as handle:
        handle.write(data)
    os.replace(tmp, path)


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
