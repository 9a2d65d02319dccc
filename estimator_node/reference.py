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

Pure: no I/O, no clock; a few microseconds per update.
"""

from __future__ import annotations

import math
from collections.abc import Sequence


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
        self.radius = wheel_radius_m
        self.axles = axles
        self.max_decel = max_decel
        self.margin = decel_margin
        self.gain = gain
        self.decel_filter_s = decel_filter_s
        self.slope_samples = slope_samples
        self.band_offset = band_offset
        self.band_ratio = band_ratio
        self.calibration_samples = calibration_samples
        self.max_gap_s = max_gap_s
        self.ratios = [1.0] * axles  # calibrated radius / assumed radius, per axle
        self._calibrated = 0
        self.speed: float | None = None  # the reference, m/s
        self.decel = 0.0  # the train's deceleration used, m/s^2
        self.anchored = False  # an axle held the reference up at the last sample
        self.axle_speeds: list[float | None] = [None] * axles  # calibrated, m/s
        self._recent: list[list[float]] = [[] for _ in range(axles)]
        self._fastest: list[tuple[float, float]] = []  # (t, fastest axle), for its slope
        self._t: float | None = None

    def update(
        self,
        t: float,
        omegas: Sequence[float | None],
        *,
        free_rolling: bool = False,
        decel: float | None = None,
    ) -> float | None:
        """One sample of every axle (rad/s, None: invalid); returns the reference (m/s), None
        until an axle has been valid. ``free_rolling``: no brake acts, so the axles'
        radius ratios may be learnt; ``decel``: the train's deceleration (m/s^2) if the
        caller knows it, else it is learnt."""
        if free_rolling:
            self._calibrate(omegas)
        speeds: list[float | None] = [None] * self.axles
        fastest = -math.inf
        for i, omega in enumerate(omegas):
            if omega is None:
                self._recent[i].clear()
                continue
            v = omega * self.radius * self.ratios[i]
            speeds[i] = v
            recent = self._recent[i]
            recent.append(v)
            if len(recent) > 3:
                del recent[0]
            if len(recent) == 3:
                a, b, c = recent
                v = max(min(a, b), min(max(a, b), c))  # median of three
            fastest = max(fastest, v)
        self.axle_speeds = speeds
        if fastest == -math.inf:
            return self.speed  # nothing valid: hold
        h = 0.0 if self._t is None else t - self._t
        self._t = t
        if self.speed is None or h > self.max_gap_s or h < 0.0:
            self.speed = fastest
            self.anchored = True
            self._fastest = [(t, fastest)]
            return self.speed
        if decel is not None:
            self.decel = min(self.max_decel, max(0.0, decel))
        predicted = self.speed - self.decel * h
        follow = predicted + self.gain * (fastest - predicted)
        floor = self.speed - min(self.max_decel, self.decel + self.margin) * h
        self.anchored = follow >= floor
        self.speed = max(0.0, follow if self.anchored else floor)
        if decel is None:
            band = self.band_offset + self.band_ratio * self.speed
            self._learn_decel(t, fastest, h, fastest >= self.speed - band)
        return self.speed

    def _learn_decel(self, t: float, fastest: float, h: float, near: bool) -> None:
        """The fastest axle's slope as the train's deceleration, while it runs near the
        reference (over ``slope_samples``: one sample's difference would be all noise)."""
        history = self._fastest
        history.append((t, fastest))
        if len(history) > self.slope_samples:
            del history[0]
        t0, v0 = history[0]
        if not near or t - t0 <= 0.0 or len(history) < self.slope_samples:
            return
        observed = min(self.max_decel, max(0.0, (v0 - fastest) / (t - t0)))
        self.decel += (observed - self.decel) * min(1.0, h / self.decel_filter_s)

    def _calibrate(self, omegas: Sequence[float | None]) -> None:
        if any(w is None or w <= 0.0 for w in omegas):
            return
        mean = sum(omegas) / len(omegas)  # type: ignore[arg-type]
        self._calibrated = min(self._calibrated + 1, self.calibration_samples)
        k = 1.0 / self._calibrated
        for i, omega in enumerate(omegas):
            self.ratios[i] += k * (mean / omega - self.ratios[i])  # type: ignore[operator]

    def slip_velocity(self, axle: int) -> float | None:
        """v_ref - v_axle (m/s) at the last sample; None when either is unknown."""
        v = self.axle_speeds[axle]
        if v is None or self.speed is None:
            return None
        return self.speed - v

    def creep(self, axle: int, min_speed: float = 0.1) -> float | None:
        """(v_ref - v_axle) / v_ref at the last sample, positive in braking; below
        ``min_speed`` referred to it instead (as the plant does)."""
        w = self.slip_velocity(axle)
        if w is None:
            return None
        return w / max(self.speed, min_speed)  # type: ignore[type-var]
