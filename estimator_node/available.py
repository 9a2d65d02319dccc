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
same instant, and whether mu_hat is valid. Pure: no I/O. Amortised O(1) per update (the window
maximum is a monotonic queue), one compiled kernel (``bench.jit``) over flat state; the bank
calls the same kernels from its own.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from bench.jit import kernel
from estimator_node.reference import SpeedReference, larger, reference_creep, reference_update


@kernel
def law_value(law: np.ndarray, speed: float) -> float:
    """g(v) of a speed law's table (``law[0]`` speeds ascending, ``law[1]`` values),
    interpolated linearly, constant beyond the table (NaN for a NaN speed)."""
    speeds, values = law[0], law[1]
    m = speeds.shape[0]
    if math.isnan(speed):
        return math.nan
    if speed <= speeds[0]:
        return values[0]
    if speed >= speeds[m - 1]:
        return values[m - 1]
    lo, hi = 0, m
    while lo < hi:  # bisect_right
        mid = (lo + hi) // 2
        if speed < speeds[mid]:
            hi = mid
        else:
            lo = mid + 1
    k = lo - 1
    s0, s1 = speeds[k], speeds[k + 1]
    return values[k] + (values[k + 1] - values[k]) * (speed - s0) / (s1 - s0)


class SpeedLaw:
    """g(v): the available adhesion at speed v relative to its value at standstill, tabulated
    and interpolated linearly (constant beyond the table)."""

    def __init__(self, speeds: Iterable[float], relative: Iterable[float]) -> None:
        self.speeds = [float(v) for v in speeds]
        self.relative = [float(g) for g in relative]
        if len(self.speeds) != len(self.relative) or len(self.speeds) < 2:
            raise ValueError("a speed law needs two or more (speed, value) pairs")
        if any(b <= a for a, b in zip(self.speeds, self.speeds[1:], strict=False)):
            raise ValueError("a speed law's speeds must rise")
        #: the table the kernels read: speeds, values
        self.table = np.array([self.speeds, self.relative], np.float64)

    @classmethod
    def flat(cls) -> SpeedLaw:
        """No speed dependence (the peak held as it was seen)."""
        return cls((0.0, 1.0), (1.0, 1.0))

    def __call__(self, speed: float) -> float:
        return float(law_value(self.table, speed))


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


#: the configuration's fields in the order of the kernels' ``c[...]``
CONFIG_SLOTS = (
    "smoothing", "window_s", "drop", "min_drop", "min_creep_rise", "min_slip_rise",
    "min_speed", "flush_drop", "episode_gap_s", "episode_gain", "jump", "max_age_s",
    "max_gap_s",
)  # fmt: skip
(C_SMOOTHING, C_WINDOW, C_DROP, C_MIN_DROP, C_MIN_CREEP_RISE, C_MIN_SLIP_RISE, C_MIN_SPEED,
 C_FLUSH_DROP, C_EPISODE_GAP, C_EPISODE_GAIN, C_JUMP, C_MAX_AGE, C_MAX_GAP) = range(13)  # fmt: skip
# one axle's state, ``st[...]`` (NaN times: none yet). The smoothing is a ring of
# ``smoothing`` (mu, creep) columns, ``sm[0 or 1, k]``; the window a queue of (t, creep, mu,
# speed) rows ``win[lo:hi]``, highest mu first (a monotonic queue)
(V_T, V_SETTLING, V_NORMALISED, V_SPEED, V_LAST_SLIDE, V_SLIDES, V_EPISODE_PEAK, V_BEFORE,
 V_VALID, V_SM_N, V_SM_HEAD, V_LO, V_HI) = range(13)  # fmt: skip
V_SIZE = 13
#: window rows at first (a second's samples at 10 ms, twice over); doubled when full
WINDOW_ROWS = 256


def config_array(config: AvailableConfig) -> np.ndarray:
    if config.smoothing < 1 or not config.window_s >= 0.0:
        raise ValueError("the smoothing needs one sample or more and the window no less than 0 s")
    return np.array([getattr(config, name) for name in CONFIG_SLOTS], np.float64)


def new_state() -> np.ndarray:
    st = np.zeros(V_SIZE)
    st[V_T] = st[V_NORMALISED] = st[V_SPEED] = st[V_LAST_SLIDE] = math.nan
    st[V_EPISODE_PEAK] = st[V_BEFORE] = math.nan
    return st


@kernel
def _at_speed(law: np.ndarray, st: np.ndarray, speed: float) -> float:
    if math.isnan(st[V_NORMALISED]) or math.isnan(speed):
        return math.nan
    return st[V_NORMALISED] * law_value(law, speed)


@kernel
def _restart(st: np.ndarray) -> None:
    st[V_SETTLING] = 0.0
    st[V_SM_N] = st[V_SM_HEAD] = 0.0
    st[V_LO] = st[V_HI] = 0.0


@kernel
def _smooth(st: np.ndarray, sm: np.ndarray, mu: float, creep: float) -> None:
    """Into the smoothing ring; the oldest gives way once it holds ``smoothing``."""
    size = sm.shape[1]
    count, head = int(st[V_SM_N]), int(st[V_SM_HEAD])
    if count < size:
        k = (head + count) % size
        st[V_SM_N] = count + 1
    else:
        k = head
        st[V_SM_HEAD] = (head + 1) % size
    sm[0, k] = mu
    sm[1, k] = creep


@kernel
def _mean(st: np.ndarray, sm: np.ndarray, row: int) -> float:
    """Oldest first, as ``sum`` of the queue it stands for adds them."""
    size = sm.shape[1]
    count, head = int(st[V_SM_N]), int(st[V_SM_HEAD])
    total = 0.0
    for k in range(count):
        total += sm[row, (head + k) % size]
    return total / count


@kernel
def _append(st: np.ndarray, win: np.ndarray, t: float, creep: float, mu: float, v: float) -> None:
    """A row at the window's end (moved down to the start of the buffer first if it ends
    there; the caller leaves room: see ``adhesion_update``)."""
    lo, hi = int(st[V_LO]), int(st[V_HI])
    if hi == win.shape[0]:
        for k in range(hi - lo):
            win[k] = win[lo + k]
        hi -= lo
        lo = 0
        st[V_LO] = 0.0
    win[hi, 0] = t
    win[hi, 1] = creep
    win[hi, 2] = mu
    win[hi, 3] = v
    st[V_HI] = hi + 1


@kernel
def _start_afresh(
    st: np.ndarray, sm: np.ndarray, win: np.ndarray, t: float, speed: float, creep: float, mu: float
) -> None:
    _restart(st)
    _smooth(st, sm, mu, creep)
    _append(st, win, t, creep, mu, speed)


@kernel
def _lower_bound(law: np.ndarray, st: np.ndarray, m: float, speed: float) -> None:
    """The rail gives at least the adhesion in use."""
    if st[V_SLIDES] != 0.0 and m > _at_speed(law, st, speed):
        st[V_NORMALISED] = m / law_value(law, speed)


@kernel
def _slide(c: np.ndarray, st: np.ndarray, t: float, peak: float) -> None:
    """Slide evidence at ``t`` with the window's peak ``peak`` (normalised)."""
    last = st[V_LAST_SLIDE]
    if math.isnan(last) or t - last > c[C_EPISODE_GAP]:
        st[V_SLIDES] += 1.0
        st[V_BEFORE] = st[V_NORMALISED]
        st[V_EPISODE_PEAK] = peak
    else:
        st[V_EPISODE_PEAK] = larger(st[V_EPISODE_PEAK], peak)
    before, peak = st[V_BEFORE], st[V_EPISODE_PEAK]
    if math.isnan(before) or st[V_VALID] == 0.0 or abs(peak - before) > c[C_JUMP] * before:
        st[V_NORMALISED] = peak  # the first slide, or the rail has changed
    else:
        st[V_NORMALISED] = before + c[C_EPISODE_GAIN] * (peak - before)
    st[V_LAST_SLIDE] = t
    st[V_VALID] = 1.0


@kernel
def _observe(
    c: np.ndarray,
    law: np.ndarray,
    st: np.ndarray,
    sm: np.ndarray,
    win: np.ndarray,
    t: float,
    speed: float,
    creep: float,
    mu: float,
) -> None:
    rise = larger(c[C_MIN_CREEP_RISE], c[C_MIN_SLIP_RISE] / larger(speed, c[C_MIN_SPEED]))
    if st[V_SETTLING] != 0.0:
        # just after a change of curve: follow the adhesion down while it still falls at
        # no more creep, so that the new window starts from the new curve
        st[V_SETTLING] -= 1.0
        first = int(st[V_LO])
        if mu < win[first, 2] and creep <= win[first, 1] + rise:
            _start_afresh(st, sm, win, t, speed, creep, mu)
            _lower_bound(law, st, mu, speed)
            return
    _smooth(st, sm, mu, creep)
    m = _mean(st, sm, 0)
    s = _mean(st, sm, 1)
    lo, hi = int(st[V_LO]), int(st[V_HI])
    while hi > lo and win[hi - 1, 2] <= m:
        hi -= 1  # never again the highest: a later sample is higher
    st[V_HI] = hi
    _append(st, win, t, s, m, speed)
    lo, hi = int(st[V_LO]), int(st[V_HI])
    while lo < hi - 1 and win[lo, 0] < t - c[C_WINDOW]:
        lo += 1
    st[V_LO] = lo
    s_top, m_top, v_top = win[lo, 1], win[lo, 2], win[lo, 3]
    if m < m_top - larger(c[C_DROP] * m_top, c[C_MIN_DROP]):
        if s > s_top + rise:
            _slide(c, st, t, m_top / law_value(law, v_top))
        elif m < (1.0 - c[C_FLUSH_DROP]) * m_top:
            # much less adhesion at no more creep: another curve, or the brake let off.
            # Start afresh from this sample (a mean over the change would mix curves).
            _start_afresh(st, sm, win, t, speed, creep, mu)
            st[V_SETTLING] = c[C_SMOOTHING]
            m = mu
    _lower_bound(law, st, m, speed)


@kernel
def adhesion_update(
    c: np.ndarray,
    law: np.ndarray,
    st: np.ndarray,
    sm: np.ndarray,
    win: np.ndarray,
    t: float,
    speed: float,
    creep: float,
    mu: float,
    mu_valid: bool,
) -> tuple[float, bool]:
    """One axle's sample (``speed``, ``creep`` NaN: unknown); returns (available adhesion
    at ``speed``, valid). The window holds one row more at most: a caller grows it
    (:func:`grown_window`) once it is full."""
    usable = mu_valid and not math.isnan(speed) and math.isfinite(mu) and math.isfinite(creep)
    if usable:
        if not math.isnan(st[V_T]) and t - st[V_T] > c[C_MAX_GAP]:
            _restart(st)
        st[V_T] = t
        st[V_SPEED] = speed
        _observe(c, law, st, sm, win, t, speed, creep, mu)
    if not math.isnan(st[V_LAST_SLIDE]):
        st[V_VALID] = 1.0 if t - st[V_LAST_SLIDE] <= c[C_MAX_AGE] else 0.0
    return _at_speed(law, st, st[V_SPEED]), st[V_VALID] != 0.0


def window_full(st: np.ndarray, win: np.ndarray) -> bool:
    return st[V_HI] - st[V_LO] >= win.shape[0]


def grown_window(st: np.ndarray, win: np.ndarray) -> np.ndarray:
    """The window's rows in a buffer twice the size, from its start."""
    lo, hi = int(st[V_LO]), int(st[V_HI])
    grown = np.zeros((2 * win.shape[0], win.shape[1]))
    grown[: hi - lo] = win[lo:hi]
    st[V_LO], st[V_HI] = 0.0, hi - lo
    return grown


class AvailableAdhesion:
    """One axle. Pure: feed (t, speed, creep, mu_hat, valid) every sample, read the
    available adhesion and its validity."""

    def __init__(
        self, config: AvailableConfig | None = None, speed_law: SpeedLaw | None = None
    ) -> None:
        """``speed_law``: g(v), the peak's relative dependence on speed (default flat: the
        estimator assumes no law of the rail; tests/support/available.py measures a Polach
        one for comparison)."""
        self.config = config or AvailableConfig()
        self.law = speed_law or SpeedLaw.flat()
        if not isinstance(self.law, SpeedLaw):
            raise TypeError(f"a speed law is a SpeedLaw table, not {type(self.law).__name__}")
        self._c = config_array(self.config)
        self._st = new_state()
        self._sm = np.zeros((2, self.config.smoothing))
        self._win = np.zeros((WINDOW_ROWS, 4))

    @property
    def normalised(self) -> float:
        """N: the peak divided by g(v) of its speed (NaN before the first slide)."""
        return float(self._st[V_NORMALISED])

    @property
    def speed(self) -> float:
        """The reference speed of the last usable update, m/s."""
        return float(self._st[V_SPEED])

    @property
    def last_slide(self) -> float | None:
        """Time of the last slide evidence."""
        t = self._st[V_LAST_SLIDE]
        return None if math.isnan(t) else float(t)

    @property
    def slides(self) -> int:
        """Episodes seen."""
        return int(self._st[V_SLIDES])

    @property
    def valid(self) -> bool:
        return bool(self._st[V_VALID])

    @property
    def value(self) -> float:
        """The available adhesion at the last update's speed (NaN before the first slide)."""
        return self.at_speed(self.speed)

    def at_speed(self, speed: float) -> float:
        """The estimate carried to another speed (m/s) by the speed law (NaN before the first
        slide or for an unknown speed)."""
        return float(_at_speed(self.law.table, self._st, speed))

    def update(
        self, t: float, speed: float | None, creep: float | None, mu: float, mu_valid: bool
    ) -> tuple[float, bool]:
        """One sample; returns (available adhesion at ``speed``, valid). ``creep`` and
        ``speed`` from the reference (None: unknown), ``mu`` the axle's mu_hat of the same
        instant."""
        value, valid = adhesion_update(
            self._c, self.law.table, self._st, self._sm, self._win, t,
            math.nan if speed is None else speed, math.nan if creep is None else creep,
            mu, bool(mu_valid),
        )  # fmt: skip
        if window_full(self._st, self._win):
            self._win = grown_window(self._st, self._win)
        return float(value), bool(valid)


# the tracker's own state, ``tr[...]``: the latest time of the period's speeds, the rows of
# the periods kept, ``times[lo:hi]`` (with the reference speed and each axle's creep)
TR_GROUP_T, TR_LO, TR_HI = range(3)
TR_SIZE = 3
#: periods kept at first (half a second at 10 ms, five times over); doubled when full
HISTORY_ROWS = 256
#: how far a period's reference may lie before the estimate's time, s
PAIRING_TOLERANCE_S = 0.02


@kernel
def _flush(
    rp: np.ndarray,
    rs: np.ndarray,
    rax: np.ndarray,
    rslope: np.ndarray,
    tr: np.ndarray,
    pending: np.ndarray,
    fresh: np.ndarray,
    times: np.ndarray,
    rows: np.ndarray,
    history_s: float,
    free_rolling: bool,
    decel: float,
) -> None:
    """The period's reference from the axles that sent, and each axle's creep against it,
    into the rows (``rows[k, 0]`` the speed, ``rows[k, 1 + axle]`` the creeps)."""
    n = pending.shape[0]
    t = tr[TR_GROUP_T]
    omegas = np.empty(n)
    for i in range(n):
        omegas[i] = pending[i] if fresh[i] != 0.0 else math.nan
    speed = reference_update(rp, rs, rax, rslope, t, omegas, free_rolling, decel)
    lo, hi = int(tr[TR_LO]), int(tr[TR_HI])
    if hi == times.shape[0]:  # move the rows down to the buffer's start
        for k in range(hi - lo):
            times[k] = times[lo + k]
            for j in range(n + 1):
                rows[k, j] = rows[lo + k, j]
        hi -= lo
        lo = 0
    times[hi] = t
    rows[hi, 0] = speed
    for i in range(n):
        rows[hi, 1 + i] = reference_creep(rs, rax, i, 0.1)
    hi += 1
    while lo < hi - 1 and times[lo] < t - history_s:
        lo += 1
    tr[TR_LO], tr[TR_HI] = lo, hi
    for i in range(n):
        fresh[i] = 0.0
    tr[TR_GROUP_T] = 0.0


@kernel
def tracker_speed(
    rp: np.ndarray,
    rs: np.ndarray,
    rax: np.ndarray,
    rslope: np.ndarray,
    tr: np.ndarray,
    pending: np.ndarray,
    fresh: np.ndarray,
    times: np.ndarray,
    rows: np.ndarray,
    history_s: float,
    axle: int,
    t: float,
    omega: float,
    free_rolling: bool,
    decel: float,
) -> bool:
    """An axle's speed sample (see :meth:`AvailableTracker.speed`); True when the rows are
    so full that the next sample could overfill them (the caller grows them)."""
    if fresh[axle] != 0.0:
        _flush(rp, rs, rax, rslope, tr, pending, fresh, times, rows, history_s, free_rolling, decel)
    pending[axle] = omega
    fresh[axle] = 1.0
    tr[TR_GROUP_T] = larger(tr[TR_GROUP_T], t)
    complete = True
    for i in range(pending.shape[0]):
        if fresh[i] == 0.0:
            complete = False
    if complete:
        _flush(rp, rs, rax, rslope, tr, pending, fresh, times, rows, history_s, free_rolling, decel)
    return tr[TR_HI] - tr[TR_LO] >= times.shape[0] - 2


@kernel
def tracker_estimate(
    tr: np.ndarray,
    times: np.ndarray,
    rows: np.ndarray,
    c: np.ndarray,
    law: np.ndarray,
    st: np.ndarray,
    sm: np.ndarray,
    win: np.ndarray,
    latest: np.ndarray,
    axle: int,
    t: float,
    mu: float,
    mu_valid: bool,
) -> tuple[float, bool, bool]:
    """The axle's mu estimate of time ``t`` with the creep of the last period at or before
    it (within :data:`PAIRING_TOLERANCE_S`); returns its available adhesion, whether that is
    valid, and whether the axle's window is full (the caller grows it)."""
    lo, hi = int(tr[TR_LO]), int(tr[TR_HI])
    a, b = lo, hi
    while a < b:  # bisect_right over times[lo:hi]
        mid = (a + b) // 2
        if t < times[mid]:
            b = mid
        else:
            a = mid + 1
    k = a - 1
    speed = creep = math.nan
    if k >= lo and t - times[k] <= PAIRING_TOLERANCE_S:
        speed = rows[k, 0]
        creep = rows[k, 1 + axle]
    value, valid = adhesion_update(
        c, law, st[axle], sm[axle], win[axle], t, speed, creep, mu, mu_valid
    )
    latest[axle, 0] = value
    latest[axle, 1] = 1.0 if valid else 0.0
    return value, valid, st[axle, V_HI] - st[axle, V_LO] >= win.shape[1]


class AvailableTracker:
    """The available adhesion of every axle as the bank's samples come: the train-speed
    reference from each sample period's axle speeds, each axle's creep against it, and the
    estimate of each axle's mu paired with the creep of the instant it is of.

    Speeds arrive one axle at a time; a period's reference is made once every axle has sent
    (or when an axle sends again first: its frame of the period was lost). Flat state for
    the kernels (:func:`tracker_speed`, :func:`tracker_estimate`), which the bank's own call."""

    def __init__(
        self,
        reference: SpeedReference,
        axles: int,
        *,
        config: AvailableConfig | None = None,
        speed_law: SpeedLaw | None = None,
        history_s: float = 0.5,
    ) -> None:
        self.reference = reference
        self.axles = axles
        self.config = config or AvailableConfig()
        self.law = speed_law or SpeedLaw.flat()
        if not isinstance(self.law, SpeedLaw):
            raise TypeError(f"a speed law is a SpeedLaw table, not {type(self.law).__name__}")
        self.history_s = history_s
        self.c = config_array(self.config)
        self.tr = np.zeros(TR_SIZE)
        self.pending = np.zeros(axles)
        self.fresh = np.zeros(axles)
        self.times = np.zeros(HISTORY_ROWS)
        self.rows = np.zeros((HISTORY_ROWS, 1 + axles))
        self.st = np.array([new_state() for _ in range(axles)])
        self.sm = np.zeros((axles, 2, self.config.smoothing))
        self.win = np.zeros((axles, WINDOW_ROWS, 4))
        self.latest_values = np.zeros((axles, 2))
        self.latest_values[:, 0] = math.nan

    @property
    def latest(self) -> list[tuple[float, bool]]:
        """Each axle's last (available adhesion, valid)."""
        return [(float(v), bool(ok)) for v, ok in self.latest_values]

    def speed(
        self, axle: int, t: float, omega: float, *, free_rolling: bool, decel: float | None
    ) -> None:
        """An axle's speed sample (rad/s); ``free_rolling``: no brake acts (the axles' radii
        may be compared); ``decel``: the train's deceleration, m/s^2, if known."""
        ref = self.reference
        full = tracker_speed(
            ref.p, ref.s, ref.ax, ref.slope, self.tr, self.pending, self.fresh, self.times,
            self.rows, self.history_s, axle, t, omega, free_rolling,
            math.nan if decel is None else decel,
        )  # fmt: skip
        if full:
            self.grow_history()

    def estimate(self, axle: int, t: float, mu: float, mu_valid: bool) -> tuple[float, bool]:
        """The axle's mu estimate of time ``t``; returns its available adhesion and whether
        it is valid."""
        value, valid, full = tracker_estimate(
            self.tr, self.times, self.rows, self.c, self.law.table, self.st, self.sm, self.win,
            self.latest_values, axle, t, mu, mu_valid,
        )  # fmt: skip
        if full:
            self.grow_window()
        return float(value), bool(valid)

    def grow_history(self) -> None:
        """The periods' rows in buffers twice the size (a kernel said they were full)."""
        lo, hi = int(self.tr[TR_LO]), int(self.tr[TR_HI])
        times = np.zeros(2 * self.times.shape[0])
        rows = np.zeros((times.shape[0], self.rows.shape[1]))
        times[: hi - lo] = self.times[lo:hi]
        rows[: hi - lo] = self.rows[lo:hi]
        self.times, self.rows = times, rows
        self.tr[TR_LO], self.tr[TR_HI] = 0.0, hi - lo

    def grow_window(self) -> None:
        """Every axle's window in a buffer twice the size (a kernel said one was full)."""
        win = np.zeros((self.axles, 2 * self.win.shape[1], 4))
        for i in range(self.axles):
            win[i] = grown_window(self.st[i], self.win[i])
        self.win = win
