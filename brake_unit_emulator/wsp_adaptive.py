"""Adaptive wheel-slide protection: a learnt adhesion level per axle, slip regulation on
Smith-predicted speeds, and a pressure servo instead of bang-bang vent / refill.

Why: on the bench the axle speeds reach the WSP one gateway latency late and its valves act
on the plant one latency later, so a slide is seen ~0.2 s after it began. A WSP that vents
on a threshold and refills blindly lets every slide run deep (far down the falling branch of
the force-creep curve) and then under-brakes while the wheel spins back up. This one keeps
each axle's brake force just below the adhesion the rail gave the last time the wheel let go,
so the wheel rides on the stable rising branch near the peak, and only small slides remain.

Per axle, every speed sample (10 ms), with the loop delay D (speed in, pressure out):

* slip velocity w = v_ref - v (v_ref as in the classic WSP: the fastest valid axle, or,
  when every axle is slower, extrapolated at the train's deceleration d plus a margin);
* the axle's acceleration a, least-squares slope of the last ``slope_samples`` speeds;
* the creep force the rail transmits, F = k P(t - D - lag) + m_w a (k: brake force per kPa at
  the nominal pad friction, P(t - D - lag) the unit's own cylinder pressure behind the
  acceleration now observed, m_w = I / R^2), :func:`creep_force`; the train's deceleration
  d is their sum over the load-weighed mass (:func:`train_deceleration`);
* the slip one loop delay ahead (:func:`predicted_slip`, a Smith predictor on the pressures
  the unit applied since): w_p = w + (-a - d) D + (k / m_w) integral_{t-D}^{t} (P - P(t-D)).

Control law (:func:`pressure_command`): the cylinder pressure is servoed
(:func:`servo_valve`: FILL below the command by ``fill_band_kpa``, VENT above it by
``vent_band_kpa``, HOLD in between) to

    P_cmd = min(L, (F - m_w (d + (w_p - w_set(v_ref)) / recover_time_s)) / k)   recovering
    P_cmd = L                                                                 at the level

where L is the axle's learnt level: on each slide onset, ``1 - level_margin`` of the highest
creep force seen over the last ``peak_window_s`` (the peak the wheel just passed), over k.
While the wheel holds at the level, L creeps up (:func:`level_creep_rate`: ``level_creep``
per second right after the onset, one more such rate every ``creep_ramp_s``): the adhesion
grows as the train slows, and the next onset re-learns it. Below ``creep_min_speed`` the level
is held: there a slide locks the wheel faster than the loop delay lets the WSP see it. The
recovery term is a slip regulator linearised by the measured creep force: with a constant
creep force it brings the predicted slip back to the set point w_set = ``set_offset`` +
``set_ratio`` v_ref (about the slip of the adhesion peak of a low-adhesion rail; at most
``set_max_creep`` v_ref) at the rate 1 / ``recover_time_s``.
Because it acts on the predicted slip, it refills as soon as the pressures already applied
will have saved the wheel, not 0.2 s later.

Onset (:func:`slide_onset`): observed slip above w_set(v_ref), or the axle decelerating
``onset_decel`` beyond the train with a slip above ``onset_min_slip``. Recovered
(:func:`recovered`): predicted and observed slip both below w_set.

Per-axle states (valves):

===========  =============================================  ===========  ==============
from         event                                          to           valve
===========  =============================================  ===========  ==============
ROLLING      onset (learn L)                                RECOVERING   FILL
RECOVERING   recovered (a slide cycle is counted)           LEVEL        servo to P_cmd
LEVEL        onset (re-learn L)                             RECOVERING   servo to L
LEVEL        L above the cylinder, valve in FILL, slip      ROLLING
             below w_set, for ``release_s``
===========  =============================================  ===========  ==============

Before the table, any state goes to ROLLING (FILL, L forgotten) when the train is not braking
or v_ref is below ``min_speed`` (the train must be able to stop).

Safety (as the classic WSP): an axle whose speed is invalid is never vented: for the first
``bridge_s`` of the outage an axle the WSP acts on holds its pressure, after that (or at once
for a rolling axle) it fills and goes to ROLLING. A wheel may not be kept below the reference
(slip above the re-adhesion threshold ``fill_offset`` + ``fill_ratio`` v_ref) with its valve
out of FILL for more than ``safety_time_s`` (:func:`watchdog`); the axle then fills and may
not be acted on for ``inhibit_s``.
"""

from __future__ import annotations

import enum
import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from bench.jit import kernel
from brake_unit_emulator.pneumatics import FILL, HOLD, VENT, Valve
from brake_unit_emulator.slide import (  # the same rules as the classic WSP's
    reference_speed,
    safety_timer,
    speed_outage,
    watchdog,  # noqa: F401 (the adaptive WSP's own pieces include it)
)


class Mode(enum.IntEnum):
    ROLLING = 0
    RECOVERING = 1
    LEVEL = 2


@dataclass(frozen=True)
class AdaptiveConfig:
    wheel_radius_m: float
    axles: int
    #: the axle speeds' period: the DBC's AxleSpeed cycle time
    sample_s: float
    # slip set point (m/s), about the adhesion peak's slip velocity on a low-adhesion rail
    set_offset: float = 0.2
    set_ratio: float = 0.008
    set_max_creep: float = 0.15  # at walking pace the set point is at most this creep
    onset_decel: float = 1.5  # m/s^2 beyond the train's
    onset_slip_fraction: float = 0.5  # a deceleration onset needs this fraction of w_set
    noise_sigmas: float = 3.0  # onset thresholds raised by this many noise deviations
    noise_filter_s: float = 2.0  # time constant of the speed-noise estimate
    recover_time_s: float = 0.25  # slip regulator's time constant
    level_margin: float = 0.04  # the level stays this far below the learnt peak
    peak_window_s: float = 1.0
    level_creep: float = 0.01  # 1/s, right after an onset ...
    creep_ramp_s: float = 5.0  # ... and one more such rate every this long without one
    creep_min_speed: float = 3.0  # m/s: slower, the level is held (a slide would outrun
    # the loop delay: the wheel locks within ~0.2 s)
    release_s: float = 3.0
    fill_band_kpa: float = 3.0
    vent_band_kpa: float = 6.0
    slope_samples: int = 8
    force_samples: int = 5  # creep force estimates averaged
    max_decel: float = 1.6
    decel_margin: float = 0.15
    decel_filter_s: float = 0.3
    observe_min_speed: float = 0.5
    min_speed: float = 0.6
    fill_offset: float = 0.25  # re-adhesion threshold (the watchdog's "below the reference")
    fill_ratio: float = 0.005
    bridge_s: float = 0.2
    safety_time_s: float = 8.0
    inhibit_s: float = 1.5
    loop_delay_s: float = 0.0
    inertia_kgm2: float = 140.0
    newton_per_kpa: float = 144.5
    pad_friction: float = 0.35

    @property
    def brake_n_per_kpa(self) -> float:
        """k: brake force at the tread per kPa, at the nominal pad friction."""
        return self.newton_per_kpa * self.pad_friction

    @property
    def wheel_mass_kg(self) -> float:
        """m_w = I / R^2: the wheelset's inertia seen at the tread."""
        return self.inertia_kgm2 / self.wheel_radius_m**2

    @functools.cached_property
    def numbers(self) -> np.ndarray:
        """The configuration as the compiled pieces take it (``cfg[K_...]``)."""
        values = [getattr(self, name) for name in _CONFIG_FIELDS]
        return np.array([*values, self.brake_n_per_kpa, self.wheel_mass_kg], np.float64)


_CONFIG_FIELDS = (
    "wheel_radius_m", "axles", "set_offset", "set_ratio", "set_max_creep", "onset_decel",
    "onset_slip_fraction", "noise_sigmas", "noise_filter_s", "recover_time_s", "level_margin",
    "peak_window_s", "level_creep", "creep_ramp_s", "creep_min_speed", "release_s",
    "fill_band_kpa", "vent_band_kpa", "slope_samples", "force_samples", "max_decel",
    "decel_margin", "decel_filter_s", "observe_min_speed", "min_speed", "fill_offset",
    "fill_ratio", "bridge_s", "safety_time_s", "inhibit_s", "loop_delay_s", "sample_s",
)  # fmt: skip
(K_RADIUS, K_AXLES, K_SET_OFFSET, K_SET_RATIO, K_SET_MAX_CREEP, K_ONSET_DECEL,
 K_ONSET_SLIP_FRACTION, K_NOISE_SIGMAS, K_NOISE_FILTER, K_RECOVER_TIME, K_LEVEL_MARGIN,
 K_PEAK_WINDOW, K_LEVEL_CREEP, K_CREEP_RAMP, K_CREEP_MIN_SPEED, K_RELEASE, K_FILL_BAND,
 K_VENT_BAND, K_SLOPE_SAMPLES, K_FORCE_SAMPLES, K_MAX_DECEL, K_DECEL_MARGIN, K_DECEL_FILTER,
 K_OBSERVE_MIN_SPEED, K_MIN_SPEED, K_FILL_OFFSET, K_FILL_RATIO, K_BRIDGE, K_SAFETY_TIME,
 K_INHIBIT, K_LOOP_DELAY, K_SAMPLE, K_BRAKE_N_PER_KPA, K_WHEEL_MASS) = range(34)  # fmt: skip


# -- pure pieces (compiled; the config as ``AdaptiveConfig.numbers``) ------------------------

_FILL, _HOLD, _VENT = FILL.value, HOLD.value, VENT.value
_VALVES = {v.value: v for v in Valve}


@kernel
def _slip_setpoint(cfg: np.ndarray, v_ref: float) -> float:
    return min(cfg[K_SET_OFFSET] + cfg[K_SET_RATIO] * v_ref, cfg[K_SET_MAX_CREEP] * v_ref)


def slip_setpoint(config: AdaptiveConfig, v_ref: float) -> float:
    """w_set (m/s): the slip velocity the regulator brings a sliding wheel back to; near
    standstill a fixed slip velocity would be most of the speed."""
    return _slip_setpoint(config.numbers, v_ref)


@kernel
def _readhesion_threshold(cfg: np.ndarray, v_ref: float) -> float:
    return cfg[K_FILL_OFFSET] + cfg[K_FILL_RATIO] * v_ref


def readhesion_threshold(config: AdaptiveConfig, v_ref: float) -> float:
    """Slip velocity (m/s) below which the wheel is back at the reference."""
    return _readhesion_threshold(config.numbers, v_ref)


@kernel
def _creep_force(cfg: np.ndarray, pressure_behind_kpa: float, accel: float) -> float:
    return cfg[K_BRAKE_N_PER_KPA] * pressure_behind_kpa + cfg[K_WHEEL_MASS] * accel


def creep_force(config: AdaptiveConfig, pressure_behind_kpa: float, accel: float) -> float:
    """F = k P + m_w a (N): the creep force behind an observed wheel acceleration."""
    return _creep_force(config.numbers, pressure_behind_kpa, accel)


@kernel
def _train_deceleration(cfg: np.ndarray, total: float, count: int, mass_kg: float) -> float:
    if count == 0 or mass_kg <= 0.0:
        return 0.0
    decel = total * cfg[K_AXLES] / count / mass_kg
    return min(cfg[K_MAX_DECEL], max(0.0, decel))


def train_deceleration(config: AdaptiveConfig, forces: Sequence[float], mass_kg: float) -> float:
    """The car's deceleration (m/s^2) from the creep forces of the observable wheels, scaled
    to all axles, bounded to [0, ``max_decel``]; 0 when none is observable."""
    total = 0.0
    for force in forces:
        total += force
    return _train_deceleration(config.numbers, total, len(forces), mass_kg)


@kernel
def _predicted_slip(
    cfg: np.ndarray, slip: float, accel: float, decel: float, pressure_excess_integral: float
) -> float:
    k_over_m = cfg[K_BRAKE_N_PER_KPA] / cfg[K_WHEEL_MASS]
    return slip + (-accel - decel) * cfg[K_LOOP_DELAY] + k_over_m * pressure_excess_integral


def predicted_slip(
    config: AdaptiveConfig,
    slip: float,
    accel: float,
    decel: float,
    pressure_excess_integral: float,
) -> float:
    """w_p: the slip one loop delay ahead with a constant creep force, given
    integral_{t-D}^{t} (P - P(t-D)) dtau in kPa s (the pressures applied since)."""
    return _predicted_slip(config.numbers, slip, accel, decel, pressure_excess_integral)


@kernel
def _slope_sigma(cfg: np.ndarray, speed_sigma: float) -> float:
    n = int(cfg[K_SLOPE_SAMPLES])
    spread = 0.0
    for i in range(n):
        spread += (cfg[K_SAMPLE] * (i - 0.5 * (n - 1))) ** 2
    return speed_sigma / spread**0.5


def slope_sigma(config: AdaptiveConfig, speed_sigma: float) -> float:
    """Standard deviation (m/s^2) of the least-squares slope of ``slope_samples`` speeds
    ``sample_s`` apart, each with noise ``speed_sigma``."""
    return _slope_sigma(config.numbers, speed_sigma)


@kernel
def _slide_onset(
    cfg: np.ndarray, slip: float, v_ref: float, excess_decel: float, speed_sigma: float
) -> bool:
    w_set = _slip_setpoint(cfg, v_ref) + cfg[K_NOISE_SIGMAS] * speed_sigma
    decel = cfg[K_ONSET_DECEL] + cfg[K_NOISE_SIGMAS] * _slope_sigma(cfg, speed_sigma)
    return slip > w_set or (excess_decel > decel and slip > cfg[K_ONSET_SLIP_FRACTION] * w_set)


def slide_onset(
    config: AdaptiveConfig,
    slip: float,
    v_ref: float,
    excess_decel: float,
    speed_sigma: float = 0.0,
) -> bool:
    """The wheel is past the adhesion peak: slip above the set point, or decelerating
    ``onset_decel`` beyond the train with ``onset_slip_fraction`` of it (a brake application
    alone decelerates the wheel beyond the train while it takes up its creep). Both
    thresholds are raised by ``noise_sigmas`` of the measured speed noise ``speed_sigma``
    (m/s per sample; :func:`slope_sigma` for the deceleration), so noise alone is no slide."""
    return _slide_onset(config.numbers, slip, v_ref, excess_decel, speed_sigma)


@kernel
def _line_fit(times: np.ndarray, speeds: np.ndarray, n: int) -> tuple[float, float]:
    """(slope, RMS residual; NaN below 4 samples) of the first ``n`` samples."""
    if n < 3:
        return 0.0, math.nan
    mean_t = 0.0
    mean_v = 0.0
    for i in range(n):
        mean_t += times[i]
    for i in range(n):
        mean_v += speeds[i]
    mean_t /= n
    mean_v /= n
    num = 0.0
    den = 0.0
    for i in range(n):
        num += (times[i] - mean_t) * (speeds[i] - mean_v)
    for i in range(n):
        den += (times[i] - mean_t) ** 2
    a = num / den if den > 0.0 else 0.0
    if n < 4:
        return a, math.nan
    sq = 0.0
    for i in range(n):
        sq += ((speeds[i] - mean_v) - a * (times[i] - mean_t)) ** 2
    return a, (sq / (n - 2)) ** 0.5


def line_fit(samples: Sequence[tuple[float, float]]) -> tuple[float, float | None]:
    """(:func:`slope`, :func:`fit_residual`) of ``samples`` from one pass over them: the
    WSP asks for both on every speed sample of every axle."""
    times = np.array([t for t, _ in samples], np.float64)
    speeds = np.array([v for _, v in samples], np.float64)
    a, residual = _line_fit(times, speeds, len(samples))
    return a, None if math.isnan(residual) else residual


def fit_residual(samples: Sequence[tuple[float, float]]) -> float | None:
    """RMS residual (m/s) of the least-squares line through (t, v) samples (None with fewer
    than 4): the speed noise, as long as the wheel's acceleration is steady over them."""
    return line_fit(samples)[1]


def slope(samples: Sequence[tuple[float, float]]) -> float:
    """Least-squares slope of (t, v) samples, m/s^2 (0 with fewer than 3)."""
    return line_fit(samples)[0]


@kernel
def _recovered(cfg: np.ndarray, slip: float, slip_pred: float, v_ref: float) -> bool:
    w_set = _slip_setpoint(cfg, v_ref)
    return slip < w_set and slip_pred < w_set


def recovered(config: AdaptiveConfig, slip: float, slip_pred: float, v_ref: float) -> bool:
    """Observed and predicted slip both back below the set point."""
    return _recovered(config.numbers, slip, slip_pred, v_ref)


@kernel
def _learnt_level(cfg: np.ndarray, peak_force: float) -> float:
    return (1.0 - cfg[K_LEVEL_MARGIN]) * peak_force / cfg[K_BRAKE_N_PER_KPA]


def learnt_level(config: AdaptiveConfig, peak_force: float) -> float:
    """L (kPa): the pressure that brakes ``level_margin`` below the learnt peak force."""
    return _learnt_level(config.numbers, peak_force)


@kernel
def _level_creep_rate(cfg: np.ndarray, since_onset_s: float) -> float:
    return cfg[K_LEVEL_CREEP] * (1.0 + max(0.0, since_onset_s) / cfg[K_CREEP_RAMP])


def level_creep_rate(config: AdaptiveConfig, since_onset_s: float) -> float:
    """How fast (1/s) the level creeps up ``since_onset_s`` after the last onset: slowly
    at first (the level was learnt just below the peak), faster the longer the wheel holds
    (a level learnt too low is not kept for the rest of the stop)."""
    return _level_creep_rate(config.numbers, since_onset_s)


@kernel
def _pressure_command(
    cfg: np.ndarray,
    level: float,
    force: float,
    decel: float,
    slip_pred: float,
    v_ref: float,
    recovering: bool,
) -> float:
    if not recovering:
        return level
    error = slip_pred - _slip_setpoint(cfg, v_ref)
    regulated = (force - cfg[K_WHEEL_MASS] * (decel + error / cfg[K_RECOVER_TIME])) / (
        cfg[K_BRAKE_N_PER_KPA]
    )
    return max(0.0, min(level, regulated))


def pressure_command(
    config: AdaptiveConfig,
    level: float,
    force: float,
    decel: float,
    slip_pred: float,
    v_ref: float,
    recovering: bool,
) -> float:
    """P_cmd (kPa): the level, and while recovering the force-linearised slip regulator."""
    return _pressure_command(config.numbers, level, force, decel, slip_pred, v_ref, recovering)


@kernel
def _servo_valve(
    cfg: np.ndarray, pressure: float, command: float, fill_step: float, vent_step: float
) -> int:
    error = command - pressure
    if error > max(cfg[K_FILL_BAND], 0.5 * fill_step):
        return _FILL
    if -error > max(cfg[K_VENT_BAND], 0.5 * vent_step):
        return _VENT
    return _HOLD


def servo_valve(
    config: AdaptiveConfig,
    pressure: float,
    command: float,
    fill_step: float = 0.0,
    vent_step: float = 0.0,
) -> Valve:
    """FILL below the command, VENT above it, HOLD inside the band. ``fill_step`` /
    ``vent_step`` (kPa): how far one sample of FILL / VENT moved the pressure lately; a valve
    that would overshoot by more than it corrects is not opened (the valve cannot open for
    less than a sample)."""
    return _VALVES[_servo_valve(config.numbers, pressure, command, fill_step, vent_step)]


@kernel
def valve_step(previous: float, change: float, gain: float = 0.3) -> float:
    """The pressure change one sample in a valve position brings, smoothed (kPa)."""
    return previous + gain * (abs(change) - previous)


# -- the pressure history: the unit's own cylinder pressures of one axle ----------------------


@kernel
def _history_append(
    times: np.ndarray, values: np.ndarray, n: int, t: float, p: float, span: float
) -> int:
    """Append (t, p) and drop what is older than ``span`` (two samples at least are kept;
    a full buffer drops its oldest); returns the new count."""
    if n == times.shape[0]:
        for j in range(n - 1):
            times[j] = times[j + 1]
            values[j] = values[j + 1]
        n -= 1
    times[n] = t
    values[n] = p
    n += 1
    drop = 0
    while n - drop > 2 and times[drop + 1] < t - span:
        drop += 1
    if drop:
        for j in range(n - drop):
            times[j] = times[j + drop]
            values[j] = values[j + drop]
        n -= drop
    return n


@kernel
def _history_at(times: np.ndarray, values: np.ndarray, n: int, t: float) -> float:
    """The pressure at ``t``: linear between samples, the oldest before them, the newest
    after them (bisection for the first pair with t0 <= t <= t1)."""
    if t <= times[0]:
        return values[0]
    lo, hi = 1, n  # first i >= 1 with times[i] >= t
    while lo < hi:
        mid = (lo + hi) // 2
        if times[mid] < t:
            lo = mid + 1
        else:
            hi = mid
    if lo == n:
        return values[n - 1]
    t0, p0, t1, p1 = times[lo - 1], values[lo - 1], times[lo], values[lo]
    return p0 if t1 <= t0 else p0 + (p1 - p0) * (t - t0) / (t1 - t0)


@kernel
def _history_excess(times: np.ndarray, values: np.ndarray, n: int, since: float) -> float:
    """integral_{since}^{now} (P - P(since)) dtau, kPa s (trapezoids, from the first sample
    after ``since``)."""
    p0 = _history_at(times, values, n, since)
    lo, hi = 0, n  # first i with times[i] > since
    while lo < hi:
        mid = (lo + hi) // 2
        if since < times[mid]:
            hi = mid
        else:
            lo = mid + 1
    total = 0.0
    prev_t, prev_p = since, p0
    for i in range(lo, n):
        t, p = times[i], values[i]
        total += 0.5 * ((prev_p - p0) + (p - p0)) * (t - prev_t)
        prev_t, prev_p = t, p
    return total


def history_capacity(span_s: float) -> int:
    """Samples a history of ``span_s`` holds when sampled every 2 ms (the unit's tick) or
    slower: the WSP is updated once per speed sample."""
    return int(span_s / 0.002) + 8


class PressureHistory:
    """The unit's own cylinder pressures of one axle over the last loop delay and a bit
    (the arrays the compiled controller keeps per axle, for a single axle)."""

    def __init__(self, span_s: float) -> None:
        self.span_s = span_s
        capacity = history_capacity(span_s)
        self.times = np.zeros(capacity)
        self.values = np.zeros(capacity)
        self.n = 0

    @property
    def samples(self) -> list[tuple[float, float]]:
        return list(zip(self.times[: self.n].tolist(), self.values[: self.n].tolist(), strict=True))

    def append(self, t: float, pressure: float) -> None:
        self.n = _history_append(self.times, self.values, self.n, t, pressure, self.span_s)

    def at(self, t: float) -> float:
        """The pressure at time ``t`` (linear between samples, the oldest before them)."""
        return _history_at(self.times, self.values, self.n, t)

    def excess_integral(self, since: float) -> float:
        """integral_{since}^{now} (P - P(since)) dtau, kPa s (trapezoids)."""
        return _history_excess(self.times, self.values, self.n, since)


# -- the controller -------------------------------------------------------------------------

#: per-axle state: ``ax[ROW, axle]`` (NaN where the Python model had None)
(A_MODE, A_SINCE, A_LEVEL, A_ONSET_AT, A_NOISE, A_VALID, A_INVALID_SINCE, A_OUT_OF_FILL_SINCE,
 A_INHIBIT_UNTIL, A_ACCEL, A_FORCE, A_SLIP, A_SLIP_PRED, A_COMMAND, A_CYCLES, A_VENT_TIME,
 A_PRESSURE, A_VALVE_OLD, A_VALVE_NEW, A_FILL_STEP, A_VENT_STEP, A_N_SPEEDS, A_N_FORCES,
 A_N_HISTORY) = range(24)  # fmt: skip
A_ROWS = 24
#: the controller's own: ``g[...]``
G_V_REF, G_TRAIN_DECEL, G_T_PREV, G_SAFETY_TRIPS, G_INVALID_EVENTS = range(5)
G_SIZE = 5
_ROLLING, _RECOVERING, _LEVEL = 0, 1, 2


@kernel
def _to_rolling(ax: np.ndarray, i: int, now: float) -> int:
    _enter(ax, i, _ROLLING, now)
    ax[A_LEVEL, i] = math.inf
    ax[A_OUT_OF_FILL_SINCE, i] = math.nan
    return _FILL


@kernel
def _enter(ax: np.ndarray, i: int, mode: int, now: float) -> None:
    if ax[A_MODE, i] != mode:
        ax[A_MODE, i] = mode
        ax[A_SINCE, i] = now


@kernel
def _observe(cfg, g, ax, sp_t, sp_v, f_t, f_v, h_t, h_p, i, now, v) -> float:
    """Slope, creep force, slip and predicted slip of a valid sample; returns v_ref."""
    ax[A_VALID, i] = 1.0
    n = int(ax[A_N_SPEEDS, i])
    if n == sp_t.shape[1]:  # a deque of slope_samples: the oldest goes
        for j in range(n - 1):
            sp_t[i, j] = sp_t[i, j + 1]
            sp_v[i, j] = sp_v[i, j + 1]
        n -= 1
    sp_t[i, n] = now
    sp_v[i, n] = v
    n += 1
    ax[A_N_SPEEDS, i] = n
    accel, residual = _line_fit(sp_t[i], sp_v[i], n)
    ax[A_ACCEL, i] = accel
    if not math.isnan(residual):
        gain = min(1.0, cfg[K_SAMPLE] / cfg[K_NOISE_FILTER])
        ax[A_NOISE, i] += gain * (residual - ax[A_NOISE, i])
    lag = 0.5 * (n - 1) * cfg[K_SAMPLE]  # the slope's centre
    behind = now - cfg[K_LOOP_DELAY] - lag
    nh = int(ax[A_N_HISTORY, i])
    nf = int(ax[A_N_FORCES, i])
    if v > cfg[K_OBSERVE_MIN_SPEED] and n >= 3:
        if nf == f_t.shape[1]:
            for j in range(nf - 1):
                f_t[i, j] = f_t[i, j + 1]
                f_v[i, j] = f_v[i, j + 1]
            nf -= 1
        f_t[i, nf] = now
        f_v[i, nf] = _creep_force(cfg, _history_at(h_t[i], h_p[i], nh, behind), accel)
        nf += 1
    drop = 0
    while drop < nf and f_t[i, drop] < now - cfg[K_PEAK_WINDOW]:
        drop += 1
    if drop:
        for j in range(nf - drop):
            f_t[i, j] = f_t[i, j + drop]
            f_v[i, j] = f_v[i, j + drop]
        nf -= drop
    ax[A_N_FORCES, i] = nf
    recent = min(nf, int(cfg[K_FORCE_SAMPLES]))
    if recent:
        total = 0.0
        for j in range(nf - 1, nf - 1 - recent, -1):  # the newest first, as summed before
            total += f_v[i, j]
        ax[A_FORCE, i] = total / recent
    else:
        ax[A_FORCE, i] = math.nan
    v_ref = g[G_V_REF] if not math.isnan(g[G_V_REF]) else v
    ax[A_SLIP, i] = max(0.0, v_ref - v)
    integral = _history_excess(h_t[i], h_p[i], nh, now - cfg[K_LOOP_DELAY])
    ax[A_SLIP_PRED, i] = _predicted_slip(cfg, ax[A_SLIP, i], accel, g[G_TRAIN_DECEL], integral)
    return v_ref


@kernel
def _peak_force(cfg: np.ndarray, ax: np.ndarray, f_v: np.ndarray, i: int) -> float:
    """The highest creep force (averaged over ``force_samples``) of the peak window."""
    count = int(ax[A_N_FORCES, i])
    if count == 0:
        return cfg[K_BRAKE_N_PER_KPA] * ax[A_PRESSURE, i]
    n = max(1, min(int(cfg[K_FORCE_SAMPLES]), count))
    best = -math.inf
    for start in range(count - n + 1):
        total = 0.0
        for j in range(start, start + n):
            total += f_v[i, j]
        best = max(best, total / n)
    return best


@kernel
def _axle(cfg, g, ax, sp_t, sp_v, f_t, f_v, h_t, h_p, i, now, v, braking, dt) -> int:
    if math.isnan(v):
        # an invalid speed: bridge a short outage of an axle under control, else FILL
        began, since, hold = speed_outage(
            ax[A_VALID, i] != 0.0, ax[A_INVALID_SINCE, i], now, ax[A_MODE, i] != _ROLLING,
            cfg[K_BRIDGE],
        )  # fmt: skip
        if began:
            g[G_INVALID_EVENTS] += 1.0
        ax[A_INVALID_SINCE, i] = since
        ax[A_VALID, i] = 0.0
        ax[A_N_SPEEDS, i] = 0.0
        if hold:
            return _HOLD  # keep the pressure, never vent blind
        return _to_rolling(ax, i, now)
    v_ref = _observe(cfg, g, ax, sp_t, sp_v, f_t, f_v, h_t, h_p, i, now, v)
    if not braking or v_ref < cfg[K_MIN_SPEED]:
        return _to_rolling(ax, i, now)
    if now < ax[A_INHIBIT_UNTIL, i]:
        return _to_rolling(ax, i, now)
    excess = -ax[A_ACCEL, i] - g[G_TRAIN_DECEL]
    slip = ax[A_SLIP, i]
    onset = _slide_onset(cfg, slip, v_ref, excess, ax[A_NOISE, i])
    mode = ax[A_MODE, i]
    if mode in (_ROLLING, _LEVEL) and onset:
        ax[A_LEVEL, i] = _learnt_level(cfg, _peak_force(cfg, ax, f_v, i))
        ax[A_ONSET_AT, i] = now
        _enter(ax, i, _RECOVERING, now)
    elif mode == _RECOVERING and _recovered(cfg, slip, ax[A_SLIP_PRED, i], v_ref):
        ax[A_CYCLES, i] += 1.0
        _enter(ax, i, _LEVEL, now)
    elif mode == _LEVEL:
        # at the level: L creeps up; back to ROLLING once the cylinder has filled as far
        # as the BCU lets it for release_s without a slide
        if slip < _slip_setpoint(cfg, v_ref) and v_ref > cfg[K_CREEP_MIN_SPEED]:
            ax[A_LEVEL, i] *= 1.0 + _level_creep_rate(cfg, now - ax[A_ONSET_AT, i]) * dt
        nh = int(ax[A_N_HISTORY, i])
        pressure = ax[A_PRESSURE, i]
        if (
            ax[A_LEVEL, i] > pressure + cfg[K_FILL_BAND]
            and pressure <= _history_at(h_t[i], h_p[i], nh, now - 0.1) + 1.0
        ):
            if now - ax[A_SINCE, i] > cfg[K_RELEASE]:
                _enter(ax, i, _ROLLING, now)
        else:
            ax[A_SINCE, i] = now
    valve = _FILL
    if ax[A_MODE, i] != _ROLLING:
        force = ax[A_FORCE, i]
        ax[A_COMMAND, i] = _pressure_command(
            cfg,
            ax[A_LEVEL, i],
            force if not math.isnan(force) else 0.0,
            g[G_TRAIN_DECEL],
            ax[A_SLIP_PRED, i],
            v_ref,
            ax[A_MODE, i] == _RECOVERING,
        )
        valve = _servo_valve(
            cfg, ax[A_PRESSURE, i], ax[A_COMMAND, i], ax[A_FILL_STEP, i], ax[A_VENT_STEP, i]
        )
    if valve == _VENT:
        ax[A_VENT_TIME, i] += dt
    at_reference = slip < _readhesion_threshold(cfg, v_ref)
    since, tripped = safety_timer(
        cfg[K_SAFETY_TIME], ax[A_OUT_OF_FILL_SINCE, i], now, valve == _FILL, at_reference
    )
    ax[A_OUT_OF_FILL_SINCE, i] = since
    if tripped:
        g[G_SAFETY_TRIPS] += 1.0
        ax[A_INHIBIT_UNTIL, i] = now + cfg[K_INHIBIT]
        return _to_rolling(ax, i, now)
    return valve


@kernel
def adaptive_update(
    cfg, g, ax, sp_t, sp_v, f_t, f_v, h_t, h_p, span, now, omegas, braking, pressures, mass_kg, out
) -> None:
    """One sample of the adaptive WSP over its flat state: axle speeds in rad/s (NaN when
    invalid), the cylinder pressures (kPa), the car's mass (kg); the valve codes in ``out``."""
    n = ax.shape[1]
    dt = 0.0 if math.isnan(g[G_T_PREV]) else now - g[G_T_PREV]
    g[G_T_PREV] = now
    v_axle = np.empty(n)
    fastest = -math.inf
    for i in range(n):
        v_axle[i] = omegas[i] * cfg[K_RADIUS]  # NaN stays NaN
        if not math.isnan(v_axle[i]) and v_axle[i] > fastest:
            fastest = v_axle[i]
    g[G_V_REF] = reference_speed(
        g[G_V_REF], fastest, g[G_TRAIN_DECEL], cfg[K_MAX_DECEL], cfg[K_DECEL_MARGIN], dt
    )
    for i in range(n):
        p = pressures[i]
        acting = ax[A_VALVE_OLD, i]  # the valve opens a sample after its command
        nh = int(ax[A_N_HISTORY, i])
        if acting == _FILL and nh > 0:
            ax[A_FILL_STEP, i] = valve_step(ax[A_FILL_STEP, i], p - ax[A_PRESSURE, i], 0.3)
        elif acting == _VENT:
            ax[A_VENT_STEP, i] = valve_step(ax[A_VENT_STEP, i], p - ax[A_PRESSURE, i], 0.3)
        ax[A_PRESSURE, i] = p
        ax[A_N_HISTORY, i] = _history_append(h_t[i], h_p[i], nh, now, p, span)
    for i in range(n):
        valve = _axle(cfg, g, ax, sp_t, sp_v, f_t, f_v, h_t, h_p, i, now, v_axle[i], braking, dt)
        ax[A_VALVE_OLD, i] = ax[A_VALVE_NEW, i]
        ax[A_VALVE_NEW, i] = valve
        out[i] = valve
    # the train's deceleration from the creep forces of the observable wheels
    total = 0.0
    count = 0
    for i in range(n):
        v = v_axle[i]
        if not math.isnan(v) and v > cfg[K_OBSERVE_MIN_SPEED] and not math.isnan(ax[A_FORCE, i]):
            total += ax[A_FORCE, i]
            count += 1
    if count:  # else every wheel locked or invalid: keep the last estimate
        decel = _train_deceleration(cfg, total, count, mass_kg)
        g[G_TRAIN_DECEL] += (decel - g[G_TRAIN_DECEL]) * min(1.0, dt / cfg[K_DECEL_FILTER])


class _AxleView:
    """One axle's state as read-outs (the tests', the node's statistics)."""

    def __init__(self, wsp: AdaptiveSlideProtection, i: int) -> None:
        self._ax, self._i = wsp.ax, i

    mode = property(lambda self: Mode(int(self._ax[A_MODE, self._i])))
    level = property(lambda self: float(self._ax[A_LEVEL, self._i]))
    command = property(lambda self: float(self._ax[A_COMMAND, self._i]))
    cycles = property(lambda self: int(self._ax[A_CYCLES, self._i]))
    vent_time = property(lambda self: float(self._ax[A_VENT_TIME, self._i]))
    valid = property(lambda self: bool(self._ax[A_VALID, self._i]))


class AdaptiveSlideProtection:
    """Pure: feed it the axle speeds each sample, read the valve commands. The state is
    flat arrays stepped by the compiled :func:`adaptive_update`."""

    def __init__(self, config: AdaptiveConfig) -> None:
        self.config = c = config
        self.cfg = config.numbers
        n = c.axles
        self.span = c.loop_delay_s + c.slope_samples * c.sample_s + 0.05
        self.g = np.array([math.nan, 0.0, math.nan, 0.0, 0.0])
        self.ax = np.zeros((A_ROWS, n))
        self.ax[A_LEVEL] = math.inf
        self.ax[A_OUT_OF_FILL_SINCE] = math.nan
        self.ax[A_INHIBIT_UNTIL] = -1.0
        self.ax[A_FORCE] = math.nan
        self.ax[A_VALVE_OLD] = self.ax[A_VALVE_NEW] = _FILL
        self.sp_t = np.zeros((n, c.slope_samples))
        self.sp_v = np.zeros((n, c.slope_samples))
        capacity = int(c.peak_window_s / 0.002) + 8
        self.f_t = np.zeros((n, capacity))
        self.f_v = np.zeros((n, capacity))
        capacity = history_capacity(self.span)
        self.h_t = np.zeros((n, capacity))
        self.h_p = np.zeros((n, capacity))
        self._out = np.zeros(n, np.int64)
        self.axles = [_AxleView(self, i) for i in range(n)]

    def __setstate__(self, state: dict) -> None:  # the views follow the arrays (checkpoints)
        self.__dict__.update(state)
        self.axles = [_AxleView(self, i) for i in range(self.config.axles)]

    def warm(self) -> None:
        """Load the compiled controller now (on copies of the state: nothing changes)."""
        n = self.config.axles
        state = [a.copy() for a in (self.g, self.ax, self.sp_t, self.sp_v, self.f_t, self.f_v)]
        adaptive_update(
            self.cfg, *state, self.h_t.copy(), self.h_p.copy(), self.span, 0.0,
            np.full(n, 10.0), True, np.zeros(n), 1.0, self._out.copy(),
        )  # fmt: skip

    def update(
        self,
        now: float,
        speeds: list[float | None],
        braking: bool,
        pressures: list[float],
        mass_kg: float,
    ) -> list[Valve]:
        """One sample: axle speeds in rad/s (None when invalid), the cylinder pressures
        (kPa) and the car's mass (kg, as load-weighed); returns the valve commands."""
        if len(speeds) != self.config.axles or len(pressures) != self.config.axles:
            raise ValueError(f"{self.config.axles} axle speeds and pressures expected")
        omegas = np.array([math.nan if w is None else w for w in speeds], np.float64)
        adaptive_update(
            self.cfg, self.g, self.ax, self.sp_t, self.sp_v, self.f_t, self.f_v, self.h_t,
            self.h_p, self.span, float(now), omegas, bool(braking),
            np.asarray(pressures, np.float64), float(mass_kg), self._out,
        )  # fmt: skip
        return [_VALVES[int(code)] for code in self._out]

    # -- read-outs ---------------------------------------------------------------------------

    @property
    def v_ref(self) -> float | None:
        v = float(self.g[G_V_REF])
        return None if math.isnan(v) else v

    @property
    def train_decel(self) -> float:
        return float(self.g[G_TRAIN_DECEL])

    @property
    def safety_trips(self) -> int:
        return int(self.g[G_SAFETY_TRIPS])

    @property
    def invalid_events(self) -> int:
        return int(self.g[G_INVALID_EVENTS])

    def active(self, axle: int) -> bool:
        """The WSP is acting on ``axle`` (anything but rolling)."""
        return self.ax[A_MODE, axle] != _ROLLING

    @property
    def standstill(self) -> bool:
        v_ref = self.v_ref
        return v_ref is not None and v_ref < 0.1 and bool(self.ax[A_VALID].all())

    @property
    def cycles(self) -> list[int]:
        return [int(c) for c in self.ax[A_CYCLES]]
