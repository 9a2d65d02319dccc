"""Aligning the brake force with the axle speed it produced.

The speed frames and the pressure frames reach the estimator with different delays. On the
bench, a speed sample received at t was measured at t - L (it crossed the gateway) and the
pressure that acted on the wheel then had been sent by the brake unit at t - 2L (it crossed
the gateway too, to reach the plant); the estimator sees that pressure directly. So the
pressure to pair with a speed received at t is the one the estimator received at t - d with
d = 2L (200 ms by default). The bank's pressure histories (``estimator_node.pairing``)
answer "what was the pressure at t - d" by linear interpolation; the bank waits (briefly)
for that pressure when it has not arrived yet, so a delay of 0 works whichever of the two
frames of a sample comes first.

The delay can be given (``--pressure-delay``) or estimated: :class:`DelayEstimator` chooses
the d that makes the adhesion force the wheelset equation implies,

    F(t) = F_b(p(t - d)) + (I / R) d omega / dt,

smoothest. The true adhesion force is smooth; the brake force jumps with every valve the
wheel-slide protection switches, and at any other d those jumps show through F. The
"roughness" is the energy of F minus its own moving average over ``smooth_s`` (a high-pass
filter), summed over axles and blocks of ``block_s``; the noise of the speed adds the same
energy at every d, so the minimum is where the brake force's transients cancel the wheel's.
The answer is trusted only when it stands out: the best d must beat every d at least one
sample away by ``min_t`` standard errors across the blocks of the window; otherwise
(no slide, too little pressure activity, two similar minima) the estimator says it has
not found the delay and the bank keeps its fallback. Blocks are computed once, as their
data arrive (a few milliseconds every 2 s of data), so the node can run it online.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass
class _Axle:
    """One axle's recent samples for the delay estimate."""

    speed_t: list[float]
    omega: list[float]
    gain: list[float]  # brake force per kPa at that speed, N/kPa
    pressure_t: list[float]
    pressure: list[float]
    done: int = 0  # index of the first speed sample not yet in a block


class DelayEstimator:
    """Estimate the pressure-to-speed delay from the data (see the module docstring).

    Feed every speed sample (:meth:`add_speed`, with the brake force one kPa would give at
    that speed) and every pressure (:meth:`add_pressure`) with their time stamps, in any
    order between the two streams. ``delay_s`` is None until the delay has been found;
    ``status`` says what was found or why not; ``correlation`` is the correlation of the
    high-passed wheel term (I/R) d omega/dt with the high-passed brake force at the chosen
    delay (negative: the wheel slows as the brake force rises).
    """

    def __init__(
        self,
        wheel_radius_m: float,
        inertia_kgm2: float,
        *,
        sample_s: float,
        max_lag_s: float = 0.4,
        step_s: float = 0.005,
        window_s: float = 60.0,
        block_s: float = 2.0,
        smooth_s: float = 0.1,
        min_t: float = 2.0,
        max_gap_s: float = 0.1,
        min_activity_kpa: float = 20.0,
    ) -> None:
        self.inertia_over_r = inertia_kgm2 / wheel_radius_m
        self.sample = sample_s
        self.lags = np.arange(0.0, max_lag_s + step_s / 2, step_s)
        self.block = max(8, round(block_s / sample_s))
        self.half = max(1, round(smooth_s / sample_s))
        self.window_s = window_s
        self.block_s = block_s
        self.min_t = min_t
        self.max_gap = max_gap_s
        self.min_activity = min_activity_kpa
        self._axles: dict[int, _Axle] = {}
        #: per block: sum of squares of the wheel term, its products with the brake term
        #: at each lag, the brake term's squares, the roughness at each lag, the activity
        self._blocks: deque[tuple[float, np.ndarray, np.ndarray, np.ndarray, float]] = deque()
        self._sums: list = [0.0, 0.0, 0.0]  # the first three, over the stored blocks
        self.delay_s: float | None = None
        self.correlation = 0.0
        self.confidence = 0.0  # standard errors by which the best delay stood out
        self.best_s: float | None = None  # the latest best delay, trusted or not
        self.status = "no data yet"

    @property
    def found(self) -> bool:
        return self.delay_s is not None

    def _axle(self, axle: int) -> _Axle:
        state = self._axles.get(axle)
        if state is None:
            state = self._axles[axle] = _Axle([], [], [], [], [])
        return state

    def add_pressure(self, axle: int, t: float, pressure: float) -> bool:
        """One pressure sample; True when it completed a block (the estimate was revised)."""
        state = self._axle(axle)
        if state.pressure_t and t <= state.pressure_t[-1]:
            return False
        state.pressure_t.append(t)
        state.pressure.append(pressure)
        if len(state.pressure_t) > 8 * self.block:
            self._trim(state)
        return self._advance(state)

    def add_speed(self, axle: int, t: float, omega: float, newton_per_kpa: float) -> bool:
        """One speed sample; True when it completed a block (the estimate was revised)."""
        state = self._axle(axle)
        if state.speed_t and t <= state.speed_t[-1]:
            return False
        state.speed_t.append(t)
        state.omega.append(omega)
        state.gain.append(newton_per_kpa)
        if len(state.speed_t) > 8 * self.block:
            self._trim(state)
        return self._advance(state)

    def _advance(self, state: _Axle) -> bool:
        """Compute the axle's next block once its speeds, and the pressures up to its last
        speed, are in. A block's residuals cover ``block`` samples; its filter reaches
        ``half`` samples (and one for the derivative) beyond them."""
        n = self.half
        state.done = max(state.done, n + 1)
        first, last = state.done - n - 1, state.done + self.block + n - 1
        if last >= len(state.speed_t) or not state.pressure_t:
            return False
        if state.speed_t[last] > state.pressure_t[-1]:
            return False  # the pressures of the block's last samples are not in yet
        if state.speed_t[first] - self.lags[-1] < state.pressure_t[0]:
            state.done += 1  # the pressures do not reach back for every lag: start later
            return False
        t = np.asarray(state.speed_t[first : last + 1])
        omega = np.asarray(state.omega[first : last + 1])
        gain = np.asarray(state.gain[first : last + 1])
        state.done += self.block
        h = np.diff(t)
        usable = 0.0 < h.min() <= h.max() <= self.max_gap  # no gap in the speeds
        if usable:
            self._add_block(state, t, h, omega, gain)
        self._trim(state)
        return usable

    def _trim(self, state: _Axle) -> None:
        """Drop what no later block needs, so that the lists stay short even when one
        stream stops (speeds the pressures never caught up with are given up)."""
        n, size = self.half, self.block
        if len(state.speed_t) - state.done > 4 * size:
            state.done = len(state.speed_t) - size
        keep_from = state.done - n - 1
        if keep_from > 4 * size:
            del state.speed_t[:keep_from], state.omega[:keep_from], state.gain[:keep_from]
            state.done -= keep_from
        if len(state.pressure_t) > 4 * size:
            first = state.done - n - 1
            reach = state.speed_t[first] if 0 <= first < len(state.speed_t) else math.inf
            oldest = min(reach, state.pressure_t[-1]) - self.lags[-1] - 1.0
            cut = bisect.bisect_left(state.pressure_t, oldest)
            if cut > 2 * size:
                del state.pressure_t[:cut], state.pressure[:cut]

    def _add_block(
        self, state: _Axle, t: np.ndarray, h: np.ndarray, omega: np.ndarray, gain: np.ndarray
    ) -> None:
        n = self.half
        wheel = self.inertia_over_r * np.diff(omega) / h  # (I/R) d omega/dt, mid-interval
        when = (t[None, :] - self.lags[:, None]).ravel()
        p = np.interp(when, state.pressure_t, state.pressure).reshape(len(self.lags), -1)
        brake = np.maximum(p, 0.0) * gain[None, :]
        brake = 0.5 * (brake[:, 1:] + brake[:, :-1])  # the interval's mean brake force
        hw, hb = _high_pass(wheel, n), _high_pass(brake, n)
        low, high = np.percentile(p[0], [5.0, 95.0])
        activity = float(high - low)  # how much the pressure moved (beyond its noise)
        s_ww, s_bw, s_bb = float(hw @ hw), hb @ hw, np.einsum("ij,ij->i", hb, hb)
        block = (s_ww, s_bw, s_bb, s_ww + 2.0 * s_bw + s_bb, activity)
        self._blocks.append(block)
        self._sums = [a + b for a, b in zip(self._sums, block[:3], strict=True)]
        limit = max(3, round(self.window_s / self.block_s)) * max(1, len(self._axles))
        while len(self._blocks) > limit:
            old = self._blocks.popleft()
            self._sums = [a - b for a, b in zip(self._sums, old[:3], strict=True)]
        self._decide()

    def _decide(self) -> None:
        blocks = self._blocks
        if len(blocks) < 3:
            self.status = "not enough data yet"
            return
        s_ww, s_bw, s_bb = self._sums
        rough = s_ww + 2.0 * s_bw + s_bb
        k = int(np.argmin(rough))
        best = float(self.lags[k])
        if 0 < k < len(self.lags) - 1:  # the vertex of the parabola through k - 1, k, k + 1
            curvature = rough[k - 1] - 2.0 * rough[k] + rough[k + 1]
            if curvature > 0:
                shift = 0.5 * (rough[k - 1] - rough[k + 1]) / curvature
                best += float(np.clip(shift, -0.5, 0.5)) * float(self.lags[1] - self.lags[0])
        best = round(best, 3)
        self.best_s = best
        per_block = np.stack([b[3] for b in blocks])
        excess = per_block - per_block[:, [k]]
        spread = excess.std(axis=0, ddof=1) / math.sqrt(len(blocks))
        with np.errstate(divide="ignore", invalid="ignore"):
            t_stat = np.where(spread > 0, excess.mean(axis=0) / spread, np.inf)
        far = np.abs(self.lags - self.lags[k]) >= self.sample - 1e-9
        confidence = float(t_stat[far].min()) if far.any() else 0.0
        denominator = math.sqrt(max(0.0, s_ww * float(s_bb[k])))
        correlation = float(s_bw[k]) / denominator if denominator > 0 else 0.0
        activity = max(b[4] for b in blocks)
        if activity < self.min_activity:
            reason = f"the pressures hardly changed (by {activity:.0f} kPa at most)"
        elif not correlation < 0.0:
            reason = "the wheels do not respond to the pressures (no negative correlation)"
        elif k == len(self.lags) - 1:
            reason = f"the best delay is the end of the search range ({best:.3f} s)"
        elif confidence < self.min_t:
            reason = (
                f"no delay stands out (best {best:.3f} s, {confidence:.1f} standard errors "
                f"ahead of the others, {self.min_t:g} needed)"
            )
        else:
            self.delay_s = best
            self.correlation = correlation
            self.confidence = confidence
            self.status = f"found {best:.3f} s ({confidence:.1f} standard errors ahead)"
            return
        if self.delay_s is None:
            self.status = f"not found: {reason}"


def _high_pass(x: np.ndarray, n: int) -> np.ndarray:
    """``x`` minus its centred moving average over 2n + 1 samples (the last axis), on the
    samples where the average is complete."""
    zeros = np.zeros((*x.shape[:-1], 1))
    c = np.cumsum(np.concatenate([zeros, x], axis=-1), axis=-1)
    mean = (c[..., 2 * n + 1 :] - c[..., : -2 * n - 1]) / (2 * n + 1)
    return x[..., n:-n] - mean
