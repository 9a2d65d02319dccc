"""A fixed-lag estimator of the adhesion force: a centred local-polynomial differentiator.

Beyond the seed paper. The paper's method and the Kalman baseline are causal filters: their
lag behind the true force changes with the signal (short in steady braking, long in a fast
re-adhesion), so every transient costs them twice under the paper's metric, which removes
one constant lag. This method gives up causality for a lag that is fixed and published: the
estimate it returns with the sample at ``t`` is the force at ``t - lag``, computed from the
samples on both sides of that time.

The wheelset equation ``I domega/dt = R (F_mu - F_b)`` integrates to

    z(t) = omega(t) + (R / I) * integral F_b dt  =  z(0) + (R / I) * integral F_mu dt

so ``F_mu = (I / R) dz/dt``. The brake force is integrated sample to sample (trapezoid), which
averages its noise the way the differentiator averages the speed's, and consistently with it
(a brake force step is not smeared differently from the speed's response to it). ``dz/dt`` at
``tau = t - lag`` is the slope of a least-squares quadratic in time through the samples of
``[tau - past, tau + lag]``, on their own time stamps:

* a constant force makes ``z`` linear: the estimate is exact once the window is full;
* a force step at ``t0`` makes ``z`` a kink: with a window symmetric about ``tau`` the slope
  there is the mean of both sides, so the estimate crosses half the step when ``tau = t0``,
  at ``t = t0 + lag``: the published lag is where a step is half way;
* the quadratic term takes a linearly changing force (a brake ramp) without bias.

The window's past side may be longer than its future side (``past_s``): the slope at ``tau``
stays unbiased for a quadratic ``z`` and the noise falls; a kink then crosses half a step a
little after ``tau`` (measured in the tests and the README). The weights of the fit depend only
on the sample times relative to ``tau``; they are computed once for the regular spacing and
reused while the window is regular, from the actual times otherwise (lost frames, a new rate).

Observability: when a sample is not observable (the wheel held at zero by its brake, or
slower than the speed sensor resolves; the bank decides from the inputs) the force is not
determined by speed and brake force; an estimate whose window holds such a sample is flagged.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FixedLagConfig:
    lag_s: float = 0.1  # published: the estimate refers to the sample time minus this
    past_s: float | None = None  # the window's past side (None: equal to the lag)
    max_gap_s: float = 0.25  # a longer gap restarts the estimator
    regular_tolerance: float = 0.2  # share of the nominal interval a regular one may deviate


class FixedLagEstimator:
    """One axle. Pure: feed samples (time, measured speed, brake force); ``force`` is the
    estimate at ``time - lag_s``, ``refers_to`` that time."""

    method = "fixed-lag"

    def __init__(self, config: FixedLagConfig, wheel_radius: float, inertia: float) -> None:
        if not 0.0 < config.lag_s <= 0.255:
            raise ValueError(f"lag must be in (0, 0.255] s, got {config.lag_s}")
        self.config = config
        self.lag_s = config.lag_s
        self.past_s = config.lag_s if config.past_s is None else config.past_s
        if self.past_s < self.lag_s:
            raise ValueError("the window's past side must not be shorter than the lag")
        self.r_over_i = wheel_radius / inertia
        self.force = 0.0
        self.observable = False
        self.refers_to: float | None = None
        self._t: deque[float] = deque()
        self._z: deque[float] = deque()
        self._unobservable: deque[bool] = deque()
        self._regular: deque[bool] = deque()  # was the interval before each sample regular
        self._blind = 0  # unobservable samples in the buffer
        self._last_t: float | None = None
        self._last_u = 0.0
        self._integral = 0.0
        self._started = 0.0
        self._interval: float | None = None  # nominal sample interval, learnt
        self._intervals: list[float] = []
        self._irregular = 0  # irregular intervals inside the buffer
        self._kernels: dict[tuple[int, int], np.ndarray] = {}
        self._ok = False

    @property
    def started(self) -> bool:
        return self._last_t is not None

    def converged(self, t: float) -> bool:
        """True once an estimate came from a full window."""
        return self._ok

    def reset(self, t: float, omega: float, brake_force: float, observable: bool = True) -> None:
        self._t.clear()
        self._z.clear()
        self._unobservable.clear()
        self._regular.clear()
        self._blind = 0
        self._irregular = 0
        self._integral = 0.0
        self._last_t = t
        self._last_u = self.r_over_i * brake_force
        self._started = t
        self._ok = False
        self._push(t, omega, observable, regular=False)
        self._irregular = 1

    def _push(self, t: float, omega: float, observable: bool, regular: bool) -> None:
        self._t.append(t)
        self._z.append(omega + self._integral)
        self._unobservable.append(not observable)
        self._blind += not observable
        self._regular.append(regular)

    def update(self, t: float, omega: float, brake_force: float, observable: bool = True) -> float:
        """One sample; returns the force estimate at ``t - lag_s`` (N)."""
        if self._last_t is None:
            self.reset(t, omega, brake_force, observable)
            return self.force
        h = t - self._last_t
        if h <= 0.0:
            return self.force
        if h > self.config.max_gap_s:
            self.reset(t, omega, brake_force, observable)
            self.observable = False
            return self.force
        u = self.r_over_i * brake_force
        self._integral += 0.5 * (u + self._last_u) * h
        self._last_u, self._last_t = u, t
        regular = self._learn_interval(h)
        self._irregular += not regular
        self._push(t, omega, observable, regular)
        tau = t - self.lag_s
        start = tau - self.past_s
        times = self._t
        # drop what fell out of the window
        while times and times[0] < start - 1e-9:
            times.popleft()
            self._z.popleft()
            self._blind -= self._unobservable.popleft()
            self._irregular -= not self._regular.popleft()
        if times[0] > start + self._half_interval() or len(times) < 4:
            return self.force  # not yet a full window
        weights = self._weights(tau)
        slope = float(np.dot(weights, self._z))
        self.force = slope / self.r_over_i
        self.refers_to = tau
        self.observable = self._blind == 0
        self._ok = True
        return self.force

    def _half_interval(self) -> float:
        return 0.5 * (self._interval or 0.010)

    def _learn_interval(self, h: float) -> bool:
        """Is ``h`` the regular interval? The first intervals set it (their median)."""
        if self._interval is None:
            self._intervals.append(h)
            if len(self._intervals) >= 9:
                self._interval = float(np.median(self._intervals))
            return False
        return abs(h - self._interval) <= self.config.regular_tolerance * self._interval

    def _weights(self, tau: float) -> np.ndarray:
        """Row of the least-squares solution giving the slope at ``tau``."""
        times = self._t
        n = len(times)
        interval = self._interval
        # the oldest entry's interval is not in the window: only the ones after it count
        irregular = self._irregular - (not self._regular[0])
        if interval is not None and irregular == 0:
            offset = round((times[-1] - tau) / interval * 1000)
            key = (n, offset)
            kernel = self._kernels.get(key)
            if kernel is None:
                rel = (np.arange(n) - (n - 1)) * interval + (times[-1] - tau)
                kernel = _slope_weights(rel)
                self._kernels[key] = kernel
            return kernel
        return _slope_weights(np.asarray(times) - tau)


def _slope_weights(rel: np.ndarray) -> np.ndarray:
    """Weights w with sum(w z) = the slope at 0 of the least-squares quadratic through
    (rel, z)."""
    scale = max(float(np.max(np.abs(rel))), 1e-9)
    x = rel / scale
    design = np.column_stack([np.ones_like(x), x, x * x])
    pinv = np.linalg.pinv(design)
    return pinv[1] / scale
