"""A node's report: one shape for every runner, real-time or lock-step, and its JSON file."""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path


@dataclass
class RunnerReport:
    """What a runner says of the host it drove (``nodes/NAME.json`` of a run directory).

    A lock-step runner has no wall clock to be late on: its ``lateness`` is None and its
    deadline counters stay zero."""

    host: dict[str, object]
    ticks: int
    tick_period_s: float
    wall_s: float
    stopped_by: str
    lateness: dict[str, float] | None = None
    overruns: int = 0
    skipped_ticks: int = 0
    rx_shed_ticks: int = 0
    rx_frames: int = 0
    rx_kernel_dropped: dict[str, int | None] = field(default_factory=dict)
    rx_not_frames: int = 0  # error / remote frames, undecodable datagrams
    #: steps of the wall clock seen in the frames' kernel time stamps (each re-measured)
    rx_clock_steps: int = 0
    tx_failed: int = 0
    checkpoints: int = 0
    checkpoint_failures: int = 0
    buses_closed: bool = True
    #: CPU seconds the process used while the host ran (None in the lock-step)
    cpu_s: float | None = None
    #: times the process slept and woke (its ticks, and a host's timed events between
    #: ticks, less the ticks it slept through; None in the lock-step)
    wakes: int | None = None
    #: [node time, seconds lost] of wake-ups over 1 ms late and of overrunning steps (the
    #: step's whole time), the first 1000 (bench.runtime.realtime)
    stalls: list[list[float]] = field(default_factory=list)

    def as_dict(self) -> dict[str, object]:
        return asdict(self)


def write_json(path: Path, data: object) -> None:
    """Write atomically (a reader never sees half a file) and as strict JSON: NaN and
    infinities become null."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(
        json.dumps(_finite(data), indent=2, sort_keys=True, default=str, allow_nan=False)
    )
    os.replace(tmp, path)


def _finite(value: object) -> object:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value
