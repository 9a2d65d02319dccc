"""The available adhesion of one axle, estimated online: the peak of its adhesion-creep
curve at the present speed, from the (creep, mu_hat) pairs the estimator sees.

What a wheel-slide protection needs is how much adhesion the rail *could* give, not only how
much the wheel uses. That is observable only when the wheel has been driven to the peak of
its curve and past it: below the peak every pair lies on the rising branch, whose height
says little about where it will turn (on a low-adhesion rail the pairs of a high-adhesion
stop would look the same until they stop rising). So the estimate is valid only once a slide
has shown the peak, and it is kept up to date by the next slides.

Method: **peak of the last slides, held between them.**

* **Slide evidence**, per sample: the smoothed adhesion (mean of the last ``smoothing``
  mu_hat) has fallen ``drop`` below the highest smoothed adhesion of the last ``window_s``
  *while the creep rose* past the creep of that highest pair by ``min_creep_rise`` (and by
  ``min_slip_rise`` / v, so that 0.05 rad/s of speed noise, several per cent of creep at
  walking pace, is no rise). Less adhesion at more creep happens only on the falling branch:
  the highest pair of the window was the peak (or just below it), and it is a measurement of
  the available adhesion. The fall must also exceed ``min_drop`` in absolute terms: a wheel
  whose brake the WSP has vented runs at mu ~ 0.01, where 5 % is noise. A large fall
  (``flush_drop``) *without* the rise is no slide but a change of curve or of brake force
  (the adhesion zone changed under the wheel, the brake was released): the window and the
  smoothing start afresh and follow the adhesion down while it keeps falling, so that a
  peak of the old curve is never taken for one of the new (the ``adhesion_drop`` scenario:
  the first slide on the low rail would otherwise report the high rail's adhesion in use).
  This needs mu_hat paired with the creep of the instant it stands for: the estimator's
  filter lags the speeds by ~40 ms, and paired sample by sample a zone change shows the
  adhesion fall and the creep rise together, like a slide.
* **An episode** is a run of evidence without a pause of ``episode_gap_s``; its peak is the
  highest window maximum it saw. The estimate moves ``episode_gain`` (a half) of the way to
  it, which averages the noise of single peaks over a few slides, and all the way when the
  peak differs from the estimate by more than ``jump`` (10 %): the rail has changed, and the
  last slide is then the only information about it.
* **Between slides** the rail does not change but the speed does, and the peak may with it
  (on a Polach rail the peak at 250 km/h is about 0.7 of its value at walking pace). The
  estimate is stored as the peak at a reference speed, N = mu_peak / g(v_peak), and read
  out as N g(v) at the present speed, with a speed law g (:class:`SpeedLaw`). The
  estimator's default is flat: it assumes no law of the rail it does not know (an estimator
  that carried the plant's Polach law would be told the answer). Measured on the training
  runs (seeds 31), p95 2.5-2.8 % on C1 / C4 / C5 with the flat law, 1.5-2.3 % with the
  Polach law of the vehicle's contact (``tests/support/available.py``, ``--law``): the
  slides come often enough that the law matters little.
* **A lower bound**: the rail gives at least what the wheel uses, so when the smoothed
  adhesion in use exceeds the estimate, the estimate is raised to it.
* **Forgetting**: each slide replaces the last one; the estimate expires (``valid`` False)
  ``max_age_s`` after the last slide evidence. When adhesion improves the wheels stop
  sliding and the estimate can only rise by the lower bound: past ``max_age_s`` it is no
  longer trusted.

Why not a curve fit: a Polach fit of the whole curve (five parameters) to the pairs was the
alternative. It needs the creep itself to be right, and on a fully braked car it is not: the
reference is the fastest axle, which creeps too (about 0.3 % of speed under the adaptive WSP,
a third of the peak creep of a low-adhesion rail at speed). The peak's *height* does not
depend on that offset, and the evidence above uses only creep *differences*. On the training
runs (closed loop, seeds 31-34, C1/C4/C5/adhesion_drop with both WSPs) the peak-hold's p95
error was 2-3.5 %, of the order of the noise of mu_hat itself, which leaves a fit little to
gain.

Inputs, per sample: the time, the reference speed (m/s) and the axle's creep against it (see
:mod:`estimator_node.reference`), the estimated adhesion mu_hat paired with the creep of the
same instant, and whether mu_hat is valid. Pure: no I/O, a few microseconds per update
(amortised O(1): the window maximum is a monotonic queue).
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from estimator_node.reference import SpeedReference


class SpeedLaw:
    """g(v): the available adhesion at speed v relative to its value at standstill, tabulated
    and interpolated linearly (constant beyond the table)."""

    def __init__(self, speeds: Iterable[float], relative: Iterable[float]) -> None:
        self.speeds = list(speeds)
        self.relative = list(relative)
        if len(self.speeds) != len(self.relative) or len(self.speeds) < 2:
            raise ValueError("a speed law needs two or more (speed, value) pairs")

    @classmethod
    def flat(cls) -> SpeedLaw:
        """No speed dependence (the peak held as it was seen)."""
        return cls((0.0, 1.0), (1.0, 1.0))

    def __call__(self, speed: float) -> float:
        speeds, values = self.speeds, self.relative
        if speed <= speeds[0]:
            return values[0]
        if speed >= speeds[-1]:
            return values[-1]
        k = bisect.bisect_right(speeds, speed) - 1
        s0, s1 = speeds[k], speeds[k + 1]
        return values[k] + (values[k + 1] - values[k]) * (speed - s0) / (s1 - s0)


@dataclass(frozen=True)
class AvailableConfig:
    """Defaults chosen on the training runs (seeds 31-34, see tests/support/available.py)."""

    smoothing: int = 5  # samples of mu_hat and creep averaged
    window_s: float = 1.0  # how far back the peak of a slide is looked for
    drop: float = 0.05  # adhesion this share below the window's highest ...
    min_drop: float = 0.003  # ... and at least this much below (mu_hat's noise: a wheel
    # whose brake is off, at mu 0.01, shows 5 % falls from noise alone) ...
    min_creep_rise: float = 0.002  # ... at this much more creep ...
    min_slip_rise: float = 0.1  # ... and this much more slip velocity (m/s): a slide
    min_speed: float = 0.5  # m/s: slower, the slip rise is referred to this speed
    flush_drop: float = 0.15  # adhesion this share below the window's highest at no more
    # creep empties the window (a new curve); well above mu_hat's noise
    episode_gap_s: float = 0.5  # evidence this far apart belongs to separate slides
    episode_gain: float = 0.5  # share of a new slide's peak taken into the estimate ...
    jump: float = 0.1  # ... all of it when it differs from the estimate by more than this
    max_age_s: float = 20.0  # the estimate expires this long after the last slide
    max_gap_s: float = 0.25  # an input gap this long restarts the smoothing and window


class AvailableAdhesion:
    """One axle. Pure: feed (t, speed, creep, mu_hat, valid) every sample, read the
    available adhesion and its validity."""

    def __init__(
        self,
        config: AvailableConfig | None = None,
        speed_law: Callable[[float], float] | None = None,
    ) -> None:
        """``speed_law``: g(v), the peak's relative dependence on speed (default flat: the
        estimator assumes no law of the rail; tests/support/available.py measures a Polach
        one for comparison)."""
        self.config = config or AvailableConfig()
        self.law = speed_law or SpeedLaw.flat()
        c = self.config
        self._mu: deque[float] = deque(maxlen=c.smoothing)
        self._creep: deque[float] = deque(maxlen=c.smoothing)
        self._window: deque[tuple[float, float, float, float]] = deque()  # (t, creep, mu, v)
        self._t: float | None = None
        self._settling = 0  # samples left to follow a change of curve down
        self.normalised = math.nan  # N: the peak divided by g(v) of its speed
        self.speed = math.nan  # the reference speed of the last update, m/s
        self.last_slide: float | None = None  # time of the last slide evidence
        self.slides = 0  # episodes seen
        self._episode_peak = math.nan  # N of the highest peak of the current episode
        self._before_episode = math.nan  # N before the current episode began
        self.valid = False

    @property
    def value(self) -> float:
        """The available adhesion at the last update's speed (NaN before the first slide)."""
        return self.at_speed(self.speed)

    def at_speed(self, speed: float) -> float:
        """The estimate carried to another speed (m/s) by the speed law (NaN before the first
        slide or for an unknown speed)."""
        if math.isnan(self.normalised) or math.isnan(speed):
            return math.nan
        return self.normalised * self.law(speed)

    def update(
        self, t: float, speed: float | None, creep: float | None, mu: float, mu_valid: bool
    ) -> tuple[float, bool]:
        """One sample; returns (available adhesion at ``speed``, valid). ``creep`` and
        ``speed`` from the reference (None: unknown), ``mu`` the axle's mu_hat of the same
        instant."""
        c = self.config
        usable = (
            mu_valid
            and speed is not None
            and creep is not None
            and math.isfinite(mu)
            and math.isfinite(creep)
        )
        if usable:
            if self._t is not None and t - self._t > c.max_gap_s:
                self._restart()
            self._t = t
            self.speed = speed
            self._observe(t, speed, creep, mu)
        if self.last_slide is not None:
            self.valid = t - self.last_slide <= c.max_age_s
        return self.value, self.valid

    def _restart(self) -> None:
        self._settling = 0
        self._mu.clear()
        self._creep.clear()
        self._window.clear()

    def _observe(self, t: float, speed: float, creep: float, mu: float) -> None:
        c = self.config
        rise = max(c.min_creep_rise, c.min_slip_rise / max(speed, c.min_speed))
        window = self._window
        if self._settling:
            # just after a change of curve: follow the adhesion down while it still falls
            # at no more creep, so that the new window starts from the new curve
            self._settling -= 1
            _, s_first, m_first, _ = window[0]
            if mu < m_first and creep <= s_first + rise:
                self._start_afresh(t, speed, creep, mu)
                self._lower_bound(mu, speed)
                return
        self._mu.append(mu)
        self._creep.append(creep)
        m = sum(self._mu) / len(self._mu)
        s = sum(self._creep) / len(self._creep)
        while window and window[-1][2] <= m:
            window.pop()  # never again the highest: a later sample is higher
        window.append((t, s, m, speed))
        while window[0][0] < t - c.window_s:
            window.popleft()
        _, s_top, m_top, v_top = window[0]
        if m < m_top - max(c.drop * m_top, c.min_drop):
            if s > s_top + rise:
                self._slide(t, m_top / self.law(v_top))
            elif m < (1.0 - c.flush_drop) * m_top:
                # much less adhesion at no more creep: another curve, or the brake let off.
                # Start afresh from this sample (a mean over the change would mix curves).
                self._start_afresh(t, speed, creep, mu)
                self._settling = c.smoothing
                m = mu
        self._lower_bound(m, speed)

    def _start_afresh(self, t: float, speed: float, creep: float, mu: float) -> None:
        self._restart()
        self._mu.append(mu)
        self._creep.append(creep)
        self._window.append((t, creep, mu, speed))

    def _lower_bound(self, m: float, speed: float) -> None:
        """The rail gives at least the adhesion in use."""
        if self.slides and m > self.at_speed(speed):
            self.normalised = m / self.law(speed)

    def _slide(self, t: float, peak: float) -> None:
        """Slide evidence at ``t`` with the window's peak ``peak`` (normalised)."""
        c = self.config
        if self.last_slide is None or t - self.last_slide > c.episode_gap_s:
            self.slides += 1
            self._before_episode = self.normalised
            self._episode_peak = peak
        else:
            self._episode_peak = max(self._episode_peak, peak)
        before = self._before_episode
        peak = self._episode_peak
        if math.isnan(before) or not self.valid or abs(peak - before) > c.jump * before:
            self.normalised = peak  # the first slide, or the rail has changed
        else:
            self.normalised = before + c.episode_gain * (peak - before)
        self.last_slide = t
        self.valid = True


class AvailableTracker:
    """The available adhesion of every axle as the bank's samples come: the train-speed
    reference from each sample period's axle speeds, each axle's creep against it, and the
    estimate of each axle's mu paired with the creep of the instant it is of.

    Speeds arrive one axle at a time; a period's reference is made once every axle has sent
    (or when an axle sends again first: its frame of the period was lost). ``pairing_lag_s``:
    how much older than its stated time a method's estimate is (a causal filter's lag; 0 for
    the fixed-lag method, whose estimate is of exactly its stated time)."""

    def __init__(
        self,
        reference: SpeedReference,
        axles: int,
        *,
        config: AvailableConfig | None = None,
        speed_law: Callable[[float], float] | None = None,
        history_s: float = 0.5,
    ) -> None:
        self.reference = reference
        self.axles = axles
        self.estimators = [AvailableAdhesion(config, speed_law) for _ in range(axles)]
        self.history_s = history_s
        self._pending: list[float | None] = [None] * axles
        self._fresh = [False] * axles
        self._group_t = 0.0
        # (time, reference speed, creep per axle) of each period, oldest first
        self._times: deque[float] = deque()
        self._rows: deque[tuple[float | None, list[float | None]]] = deque()
        self.latest: list[tuple[float, bool]] = [(math.nan, False)] * axles

    def speed(
        self, axle: int, t: float, omega: float, *, free_rolling: bool, decel: float | None
    ) -> None:
        """An axle's speed sample (rad/s); ``free_rolling``: no brake acts (the axles' radii
        may be compared); ``decel``: the train's deceleration, m/s^2, if known."""
        if self._fresh[axle]:
            self._flush(free_rolling, decel)
        self._pending[axle] = omega
        self._fresh[axle] = True
        self._group_t = max(self._group_t, t)
        if all(self._fresh):
            self._flush(free_rolling, decel)

    def _flush(self, free_rolling: bool, decel: float | None) -> None:
        t = self._group_t
        omegas = [w if fresh else None for w, fresh in zip(self._pending, self._fresh, strict=True)]
        ref = self.reference
        speed = ref.update(t, omegas, free_rolling=free_rolling, decel=decel)
        self._times.append(t)
        self._rows.append((speed, [ref.creep(i) for i in range(self.axles)]))
        while self._times and self._times[0] < t - self.history_s:
            self._times.popleft()
            self._rows.popleft()
        self._fresh = [False] * self.axles
        self._group_t = 0.0

    def estimate(self, axle: int, t: float, mu: float, mu_valid: bool) -> tuple[float, bool]:
        """The axle's mu estimate of time ``t``; returns its available adhesion and whether
        it is valid."""
        k = bisect.bisect_right(self._times, t) - 1
        speed, creep = (None, None)
        if k >= 0 and t - self._times[k] <= 0.02:
            speed, creeps = self._rows[k]
            creep = creeps[axle]
        out = self.estimators[axle].update(t, speed, creep, mu, mu_valid)
        self.latest[axle] = out
        return out
