"""Aligning the brake force with the axle speed it produced.

The speed frames and the pressure frames reach the estimator with different delays. On the
bench, a speed sample received at t was measured at t - L (it crossed the gateway) and the
pressure that acted on the wheel then had been sent by the brake unit at t - 2L (it crossed
the gateway too, to reach the plant); the estimator sees that pressure directly. So the
pressure to pair with a speed received at t is the one the estimator received at t - d with
d = 2L (200 ms by default). :class:`PressureHistory` answers "what was the pressure at
t - d" by linear interpolation.

The delay can be given (``--pressure-delay``) or estimated: :class:`DelayEstimator` looks
for the lag at which a change of pressure is followed by the opposite change of the wheel's
deceleration (a brake force step moves the wheel before the creep force can react). It
cross-correlates the differenced pressure with the twice-differenced speed over the last
``window_s`` and picks the most negative correlation among lags 0..``max_lag_s``.
"""

from __future__ import annotations

import bisect
import math
from collections import deque

import numpy as np


class PressureHistory:
    """Recent (time, pressure) samples of one axle; a bounded ring buffer."""

    def __init__(self, horizon_s: float = 2.0) -> None:
        self.horizon = horizon_s
        self._t: deque[float] = deque()
        self._p: deque[float] = deque()

    def add(self, t: float, pressure: float) -> None:
        if self._t and t < self._t[-1]:
            return  # out of order: keep the history monotonic
        self._t.append(t)
        self._p.append(pressure)
        while self._t and self._t[0] < t - self.horizon:
            self._t.popleft()
            self._p.popleft()

    @property
    def latest_time(self) -> float:
        return self._t[-1] if self._t else -math.inf

    def at(self, t: float) -> float | None:
        """Pressure at ``t`` (interpolated); None if ``t`` is outside the stored span."""
        times = self._t
        if not times or t > times[-1] or t < times[0]:
            return None
        i = bisect.bisect_left(times, t)
        if times[i] == t or i == 0:
            return self._p[i]
        t0, t1 = times[i - 1], times[i]
        p0, p1 = self._p[i - 1], self._p[i]
        return p0 + (p1 - p0) * (t - t0) / (t1 - t0)


class DelayEstimator:
    """Estimate the pressure-to-speed delay from the data (see the module docstring)."""

    def __init__(
        self,
        sample_s: float = 0.010,
        max_lag_s: float = 0.4,
        window_s: float = 20.0,
        min_activity_kpa: float = 20.0,
    ) -> None:
        self.sample = sample_s
        self.max_lag = round(max_lag_s / sample_s)
        self.size = round(window_s / sample_s)
        self.min_activity = min_activity_kpa
        self._speed: deque[float] = deque(maxlen=self.size)
        self._pressure: deque[float] = deque(maxlen=self.size)
        self.delay_s: float | None = None
        self.correlation = 0.0

    def add(self, omega: float, pressure_now: float) -> None:
        """One sample on the speed grid: the speed and the pressure received at the same time."""
        self._speed.append(omega)
        self._pressure.append(pressure_now)

    def estimate(self) -> float | None:
        """Re-estimate from the stored window; None until there is enough pressure activity."""
        if len(self._speed) < 4 * self.max_lag:
            return self.delay_s
        s = np.asarray(self._speed)
        p = np.asarray(self._pressure)
        dp = np.diff(p)
        if float(np.abs(dp).sum()) < self.min_activity:
            return self.delay_s
        # second difference of speed ~ change of deceleration; dp[j] pairs with dds[j + lag]
        dds = s[2:] - 2.0 * s[1:-1] + s[:-2]
        dp = dp[: len(dds)]
        norm = float(np.linalg.norm(dp) * np.linalg.norm(dds)) or 1.0
        corr = [
            float(np.dot(dp[: len(dds) - lag], dds[lag:])) / norm for lag in range(self.max_lag + 1)
        ]
        best_lag = int(np.argmin(corr))
        if corr[best_lag] < 0.0:
            self.delay_s = best_lag * self.sample
            self.correlation = corr[best_lag]
        return self.delay_s
