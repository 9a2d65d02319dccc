"""How well a WSP used the rail on a closed-loop trace: adhesion utilisation against the
peak of the scenario's force-creep curve, locks, deepest slip, vents."""

from __future__ import annotations

from dataclasses import dataclass

from brake_unit_emulator.pneumatics import Valve
from plant.node import resolve_condition
from plant.polach import peak_adhesion

from .closed_loop import ClosedLoop, Trace

GRID = 0.25  # m/s between precomputed peaks
SETTLE_S = 2.0  # the braking phase starts this long after the application
END_SPEED = 5.0 / 3.6  # ... and ends below 5 km/h
LOCK_OMEGA = 1e-6  # rad/s
LOCK_MIN_TRAIN_SPEED = 0.5  # m/s


@dataclass(frozen=True)
class Utilisation:
    car: float
    axles: list[float]


def peak_table(loop: ClosedLoop, top_speed: float) -> list[float]:
    """mu_peak of the scenario's condition on a speed grid of ``GRID`` m/s."""
    params = resolve_condition(loop.scenario.adhesion)
    q = loop.vehicle.axle_load(loop.mass)
    stiffness = loop.vehicle.contact.stiffness
    n = int(top_speed / GRID) + 2
    return [peak_adhesion(params, max(i * GRID, 0.3), q, stiffness, 2, 400)[0] for i in range(n)]


def interpolate(table: list[float], v: float) -> float:
    x = max(0.0, v) / GRID
    i = min(int(x), len(table) - 2)
    f = min(1.0, x - i)
    return table[i] + (table[i + 1] - table[i]) * f


def utilisation(loop: ClosedLoop, trace: Trace) -> Utilisation:
    """eta per axle = sum(mu used) / sum(mu available) over the braking phase; the car's is
    the sums over all axles (equal axle loads)."""
    table = peak_table(loop, max(trace.v) + 1.0)
    n = len(trace.mu[0])
    used = [0.0] * n
    avail = [0.0] * n
    start = (trace.t_apply or 0.0) + SETTLE_S
    for t, v, mu in zip(trace.t, trace.v, trace.mu, strict=True):
        if t < start:
            continue
        if v < END_SPEED:
            break
        peak = interpolate(table, v)
        for i in range(n):
            used[i] += mu[i]
            avail[i] += peak
    axles = [u / a if a else 0.0 for u, a in zip(used, avail, strict=True)]
    return Utilisation(car=sum(used) / sum(avail) if sum(avail) else 0.0, axles=axles)


def longest_lock(trace: Trace) -> float:
    """Longest time (s) a wheel stood still while the train moved faster than 0.5 m/s."""
    longest = 0
    for i in range(len(trace.omega[0])):
        run = 0
        for omega, v in zip(trace.omega, trace.v, strict=True):
            run = run + 1 if omega[i] < LOCK_OMEGA and v > LOCK_MIN_TRAIN_SPEED else 0
            longest = max(longest, run)
    return longest * 0.01


def deepest_slip(loop: ClosedLoop, trace: Trace) -> float:
    """Largest slip velocity (m/s, creep x train speed) of any axle."""
    return max(max(creeps) * v for creeps, v in zip(trace.creep, trace.v, strict=True))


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
