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

The weights depend only on the sample times relative to ``tau``: they are computed once for
the regular spacing and reused while the window is regular, from the actual times otherwise
(lost frames, a rate of another rig). ``z`` lives in a ring buffer written twice, so that
the window is always one contiguous slice for the matrix product.

Observability: when a sample is not observable (the wheel held at zero by its brake, or
slower than the speed sensor resolves; the bank decides from the inputs) the force is not
determined by speed and brake force: an estimate whose window holds such a sample is flagged.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

#: mean |second difference| of white noise of standard deviation 1: sqrt(6) sqrt(2 / pi)
_ABS_SECOND_PER_SIGMA = math.sqrt(12.0 / math.pi)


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
        self._scales = scales
        self.r_over_i = wheel_radius / inertia
        self.force = 0.0
        self.observable = False
        self.refers_to: float | None = None
        # the window: times, flags, and z in a doubled ring buffer (see the module docstring)
        self._t: deque[float] = deque()
        self._blind_flags: deque[bool] = deque()
        self._regular_flags: deque[bool] = deque()  # the interval before each sample
        self._capacity = 64
        self._z = np.zeros(2 * self._capacity)
        self._head = 0
        self._blind = 0  # unobservable samples in the window
        self._irregular = 0  # irregular intervals in the window
        self._last_t: float | None = None
        self._last_u = 0.0
        self._integral = 0.0
        self._abs_second: float | None = None  # smoothed |second difference| of z
        self._interval: float | None = None  # nominal sample interval, learnt
        self._intervals: list[float] = []
        self._kernels: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self._ok = False

    @property
    def started(self) -> bool:
        return self._last_t is not None

    def converged(self, t: float) -> bool:
        """True once an estimate came from a full window."""
        return self._ok

    def reset(self, t: float, omega: float, brake_force: float, observable: bool = True) -> None:
        """(Re)start at a sample: the window empties, the estimate waits for a full one."""
        self._t.clear()
        self._blind_flags.clear()
        self._regular_flags.clear()
        self._head = self._blind = self._irregular = 0
        self._integral = 0.0
        self._last_t = t
        self._last_u = self.r_over_i * brake_force
        self._ok = False
        self.observable = False
        self._push(t, omega, observable, regular=False)

    def update(self, t: float, omega: float, brake_force: float, observable: bool = True) -> float:
        """One sample; returns the force estimate at ``t - lag_s`` (N)."""
        if self._last_t is None:
            self.reset(t, omega, brake_force, observable)
            return self.force
        h = t - self._last_t
        if h <= 0.0:
            return self.force  # repeated or out-of-order time stamp: nothing new
        if h > self.config.max_gap_s:
            self.reset(t, omega, brake_force, observable)
            return self.force
        u = self.r_over_i * brake_force
        self._integral += 0.5 * (u + self._last_u) * h
        self._last_u, self._last_t = u, t
        self._push(t, omega, observable, self._is_regular(h))
        self._track_noise(h)
        tau = t - self.lag_s
        start = tau - self.lag_s
        times = self._t
        while times[0] < start - 1e-9:  # what fell out of the window
            self._pop()
        if times[0] > start + 0.5 * (self._interval or h) or len(times) < 5:
            return self.force  # not yet a full window
        weights, spread = self._weights(tau)
        n = len(times)
        slopes = weights @ self._z[self._head : self._head + n]
        self.force = self._agreeing(slopes, spread) / self.r_over_i
        self.refers_to = tau
        self.observable = self._blind == 0
        self._ok = True
        return self.force

    def _push(self, t: float, omega: float, observable: bool, regular: bool) -> None:
        n = len(self._t)
        if n == self._capacity:
            self._grow()
        z = omega + self._integral
        slot = (self._head + n) % self._capacity
        self._z[slot] = self._z[slot + self._capacity] = z
        self._t.append(t)
        self._blind_flags.append(not observable)
        self._regular_flags.append(regular)
        self._blind += not observable
        self._irregular += not regular

    def _pop(self) -> None:
        self._t.popleft()
        self._blind -= self._blind_flags.popleft()
        self._irregular -= not self._regular_flags.popleft()
        self._head = (self._head + 1) % self._capacity

    def _grow(self) -> None:
        n = len(self._t)
        window = self._z[self._head : self._head + n].copy()
        self._capacity *= 2
        self._z = np.zeros(2 * self._capacity)
        self._z[:n] = window
        self._z[self._capacity : self._capacity + n] = window
        self._head = 0

    def _track_noise(self, h: float) -> None:
        """The noise of z from its second differences, smoothed over noise_smoothing_s."""
        n = len(self._t)
        if n < 3:
            return
        z = self._z[self._head + n - 3 : self._head + n].tolist()  # the newest three
        second = abs(z[2] - 2.0 * z[1] + z[0])
        if self._abs_second is None:
            self._abs_second = second
        self._abs_second += min(1.0, h / self.config.noise_smoothing_s) * (
            second - self._abs_second
        )

    def _agreeing(self, slopes: np.ndarray, spread: np.ndarray) -> float:
        """The widest window's slope that agrees with every narrower one within the noise."""
        sigma = (self._abs_second or 0.0) / _ABS_SECOND_PER_SIGMA
        lower, upper = -math.inf, math.inf
        best = float(slopes[0])
        for slope, width in zip(slopes.tolist(), (sigma * spread).tolist(), strict=True):
            lower, upper = max(lower, slope - width), min(upper, slope + width)
            if lower > upper:
                break
            best = slope
        return best

    def _is_regular(self, h: float) -> bool:
        """Is ``h`` the regular interval? The first intervals set it (their median)."""
        if self._interval is None:
            self._intervals.append(h)
            if len(self._intervals) >= 9:
                self._interval = float(np.median(self._intervals))
            return False
        return abs(h - self._interval) <= self.config.regular_tolerance * self._interval

    def _weights(self, tau: float) -> tuple[np.ndarray, np.ndarray]:
        """The slope weights of each window (rows) and their threshold x norm."""
        times = self._t
        n = len(times)
        interval = self._interval
        # the oldest sample's interval reaches out of the window: only the later ones count
        irregular = self._irregular - (not self._regular_flags[0])
        if interval is None or irregular:
            return self._kernel(np.asarray(times) - tau)
        key = (n, round((times[-1] - tau) / interval * 1000))
        kernel = self._kernels.get(key)
        if kernel is None:
            kernel = self._kernel((np.arange(n) - (n - 1)) * interval + (times[-1] - tau))
            self._kernels[key] = kernel
        return kernel

    def _kernel(self, rel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rows = []
        for share in self._scales:
            half = share * self.lag_s * (1.0 + 1e-9)
            inside = np.abs(rel) <= half
            if inside.sum() >= 5 or share == 1.0:
                row = np.zeros(len(rel))
                row[inside] = _slope_weights(rel[inside])
                rows.append(row)
        weights = np.vstack(rows)
        return weights, self.config.threshold * np.linalg.norm(weights, axis=1)


def _slope_weights(rel: np.ndarray) -> np.ndarray:
    """Weights w with sum(w z) = the slope at 0 of the least-squares quadratic through
    (rel, z)."""
    scale = max(float(np.max(np.abs(rel))), 1e-9)
    x = rel / scale
    design = np.column_stack([np.ones_like(x), x, x * x])
    return np.linalg.pinv(design)[1] / scale
