"""A train-speed reference from the axle speeds only, built the way a wheel-slide protection
builds it, and the per-axle creep against it.

Why: the available adhesion is the peak of the adhesion-creep curve, so the estimator needs
each axle's creep (v - omega R) / v, and v, the train's speed, is not measured: on a fully
braked car every wheel may creep or slide. Like a WSP (``brake_unit_emulator.wsp``) the
reference is the fastest axle, and when every axle is slower than the train can have slowed
down it is extrapolated at a bounded deceleration, so that four wheels sliding together do
not drag it down with them.

Speeds are m/s: omega times the *assumed* wheel radius times the axle's calibrated radius
ratio (below).

Per sample (``update``), with the interval h since the last one:

* each axle's speed is its calibrated omega R (a speed ``None`` is invalid and left out);
* d is the train's deceleration, given by the caller (the estimator knows it: g times the
  mean of its mu_hat, plus the running resistance), or else learnt from the fastest axle's
  own slope (over ``slope_samples``, low-pass filtered) while that axle runs within
  ``band`` of the reference, frozen while every axle is further below (four wheels sliding
  together). Never from the reference itself: while it extrapolates it would measure its
  own rate, and the margin would ratchet it down onto four sliding wheels (the classic
  WSP's docstring);
* the reference moves from the prediction ``v_ref - d h`` towards the fastest axle by
  ``gain`` of the difference, but falls no faster than ``d + margin`` (at most
  ``max_decel``): an axle falling away faster slides, and so do the others, or one of them
  would be the fastest. So a reference that is too high (d underestimated) comes down at
  the margin's rate, 0.1 m/s^2, as a WSP's does. Not all the way to the fastest axle and
  not a plain maximum: with 0.05 rad/s of noise on each of four speeds, a reference that
  jumps to the fastest sample and only falls at a bounded rate rides the noise peaks,
  about 2 sigma high. The fastest axle is taken after a median of its last three samples,
  which removes the single-sample spikes the maximum would pick up.

Radius: the estimator knows only the assumed radius. A common radius error (condition C5:
0.40 m real, 0.42 m assumed, on all four axles) cannot be seen in the axle speeds at all: it
scales every speed and the reference alike, so the creep, a ratio, is unaffected, and only
the slip velocity and the speed come out 5 % high (which a Polach-shaped speed dependence
barely notices: the peak changes by well under 1 % for 5 % of speed). What the speeds do show
is a difference between axles (one wheelset more worn than another): while no brake acts
(``free_rolling=True``, the caller knows it from the cylinder pressures) every wheel rolls at
the train's speed, and each axle's ratio to the mean of all axles is learnt (running mean,
then exponentially forgotten with ``calibration_samples``). Without it one axle with a 1 %
smaller wheel would read 1 % creep, the peak creep of a low-adhesion rail at speed.

Pure: no I/O, no clock. The update is one compiled kernel (:func:`reference_update`,
``bench.jit``) over flat state, which the estimator bank calls from its own kernels.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from bench.jit import kernel

# parameters, ``p[...]``
P_RADIUS, P_MAX_DECEL, P_MARGIN, P_GAIN, P_DECEL_FILTER = range(5)
P_SLOPE_SAMPLES, P_BAND_OFFSET, P_BAND_RATIO, P_CALIBRATION, P_MAX_GAP = range(5, 10)
P_SIZE = 10
# state, ``s[...]`` (NaN speed: none yet; NaN time: no sample yet)
S_SPEED, S_DECEL, S_ANCHORED, S_T, S_CALIBRATED, S_SLOPE_N, S_SLOPE_HEAD = range(7)
S_SIZE = 7
# per axle, ``ax[ROW, axle]``: the radius ratio, the calibrated speed of the last sample
# (NaN: invalid), the last three speeds oldest first and how many of them there are
A_RATIO, A_SPEED, A_RECENT, A_RECENT_N = 0, 1, 2, 5
A_ROWS = 6


@kernel
def larger(a: float, b: float) -> float:
    """Python's ``max(a, b)``: ``a`` unless ``b`` is larger (NaN never is)."""
    return b if b > a else a


@kernel
def smaller(a: float, b: float) -> float:
    """Python's ``min(a, b)``."""
    return b if b < a else a


@kernel
def reference_update(
    p: np.ndarray,
    s: np.ndarray,
    ax: np.ndarray,
    slope: np.ndarray,
    t: float,
    omegas: np.ndarray,
    free_rolling: bool,
    decel: float,
) -> float:
    """One sample of every axle (rad/s, NaN: invalid) with the train's deceleration
    (NaN: learn it); returns the reference (NaN until an axle has been valid). ``slope``:
    the fastest axle's recent (t, v), a ring of ``P_SLOPE_SAMPLES`` rows."""
    n = omegas.shape[0]
    if free_rolling:
        _calibrate(p, s, ax, omegas)
    fastest = -math.inf
    for i in range(n):
        w = omegas[i]
        if math.isnan(w):
            ax[A_RECENT_N, i] = 0.0
            ax[A_SPEED, i] = math.nan
            continue
        v = w * p[P_RADIUS] * ax[A_RATIO, i]
        ax[A_SPEED, i] = v
        k = int(ax[A_RECENT_N, i])
        if k < 3:
            ax[A_RECENT + k, i] = v
            ax[A_RECENT_N, i] = k + 1.0
        else:
            ax[A_RECENT, i] = ax[A_RECENT + 1, i]
            ax[A_RECENT + 1, i] = ax[A_RECENT + 2, i]
            ax[A_RECENT + 2, i] = v
        if ax[A_RECENT_N, i] == 3.0:  # the median of three
            a, b, c = ax[A_RECENT, i], ax[A_RECENT + 1, i], ax[A_RECENT + 2, i]
            v = larger(smaller(a, b), smaller(larger(a, b), c))
        fastest = larger(fastest, v)
    if fastest == -math.inf:
        return s[S_SPEED]  # nothing valid: hold
    h = 0.0 if math.isnan(s[S_T]) else t - s[S_T]
    s[S_T] = t
    if math.isnan(s[S_SPEED]) or h > p[P_MAX_GAP] or h < 0.0:
        s[S_SPEED] = fastest
        s[S_ANCHORED] = 1.0
        s[S_SLOPE_N] = 1.0
        s[S_SLOPE_HEAD] = 0.0
        slope[0, 0] = t
        slope[0, 1] = fastest
        return fastest
    if not math.isnan(decel):
        s[S_DECEL] = smaller(p[P_MAX_DECEL], larger(0.0, decel))
    speed = s[S_SPEED]
    predicted = speed - s[S_DECEL] * h
    follow = predicted + p[P_GAIN] * (fastest - predicted)
    floor = speed - smaller(p[P_MAX_DECEL], s[S_DECEL] + p[P_MARGIN]) * h
    anchored = follow >= floor
    s[S_ANCHORED] = 1.0 if anchored else 0.0
    speed = larger(0.0, follow if anchored else floor)
    s[S_SPEED] = speed
    if math.isnan(decel):
        band = p[P_BAND_OFFSET] + p[P_BAND_RATIO] * speed
        _learn_decel(p, s, slope, t, fastest, h, fastest >= speed - band)
    return speed


@kernel
def _learn_decel(
    p: np.ndarray, s: np.ndarray, slope: np.ndarray, t: float, fastest: float, h: float, near: bool
) -> None:
    """The fastest axle's slope as the train's deceleration, while it runs near the
    reference (over ``slope_samples``: one sample's difference would be all noise)."""
    size = slope.shape[0]
    count, head = int(s[S_SLOPE_N]), int(s[S_SLOPE_HEAD])
    if count < size:
        row = (head + count) % size
        count += 1
    else:  # the oldest gives way
        row = head
        head = (head + 1) % size
    slope[row, 0] = t
    slope[row, 1] = fastest
    s[S_SLOPE_N] = count
    s[S_SLOPE_HEAD] = head
    t0, v0 = slope[head, 0], slope[head, 1]
    if not near or t - t0 <= 0.0 or count < size:
        return
    observed = smaller(p[P_MAX_DECEL], larger(0.0, (v0 - fastest) / (t - t0)))
    s[S_DECEL] += (observed - s[S_DECEL]) * smaller(1.0, h / p[P_DECEL_FILTER])


@kernel
def _calibrate(p: np.ndarray, s: np.ndarray, ax: np.ndarray, omegas: np.ndarray) -> None:
    n = omegas.shape[0]
    total = 0.0
    for i in range(n):
        w = omegas[i]
        if math.isnan(w) or w <= 0.0:
            return
        total += w
    mean = total / n
    s[S_CALIBRATED] = smaller(s[S_CALIBRATED] + 1.0, p[P_CALIBRATION])
    k = 1.0 / s[S_CALIBRATED]
    for i in range(n):
        ax[A_RATIO, i] += k * (mean / omegas[i] - ax[A_RATIO, i])


@kernel
def reference_creep(s: np.ndarray, ax: np.ndarray, axle: int, min_speed: float) -> float:
    """(v_ref - v_axle) / v_ref at the last sample (NaN when either is unknown), positive in
    braking; below ``min_speed`` referred to it instead (as the plant does)."""
    speed = s[S_SPEED]
    w = speed - ax[A_SPEED, axle]  # NaN if either is
    return w / larger(speed, min_speed)


class SpeedReference:
    """Train-speed reference (m/s) from the axle angular speeds (rad/s)."""

    def __init__(
        self,
        wheel_radius_m: float,
        axles: int,
        *,
        max_decel: float = 2.0,
        decel_margin: float = 0.1,
        gain: float = 0.3,
        decel_filter_s: float = 0.5,
        slope_samples: int = 10,
        band_offset: float = 0.3,
        band_ratio: float = 0.01,
        calibration_samples: int = 500,
        max_gap_s: float = 0.5,
    ) -> None:
        """``max_decel`` (m/s^2) bounds the extrapolation; ``decel_margin`` (m/s^2) makes it
        fall a little faster than the train (a low reference is corrected by the next wheel
        that rolls, a high one by none); ``gain``: share of the fastest axle's lead taken per
        sample; ``decel_filter_s``: time constant of the learnt deceleration; ``band_offset``
        + ``band_ratio`` v_ref (m/s): how far below the reference the fastest axle may run
        for its slope to count as the train's."""
        if slope_samples < 1 or calibration_samples < 1:
            raise ValueError("the slope and the calibration need one sample or more")
        self.radius = wheel_radius_m
        self.axles = axles
        self.p = np.zeros(P_SIZE)
        self.p[P_RADIUS], self.p[P_MAX_DECEL], self.p[P_MARGIN] = (
            wheel_radius_m,
            max_decel,
            decel_margin,
        )
        self.p[P_GAIN], self.p[P_DECEL_FILTER] = gain, decel_filter_s
        self.p[P_SLOPE_SAMPLES], self.p[P_CALIBRATION] = slope_samples, calibration_samples
        self.p[P_BAND_OFFSET], self.p[P_BAND_RATIO] = band_offset, band_ratio
        self.p[P_MAX_GAP] = max_gap_s
        self.s = np.zeros(S_SIZE)
        self.s[S_SPEED] = self.s[S_T] = math.nan
        self.ax = np.zeros((A_ROWS, axles))
        self.ax[A_RATIO] = 1.0  # calibrated radius / assumed radius
        self.ax[A_SPEED] = math.nan
        self.slope = np.zeros((slope_samples, 2))

    @property
    def speed(self) -> float | None:
        """The reference, m/s (None until an axle has been valid)."""
        v = self.s[S_SPEED]
        return None if math.isnan(v) else float(v)

    @property
    def decel(self) -> float:
        """The train's deceleration used, m/s^2."""
        return float(self.s[S_DECEL])

    @property
    def anchored(self) -> bool:
        """An axle held the reference up at the last sample."""
        return bool(self.s[S_ANCHORED])

    @property
    def ratios(self) -> list[float]:
        """Calibrated radius / assumed radius, per axle."""
        return [float(r) for r in self.ax[A_RATIO]]

    @property
    def axle_speeds(self) -> list[float | None]:
        """Each axle's calibrated speed at the last sample, m/s (None: invalid)."""
        return [None if math.isnan(v) else float(v) for v in self.ax[A_SPEED]]

    def update(
        self,
        t: float,
        omegas: Sequence[float | None],
        *,
        free_rolling: bool = False,
        decel: float | None = None,
    ) -> float | None:
        """One sample of every axle (rad/s, None or NaN: invalid); returns the reference
        (m/s), None until an axle has been valid. ``free_rolling``: no brake acts, so the
        axles' radius ratios may be learnt; ``decel``: the train's deceleration (m/s^2) if
        the caller knows it, else it is learnt."""
        w = np.array([math.nan if x is None else x for x in omegas], np.float64)
        if w.shape[0] != self.axles:
            raise ValueError(f"{self.axles} axle speeds expected, got {w.shape[0]}")
        v = reference_update(
            self.p, self.s, self.ax, self.slope, t, w, free_rolling,
            math.nan if decel is None else decel,
        )  # fmt: skip
        return None if math.isnan(v) else float(v)

    def slip_velocity(self, axle: int) -> float | None:
        """v_ref - v_axle (m/s) at the last sample; None when either is unknown."""
        w = self.s[S_SPEED] - self.ax[A_SPEED, axle]
        return None if math.isnan(w) else float(w)

    def creep(self, axle: int, min_speed: float = 0.1) -> float | None:
        """(v_ref - v_axle) / v_ref at the last sample, positive in braking; below
        ``min_speed`` referred to it instead (as the plant does)."""
        c = reference_creep(self.s, self.ax, axle, min_speed)
        return None if math.isnan(c) else float(c)
