"""The WSP-test measures of ``bench.analysis.utilisation`` on a closed-loop trace: the same
code as a bench run's report, fed the trace instead of the recorded ground truth."""

from __future__ import annotations

import numpy as np

from bench.analysis.metrics import braking_window
from bench.analysis.utilisation import (
    Utilisation,
    deepest_slips,
    longest_locks,
)
from bench.analysis.utilisation import (
    utilisation as utilisation_over,
)
from brake_unit_emulator.pneumatics import Valve

from .rig import ClosedLoop, Trace


def _columns(rows: list[list[float]]) -> list[np.ndarray]:
    a = np.asarray(rows, dtype=float)
    return [a[:, i] for i in range(a.shape[1])]


def _window(trace: Trace) -> tuple[float, float]:
    return braking_window(np.asarray(trace.t), np.asarray(trace.v), trace.t_apply or 0.0)


def utilisation(loop: ClosedLoop, trace: Trace) -> Utilisation:
    """Adhesion utilisation per axle and for the car over the braking window, against the
    peak of the curve at each sample (the plant's own available adhesion)."""
    n = len(trace.mu[0])
    available = np.asarray(trace.available)
    return utilisation_over(
        np.asarray(trace.t), _columns(trace.mu), [available] * n, _window(trace)
    )


def longest_lock(trace: Trace) -> float:
    """Longest time (s) a wheel stood still while the train moved faster than 0.5 m/s."""
    return max(longest_locks(np.asarray(trace.t), _columns(trace.omega), np.asarray(trace.v)))


def deepest_slip(loop: ClosedLoop, trace: Trace) -> float:
    """Largest slip velocity (m/s, creep x train speed) of any axle in the braking window."""
    t, v = np.asarray(trace.t), np.asarray(trace.v)
    return max(deepest_slips(t, _columns(trace.creep), v, _window(trace)))


def vents(trace: Trace) -> list[int]:
    """Per axle, how often the anti-slip valve went to VENT."""
    n = len(trace.valve[0])
    counts = [0] * n
    prev = [Valve.FILL] * n
    for valves in trace.valve:
        for i, valve in enumerate(valves):
            if valve == Valve.VENT and prev[i] != Valve.VENT:
                counts[i] += 1
        prev = list(valves)
    return counts
