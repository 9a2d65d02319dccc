"""A fixed-lag estimator of the adhesion force: a centred local-polynomial differentiator.

Beyond the seed paper. The paper's method and the Kalman baseline are causal filters: their
lag behind the true force changes with the signal (short in steady braking, long in a fast
re-adhesion), so every transient costs them twice under the paper's metric, which removes
one constant lag. This method gives up causality for a lag that is fixed and published: the
estimate it returns with the sample at ``t`` is the force at ``tau = t - lag``, computed from
the samples on both sides of that time.

The wheelset equation ``I domega/dt = R (F_mu - F_b)`` integrates to

    z(t) = omega(t) + (R / I) * integral F_b dt  =  z(0) + (R / I) * integral F_mu dt

so ``F_mu = (I / R) dz/dt``. The brake force is integrated sample to sample (trapezoid), which
averages its noise the way the differentiator averages the speed's, and consistently with it
(a brake-force step is not smeared differently from the speed's response to it). ``dz/dt`` at
``tau`` is the slope of a least-squares quadratic in time through the samples of a window
centred on ``tau``, on their own time stamps:

* a constant force makes ``z`` linear: the estimate is exact once the window is full;
* a force step at ``t0`` makes ``z`` a kink: with a window symmetric about ``tau`` the slope
  there is the mean of both sides, so the estimate crosses half the step when ``tau = t0``,
  at ``t = t0 + lag``: the published lag is where a step is half way;
* the quadratic term takes a linearly changing force (a brake ramp) without bias.

**Adaptive window.** A wide window averages the speed noise away; a narrow one follows a fast
re-adhesion. Each sample, the slope is computed over half-widths ``scales`` x lag (default
half and all of it) and the widest is taken whose estimate agrees with every narrower one
within ``threshold`` standard deviations (the intersection of confidence intervals rule of
Goldenshluger and Nemirovski, as used for local-polynomial derivatives by Katkovnik). The
standard deviation of each is the noise of ``z`` (from its second differences, smoothed) times
the norm of that window's weights. Tuned on training runs only (README): on the bench's
shallow slides it changes nothing, on deep slides (the classic WSP) it halves the p95.

The weights depend only on the sample times relative to ``tau``: on the nominal spacing
while the window is regular, on the actual times otherwise (lost frames, a rate of another
rig). They are a closed form (the quadratic's normal equations, 3 x 3), so the whole update is
one compiled kernel (:func:`fixed_lag_update`, ``bench.jit``) over flat state: the node and
every offline replay run the same machine code, ten times faster than the Python it replaced.

Observability: when a sample is not observable (the wheel held at zero by its brake, or
slower than the speed sensor resolves; the bank decides from the inputs) the force is not
determined by speed and brake force: an estimate whose window holds such a sample is flagged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bench.jit import kernel

#: mean |second difference| of white noise of standard deviation 1: sqrt(6) sqrt(2 / pi)
_ABS_SECOND_PER_SIGMA = math.sqrt(12.0 / math.pi)

#: the first intervals, whose median is the regular one
LEARN_INTERVALS = 9

# the kernel's state: floats (NaN for "none yet") and integers
F_LAST_T, F_LAST_U, F_INTEGRAL, F_ABS_SECOND, F_INTERVAL, F_FORCE, F_REFERS_TO = range(7)
F_SIZE = 7
I_HEAD, I_COUNT, I_BLIND, I_IRREGULAR, I_OK, I_OBSERVABLE, I_INTERVALS = range(7)
I_SIZE = 7
# the parameters, in this order
P_LAG, P_R_OVER_I, P_THRESHOLD, P_SMOOTHING, P_MAX_GAP, P_TOLERANCE = range(6)


@dataclass(frozen=True)
class FixedLagConfig:
    lag_s: float = 0.1  # published: each estimate is of the sample time minus this
    #: window half-widths to choose from, as shares of the lag, the last the whole lag
    scales: tuple[float, ...] = (0.5, 1.0)
    threshold: float = 2.0  # agreement within this many standard deviations
    noise_smoothing_s: float = 2.0  # time constant of the noise estimate of z
    max_gap_s: float = 0.25  # a longer gap restarts the estimator
    regular_tolerance: float = 0.2  # share of the nominal interval a regular one may deviate


class FixedLagEstimator:
    """One axle. Pure: feed samples (time, measured speed, brake force); ``force`` is the
    estimate at ``refers_to`` = the latest sample's time minus ``lag_s``."""

    method = "fixed-lag"
    pairing_lag_s = 0.0  # the estimate is of exactly its stated time

    def __init__(self, config: FixedLagConfig, wheel_radius: float, inertia: float) -> None:
        if not 0.0 < config.lag_s <= 0.255:  # also refuses NaN
            raise ValueError(f"lag must be in (0, 0.255] s (the DBC's Lag), got {config.lag_s}")
        scales = tuple(sorted(config.scales))
        if not scales or scales[-1] != 1.0 or scales[0] <= 0.0:
            raise ValueError(f"scales must be in (0, 1] and end with 1.0, got {config.scales}")
        self.config = config
        self.lag_s = config.lag_s
        self.r_over_i = wheel_radius / inertia
        self._params = np.array(
            [
                config.lag_s,
                self.r_over_i,
                config.threshold,
                config.noise_smoothing_s,
                config.max_gap_s,
                config.regular_tolerance,
            ]
        )
        self._scales = np.array(scales)
        self._f = np.full(F_SIZE, math.nan)
        self._f[[F_LAST_U, F_INTEGRAL, F_FORCE]] = 0.0
        self._i = np.zeros(I_SIZE, np.int64)
        self._intervals = np.zeros(LEARN_INTERVALS)
        self._allocate(64)

    def _allocate(self, capacity: int) -> None:
        self._ring_t = np.zeros(capacity)
        self._ring_z = np.zeros(capacity)
        self._ring_blind = np.zeros(capacity, np.int8)
        self._ring_regular = np.zeros(capacity, np.int8)

    @property
    def force(self) -> float:
        return float(self._f[F_FORCE])

    @property
    def observable(self) -> bool:
        return bool(self._i[I_OBSERVABLE])

    @property
    def refers_to(self) -> float | None:
        tau = float(self._f[F_REFERS_TO])
        return None if math.isnan(tau) else tau

    @property
    def started(self) -> bool:
        return not math.isnan(self._f[F_LAST_T])

    def converged(self, t: float) -> bool:
        """True once an estimate came from a full window."""
        return bool(self._i[I_OK])

    def reset(self, t: float, omega: float, brake_force: float, observable: bool = True) -> None:
        """(Re)start at a sample: the window empties, the estimate waits for a full one."""
        fixed_lag_reset(
            self._f, self._i, self._params, self._ring_t, self._ring_z, self._ring_blind,
            self._ring_regular, t, omega, brake_force, observable,
        )  # fmt: skip

    def update(self, t: float, omega: float, brake_force: float, observable: bool = True) -> float:
        """One sample; returns the force estimate at ``t - lag_s`` (N)."""
        if self._i[I_COUNT] == len(self._ring_t):
            self._grow()
        return fixed_lag_update(
            self._f, self._i, self._params, self._scales, self._ring_t, self._ring_z,
            self._ring_blind, self._ring_regular, self._intervals, t, omega, brake_force,
            observable,
        )  # fmt: skip

    def replay(self, t, omega, brake_force, observable, q):
        """The estimator over a recorded sequence of inputs (see :func:`fixed_lag_replay`):
        arrays of mu, converged and observable per entry."""
        n = t.shape[0]
        mu = np.full(n, math.nan)
        converged = np.zeros(n, np.bool_)
        seen = np.zeros(n, np.bool_)
        done = 0
        while done < n:
            done = fixed_lag_replay(
                self._f, self._i, self._params, self._scales, self._ring_t, self._ring_z,
                self._ring_blind, self._ring_regular, self._intervals, t, omega, brake_force,
                observable, q, mu, converged, seen, done,
            )  # fmt: skip
            if done < n:
                self._grow()  # the ring was full: room for one more, and on
        return mu, converged, seen

    def warm(self) -> None:
        """Load the compiled update (an estimator of the same configuration, thrown away)."""
        spare = FixedLagEstimator(self.config, 1.0, 1.0 / self.r_over_i)
        for k in range(3):
            spare.update(0.01 * k, 1.0, 0.0)

    def _grow(self) -> None:
        """Double the ring (a window of more samples than it holds: a fast rig's rate)."""
        head, count = int(self._i[I_HEAD]), int(self._i[I_COUNT])
        order = (head + np.arange(count)) % len(self._ring_t)
        old = (self._ring_t, self._ring_z, self._ring_blind, self._ring_regular)
        self._allocate(2 * len(self._ring_t))
        for new, ring in zip(
            (self._ring_t, self._ring_z, self._ring_blind, self._ring_regular), old, strict=True
        ):
            new[:count] = ring[order]
        self._i[I_HEAD] = 0


@kernel
def fixed_lag_replay(f, i, params, scales, ring_t, ring_z, ring_blind, ring_regular, intervals,
                     t, omega, brake_force, observable, q, mu, converged, seen, start):  # fmt: skip
    """:func:`fixed_lag_update` over a recorded sequence of one axle's inputs from entry
    ``start`` (a NaN ``q`` marks a hold: nothing is updated): mu (F_hat / q), converged
    and observable (``seen``) per entry. Returns the entry it stopped at: the end, or one
    the ring has no room for (the caller grows it and goes on from there)."""
    for k in range(start, t.shape[0]):
        if math.isnan(q[k]):
            continue
        if i[I_COUNT] == ring_t.shape[0]:
            return k
        force = fixed_lag_update(
            f, i, params, scales, ring_t, ring_z, ring_blind, ring_regular, intervals, t[k],
            omega[k], brake_force[k], observable[k],
        )  # fmt: skip
        mu[k] = force / q[k]
        converged[k] = i[I_OK] == 1
        seen[k] = i[I_OBSERVABLE] == 1
    return t.shape[0]


@kernel
def fixed_lag_reset(f, i, params, ring_t, ring_z, ring_blind, ring_regular, t, omega, brake_force,
                    observable):  # fmt: skip
    """Empty the window and start it at this sample (the learnt interval and noise stay)."""
    i[I_HEAD] = 0
    i[I_COUNT] = 0
    i[I_BLIND] = 0
    i[I_IRREGULAR] = 0
    i[I_OK] = 0
    i[I_OBSERVABLE] = 0
    f[F_INTEGRAL] = 0.0
    f[F_LAST_T] = t
    f[F_LAST_U] = params[P_R_OVER_I] * brake_force
    _push(f, i, ring_t, ring_z, ring_blind, ring_regular, t, omega, observable, False)


@kernel
def _push(f, i, ring_t, ring_z, ring_blind, ring_regular, t, omega, observable, regular):
    capacity = ring_t.shape[0]
    slot = (i[I_HEAD] + i[I_COUNT]) % capacity
    ring_t[slot] = t
    ring_z[slot] = omega + f[F_INTEGRAL]
    ring_blind[slot] = 0 if observable else 1
    ring_regular[slot] = 1 if regular else 0
    i[I_COUNT] += 1
    if not observable:
        i[I_BLIND] += 1
    if not regular:
        i[I_IRREGULAR] += 1


@kernel
def _is_regular(f, i, params, intervals, h):
    """Is ``h`` the regular interval? The first intervals set it (their median)."""
    interval = f[F_INTERVAL]
    if math.isnan(interval):
        n = i[I_INTERVALS]
        if n < LEARN_INTERVALS:
            intervals[n] = h
            i[I_INTERVALS] = n + 1
            if n + 1 == LEARN_INTERVALS:
                f[F_INTERVAL] = np.median(intervals)
        return False
    return abs(h - interval) <= params[P_TOLERANCE] * interval


@kernel
def _window_slope(rel, z, half):
    """The slope at 0 of the least-squares quadratic through the (rel, z) with
    |rel| <= half, and the norm of its weights: (slope, norm, samples)."""
    scale = 1e-9
    count = 0
    for k in range(rel.shape[0]):
        if abs(rel[k]) <= half:
            count += 1
            scale = max(scale, abs(rel[k]))
    s0 = s1 = s2 = s3 = s4 = 0.0
    for k in range(rel.shape[0]):
        if abs(rel[k]) <= half:
            x = rel[k] / scale
            x2 = x * x
            s0 += 1.0
            s1 += x
            s2 += x2
            s3 += x2 * x
            s4 += x2 * x2
    if count < 3:
        return 0.0, math.inf, count  # no quadratic through fewer points (not reached)
    det = s0 * (s2 * s4 - s3 * s3) - s1 * (s1 * s4 - s3 * s2) + s2 * (s1 * s3 - s2 * s2)
    # the slope row of the inverse normal matrix (adjugate's second row over det)
    c0 = -(s1 * s4 - s3 * s2) / det
    c1 = (s0 * s4 - s2 * s2) / det
    c2 = -(s0 * s3 - s2 * s1) / det
    slope = 0.0
    norm2 = 0.0
    for k in range(rel.shape[0]):
        if abs(rel[k]) <= half:
            x = rel[k] / scale
            w = (c0 + c1 * x + c2 * x * x) / scale
            slope += w * z[k]
            norm2 += w * w
    return slope, math.sqrt(norm2), count


@kernel
def fixed_lag_update(f, i, params, scales, ring_t, ring_z, ring_blind, ring_regular, intervals,
                     t, omega, brake_force, observable):  # fmt: skip
    """One sample of :class:`FixedLagEstimator` (the ring has room for one more); returns
    the force estimate at ``t - lag``."""
    r_over_i = params[P_R_OVER_I]
    lag = params[P_LAG]
    if math.isnan(f[F_LAST_T]) or t - f[F_LAST_T] > params[P_MAX_GAP]:
        fixed_lag_reset(f, i, params, ring_t, ring_z, ring_blind, ring_regular, t, omega,
                        brake_force, observable)  # fmt: skip
        return f[F_FORCE]
    h = t - f[F_LAST_T]
    if h <= 0.0:
        return f[F_FORCE]  # repeated or out-of-order time stamp: nothing new
    u = r_over_i * brake_force
    f[F_INTEGRAL] += 0.5 * (u + f[F_LAST_U]) * h
    f[F_LAST_U] = u
    f[F_LAST_T] = t
    regular = _is_regular(f, i, params, intervals, h)
    _push(f, i, ring_t, ring_z, ring_blind, ring_regular, t, omega, observable, regular)
    capacity = ring_t.shape[0]
    # the noise of z from its second differences (the newest three), smoothed
    n = i[I_COUNT]
    head = i[I_HEAD]
    if n >= 3:
        z0 = ring_z[(head + n - 3) % capacity]
        z1 = ring_z[(head + n - 2) % capacity]
        z2 = ring_z[(head + n - 1) % capacity]
        second = abs(z2 - 2.0 * z1 + z0)
        if math.isnan(f[F_ABS_SECOND]):
            f[F_ABS_SECOND] = second
        f[F_ABS_SECOND] += min(1.0, h / params[P_SMOOTHING]) * (second - f[F_ABS_SECOND])
    tau = t - lag
    start = tau - lag
    while ring_t[head] < start - 1e-9:  # what fell out of the window
        i[I_BLIND] -= ring_blind[head]
        i[I_IRREGULAR] -= 1 - ring_regular[head]
        head = (head + 1) % capacity
        n -= 1
    i[I_HEAD] = head
    i[I_COUNT] = n
    interval = f[F_INTERVAL]
    spacing = h if math.isnan(interval) else interval
    if ring_t[head] > start + 0.5 * spacing or n < 5:
        return f[F_FORCE]  # not yet a full window
    # the window, oldest first: times relative to tau, and z
    rel = np.empty(n)
    z = np.empty(n)
    # the oldest sample's interval reaches out of the window: only the later ones count
    irregular = i[I_IRREGULAR] - (1 - ring_regular[head])
    newest = ring_t[(head + n - 1) % capacity]
    for k in range(n):
        slot = (head + k) % capacity
        z[k] = ring_z[slot]
        if math.isnan(interval) or irregular:
            rel[k] = ring_t[slot] - tau
        else:
            rel[k] = (k - (n - 1)) * interval + (newest - tau)
    # the widest window whose slope agrees with every narrower one within the noise
    sigma = (0.0 if math.isnan(f[F_ABS_SECOND]) else f[F_ABS_SECOND]) / _ABS_SECOND_PER_SIGMA
    lower = -math.inf
    upper = math.inf
    best = math.nan
    for share in scales:
        slope, norm, count = _window_slope(rel, z, share * lag * (1.0 + 1e-9))
        if count < 5 and share != 1.0:
            continue
        if math.isnan(best):
            best = slope
        width = sigma * params[P_THRESHOLD] * norm
        lower = max(lower, slope - width)
        upper = min(upper, slope + width)
        if lower > upper:
            break
        best = slope
    f[F_FORCE] = best / r_over_i
    f[F_REFERS_TO] = tau
    i[I_OBSERVABLE] = 1 if i[I_BLIND] == 0 else 0
    i[I_OK] = 1
    return f[F_FORCE]
