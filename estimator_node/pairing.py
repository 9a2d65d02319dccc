"""The bank's per-sample work over flat state, compiled (``bench.jit``): each axle's recent
pressures, the pairing of a speed sample with the pressure that acted on it, the brake force
of that pair, and the speed sample's way into the available adhesion's reference.

What the pairing means is :mod:`estimator_node.bank`'s docstring; this module holds the
kernels it calls, so the bus node, the log replay and the CSV mode run the same machine code.

A pressure history is a time-ordered run of samples per axle, ``times[axle, lo:hi]`` and
``values[axle, lo:hi]`` with ``bounds[axle] = (lo, hi)``: samples older than the horizon
leave at the front, and the run moves down to the buffer's start when it reaches the end.
A kernel that fills a buffer says so, and the bank doubles it before the next sample.
"""

from __future__ import annotations

import math

import numpy as np

from bench.jit import kernel
from bench.laws import davis_force, tread_force
from bench.vehicle import GRAVITY
from estimator_node.available import tracker_speed
from estimator_node.reference import S_SPEED

#: no pressure above the application threshold for this long: the wheels roll free
FREE_ROLLING_S = 0.4

# the bank's scalars, ``bs[...]``: the fastest wheel's speed when a cylinder pressure first
# exceeded the application threshold (NaN: released), the last time a pressure above the
# threshold came, the car's mass
B_V0, B_LAST_APPLIED, B_MASS = range(3)
B_SIZE = 3
# ``pair_sample``'s verdicts
PAIRED, NOT_YET, TOO_EARLY = range(3)
#: history rows per axle at first (the default horizon at 10 ms, with room); doubled when full
HISTORY_ROWS = 512


@kernel
def history_add(
    times: np.ndarray, values: np.ndarray, bounds: np.ndarray, axle: int, t: float, p: float,
    horizon: float,
) -> bool:  # fmt: skip
    """A pressure sample (one out of time order is dropped: the history stays ordered);
    True when the axle's buffer is full (the caller grows it)."""
    lo, hi = int(bounds[axle, 0]), int(bounds[axle, 1])
    if hi > lo and t < times[axle, hi - 1]:
        return False
    if hi == times.shape[1]:
        for k in range(hi - lo):
            times[axle, k] = times[axle, lo + k]
            values[axle, k] = values[axle, lo + k]
        hi -= lo
        lo = 0
    times[axle, hi] = t
    values[axle, hi] = p
    hi += 1
    while lo < hi and times[axle, lo] < t - horizon:
        lo += 1
    bounds[axle, 0], bounds[axle, 1] = lo, hi
    return hi - lo == times.shape[1]


@kernel
def history_latest(times: np.ndarray, bounds: np.ndarray, axle: int) -> float:
    """The time of the axle's newest pressure (-inf if none)."""
    lo, hi = int(bounds[axle, 0]), int(bounds[axle, 1])
    return times[axle, hi - 1] if hi > lo else -math.inf


@kernel
def history_at(
    times: np.ndarray, values: np.ndarray, bounds: np.ndarray, axle: int, t: float
) -> float:
    """The pressure at ``t``, interpolated; NaN if ``t`` is outside the stored span."""
    lo, hi = int(bounds[axle, 0]), int(bounds[axle, 1])
    if hi == lo or t > times[axle, hi - 1] or t < times[axle, lo]:
        return math.nan
    a, b = lo, hi
    while a < b:  # bisect_left
        mid = (a + b) // 2
        if times[axle, mid] < t:
            a = mid + 1
        else:
            b = mid
    if times[axle, a] == t or a == lo:
        return values[axle, a]
    t0, t1 = times[axle, a - 1], times[axle, a]
    p0, p1 = values[axle, a - 1], values[axle, a]
    return p0 + (p1 - p0) * (t - t0) / (t1 - t0)


@kernel
def history_held(
    times: np.ndarray, values: np.ndarray, bounds: np.ndarray, axle: int, t: float
) -> float:
    """The pressure at ``t``, or the newest if ``t`` is later, the oldest if earlier (NaN
    if there is none)."""
    lo, hi = int(bounds[axle, 0]), int(bounds[axle, 1])
    if hi == lo:
        return math.nan
    if t < times[axle, lo]:
        return values[axle, lo]
    last = times[axle, hi - 1]
    return history_at(times, values, bounds, axle, t if t < last else last)


@kernel
def pair_sample(
    times: np.ndarray,
    values: np.ndarray,
    bounds: np.ndarray,
    bs: np.ndarray,
    wheel_speed: np.ndarray,
    law: np.ndarray,
    axle: int,
    omega: float,
    when: float,
    sensor_ok: bool,
    radius: float,
    threshold: float,
    min_observable_omega: float,
) -> tuple[int, float, bool, float]:
    """A speed sample with the pressure received at ``when``: (verdict, brake force N,
    observable, axle load Q N). NOT_YET: that pressure has not come; TOO_EARLY: the history
    starts after ``when``. Paired, it moves v0: set to the fastest wheel's speed when a
    pressure first exceeds the threshold, released when every axle's pressure at ``when``
    is below half of it. ``law``: the arguments of ``bench.laws.tread_force`` after v0."""
    if when > history_latest(times, bounds, axle):
        return NOT_YET, math.nan, False, math.nan
    pressure = history_at(times, values, bounds, axle, when)
    if math.isnan(pressure):
        return TOO_EARLY, math.nan, False, math.nan
    n = wheel_speed.shape[0]
    v_wheel = omega * radius
    wheel_speed[axle] = v_wheel
    if math.isnan(bs[B_V0]):
        if pressure > threshold:
            fastest = wheel_speed[0]
            for i in range(1, n):
                if wheel_speed[i] > fastest:
                    fastest = wheel_speed[i]
            bs[B_V0] = fastest
    else:
        released = True
        for i in range(n):
            held = history_held(times, values, bounds, i, when)
            if not (held if not math.isnan(held) else 0.0) < 0.5 * threshold:
                released = False
                break
        if released:
            bs[B_V0] = math.nan  # the next application sets a new v0
    v0 = bs[B_V0] if not math.isnan(bs[B_V0]) else v_wheel
    brake_force = tread_force(pressure, v_wheel, v0, law[0], law[1], law[2], law[3], law[4], law[5])
    observable = sensor_ok and omega >= min_observable_omega
    q = bs[B_MASS] * GRAVITY / n
    return PAIRED, brake_force, observable, q


@kernel
def reference_sample(
    rp: np.ndarray,
    rs: np.ndarray,
    rax: np.ndarray,
    rslope: np.ndarray,
    tr: np.ndarray,
    pending: np.ndarray,
    fresh: np.ndarray,
    rows_t: np.ndarray,
    rows: np.ndarray,
    history_s: float,
    bs: np.ndarray,
    mu_valid: np.ndarray,
    resistance: np.ndarray,
    axle: int,
    t: float,
    omega: float,
    delay: float,
) -> bool:
    """The speed sample to the available adhesion's train-speed reference, with what the
    bank knows: whether a brake acts (no pressure above the threshold for 0.4 s before the
    one that acts now: the wheels roll free) and the train's deceleration the valid
    estimates give (``mu_valid``, NaN where not valid; ``resistance``: the Davis a, b, c, or
    NaN for none). True when the reference's rows are full (the caller grows them)."""
    free = t - delay - bs[B_LAST_APPLIED] > FREE_ROLLING_S
    total, count = 0.0, 0
    for i in range(mu_valid.shape[0]):
        if not math.isnan(mu_valid[i]):
            total += mu_valid[i]
            count += 1
    decel = math.nan
    speed = rs[S_SPEED]
    if count and not math.isnan(speed):
        mass = bs[B_MASS]
        drag = 0.0
        if not math.isnan(resistance[0]):
            weight_kn = mass * GRAVITY * 1e-3
            drag = davis_force(weight_kn, resistance[0], resistance[1], resistance[2], speed)
        decel = GRAVITY * total / count + drag / mass
    return tracker_speed(
        rp, rs, rax, rslope, tr, pending, fresh, rows_t, rows, history_s, axle, t, omega, free,
        decel,
    )  # fmt: skip
