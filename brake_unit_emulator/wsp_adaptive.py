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

import bisect
import enum
import itertools
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

from brake_unit_emulator.pneumatics import FILL, HOLD, VENT, Valve
from brake_unit_emulator.wsp import watchdog  # the same safety timer as the classic WSP


class Mode(enum.IntEnum):
    ROLLING = 0
    RECOVERING = 1
    LEVEL = 2


@dataclass(frozen=True)
class AdaptiveConfig:
    wheel_radius_m: float
    axles: int = 4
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


# -- pure pieces --------------------------------------------------------------------------


def slip_setpoint(config: AdaptiveConfig, v_ref: float) -> float:
    """w_set (m/s): the slip velocity the regulator brings a sliding wheel back to; near
    standstill a fixed slip velocity would be most of the speed."""
    return min(config.set_offset + config.set_ratio * v_ref, config.set_max_creep * v_ref)


def readhesion_threshold(config: AdaptiveConfig, v_ref: float) -> float:
    """Slip velocity (m/s) below which the wheel is back at the reference."""
    return config.fill_offset + config.fill_ratio * v_ref


def creep_force(config: AdaptiveConfig, pressure_behind_kpa: float, accel: float) -> float:
    """F = k P + m_w a (N): the creep force behind an observed wheel acceleration."""
    return config.brake_n_per_kpa * pressure_behind_kpa + config.wheel_mass_kg * accel


def train_deceleration(config: AdaptiveConfig, forces: Sequence[float], mass_kg: float) -> float:
    """The car's deceleration (m/s^2) from the creep forces of the observable wheels, scaled
    to all axles, bounded to [0, ``max_decel``]; 0 when none is observable."""
    if not forces or mass_kg <= 0.0:
        return 0.0
    decel = sum(forces) * config.axles / len(forces) / mass_kg
    return min(config.max_decel, max(0.0, decel))


def predicted_slip(
    config: AdaptiveConfig,
    slip: float,
    accel: float,
    decel: float,
    pressure_excess_integral: float,
) -> float:
    """w_p: the slip one loop delay ahead with a constant creep force, given
    integral_{t-D}^{t} (P - P(t-D)) dtau in kPa s (the pressures applied since)."""
    k_over_m = config.brake_n_per_kpa / config.wheel_mass_kg
    return slip + (-accel - decel) * config.loop_delay_s + k_over_m * pressure_excess_integral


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
    w_set = slip_setpoint(config, v_ref) + config.noise_sigmas * speed_sigma
    decel = config.onset_decel + config.noise_sigmas * slope_sigma(config, speed_sigma)
    return slip > w_set or (excess_decel > decel and slip > config.onset_slip_fraction * w_set)


def slope_sigma(config: AdaptiveConfig, speed_sigma: float) -> float:
    """Standard deviation (m/s^2) of the least-squares slope of ``slope_samples`` speeds
    10 ms apart, each with noise ``speed_sigma``."""
    n = config.slope_samples
    spread = sum((0.010 * (i - 0.5 * (n - 1))) ** 2 for i in range(n))
    return speed_sigma / spread**0.5


def fit_residual(samples: Sequence[tuple[float, float]]) -> float | None:
    """RMS residual (m/s) of the least-squares line through (t, v) samples (None with fewer
    than 4): the speed noise, as long as the wheel's acceleration is steady over them."""
    return line_fit(samples)[1]


def line_fit(samples: Sequence[tuple[float, float]]) -> tuple[float, float | None]:
    """(:func:`slope`, :func:`fit_residual`) of ``samples`` from one pass over them: the
    WSP asks for both on every speed sample of every axle."""
    n = len(samples)
    if n < 3:
        return 0.0, None
    times = [t for t, _ in samples]
    speeds = [v for _, v in samples]
    mean_t = sum(times) / n
    mean_v = sum(speeds) / n
    dt = [t - mean_t for t in times]
    dv = [v - mean_v for v in speeds]
    num = sum([a * b for a, b in zip(dt, dv, strict=True)])
    den = sum([a**2 for a in dt])
    a = num / den if den > 0.0 else 0.0
    if n < 4:
        return a, None
    sq = sum([(y - a * x) ** 2 for x, y in zip(dt, dv, strict=True)])
    return a, (sq / (n - 2)) ** 0.5


def recovered(config: AdaptiveConfig, slip: float, slip_pred: float, v_ref: float) -> bool:
    """Observed and predicted slip both back below the set point."""
    w_set = slip_setpoint(config, v_ref)
    return slip < w_set and slip_pred < w_set


def learnt_level(config: AdaptiveConfig, peak_force: float) -> float:
    """L (kPa): the pressure that brakes ``level_margin`` below the learnt peak force."""
    return (1.0 - config.level_margin) * peak_force / config.brake_n_per_kpa


def level_creep_rate(config: AdaptiveConfig, since_onset_s: float) -> float:
    """How fast (1/s) the level creeps up ``since_onset_s`` after the last onset: slowly
    at first (the level was learnt just below the peak), faster the longer the wheel holds
    (a level learnt too low is not kept for the rest of the stop)."""
    return config.level_creep * (1.0 + max(0.0, since_onset_s) / config.creep_ramp_s)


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
    if not recovering:
        return level
    error = slip_pred - slip_setpoint(config, v_ref)
    regulated = (force - config.wheel_mass_kg * (decel + error / config.recover_time_s)) / (
        config.brake_n_per_kpa
    )
    return max(0.0, min(level, regulated))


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
    error = command - pressure
    if error > max(config.fill_band_kpa, 0.5 * fill_step):
        return FILL
    if -error > max(config.vent_band_kpa, 0.5 * vent_step):
        return VENT
    return HOLD


def valve_step(previous: float, change: float, gain: float = 0.3) -> float:
    """The pressure change one sample in a valve position brings, smoothed (kPa)."""
    return previous + gain * (abs(change) - previous)


def slope(samples: Sequence[tuple[float, float]]) -> float:
    """Least-squares slope of (t, v) samples, m/s^2 (0 with fewer than 3)."""
    return line_fit(samples)[0]


class PressureHistory:
    """The unit's own cylinder pressures of one axle over the last loop delay and a bit."""

    def __init__(self, span_s: float) -> None:
        self.span_s = span_s
        self.samples: deque[tuple[float, float]] = deque()

    def append(self, t: float, pressure: float) -> None:
        self.samples.append((t, pressure))
        while len(self.samples) > 2 and self.samples[1][0] < t - self.span_s:
            self.samples.popleft()

    def at(self, t: float) -> float:
        """The pressure at time ``t`` (linear between samples, the oldest before them).
        Found by bisection, interpolated between the first pair with t0 <= t <= t1."""
        samples = self.samples
        if t <= samples[0][0]:
            return samples[0][1]
        i = bisect.bisect_left(samples, t, lo=1, key=_time)
        if i == len(samples):
            return samples[-1][1]
        (t0, p0), (t1, p1) = samples[i - 1], samples[i]
        return p0 if t1 <= t0 else p0 + (p1 - p0) * (t - t0) / (t1 - t0)

    def excess_integral(self, since: float) -> float:
        """integral_{since}^{now} (P - P(since)) dtau, kPa s (trapezoids, from the first
        sample after ``since``, found by bisection)."""
        p0 = self.at(since)
        samples = self.samples
        total = 0.0
        prev_t, prev_p = since, p0
        for t, p in itertools.islice(samples, bisect.bisect_right(samples, since, key=_time), None):
            total += 0.5 * ((prev_p - p0) + (p - p0)) * (t - prev_t)
            prev_t, prev_p = t, p
        return total


def _time(sample: tuple[float, float]) -> float:
    return sample[0]


# -- the controller -------------------------------------------------------------------------


@dataclass
class _Axle:
    history: PressureHistory
    mode: Mode = Mode.ROLLING
    speeds: deque | None = None
    forces: deque | None = None  # (t, F) creep force estimates
    since: float = 0.0
    level: float = float("inf")
    onset_at: float = 0.0
    noise: float = 0.0  # speed noise estimate, m/s per sample
    valid: bool = False
    invalid_since: float = 0.0
    out_of_fill_since: float | None = None
    inhibit_until: float = -1.0
    accel: float = 0.0
    force: float | None = None  # averaged creep force, N
    slip: float = 0.0
    slip_pred: float = 0.0
    command: float = 0.0
    cycles: int = 0
    vent_time: float = 0.0
    pressure: float = 0.0
    valves: deque | None = None  # commanded at the last two samples, the older one acting
    fill_step: float = 0.0  # kPa one sample of FILL / VENT brought lately
    vent_step: float = 0.0


class AdaptiveSlideProtection:
    """Pure: feed it the axle speeds each sample, read the valve commands."""

    def __init__(self, config: AdaptiveConfig) -> None:
        self.config = c = config
        span = c.loop_delay_s + c.slope_samples * 0.010 + 0.05
        self.axles = [
            _Axle(
                history=PressureHistory(span),
                speeds=deque(maxlen=c.slope_samples),
                forces=deque(),
                valves=deque([FILL, FILL], maxlen=2),
            )
            for _ in range(c.axles)
        ]
        self.v_ref: float | None = None
        self.train_decel = 0.0
        self._t_prev: float | None = None
        self.safety_trips = 0
        self.invalid_events = 0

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
        c = self.config
        dt = 0.0 if self._t_prev is None else now - self._t_prev
        self._t_prev = now
        v_axle = [None if w is None else w * c.wheel_radius_m for w in speeds]
        self._update_reference(v_axle, dt)
        for axle, p in zip(self.axles, pressures, strict=True):
            acting = axle.valves[0]  # the valve opens a sample after its command
            if acting == FILL and axle.history.samples:
                axle.fill_step = valve_step(axle.fill_step, p - axle.pressure)
            elif acting == VENT:
                axle.vent_step = valve_step(axle.vent_step, p - axle.pressure)
            axle.pressure = p
            axle.history.append(now, p)
        valves = []
        for axle, v in zip(self.axles, v_axle, strict=True):
            valve = self._axle(now, axle, v, braking, dt)
            axle.valves.append(valve)
            valves.append(valve)
        self._observe_decel(v_axle, mass_kg, dt)
        return valves

    # -- reference speed and train deceleration ------------------------------------------

    def _update_reference(self, v_axle: list[float | None], dt: float) -> None:
        c = self.config
        valid = [v for v in v_axle if v is not None]
        if not valid:
            return
        fastest = max(valid)
        if self.v_ref is None:
            self.v_ref = fastest
        else:
            rate = min(c.max_decel, self.train_decel + c.decel_margin)
            self.v_ref = max(fastest, self.v_ref - rate * dt)

    def _observe_decel(self, v_axle: list[float | None], mass_kg: float, dt: float) -> None:
        c = self.config
        forces = [
            axle.force
            for axle, v in zip(self.axles, v_axle, strict=True)
            if v is not None and v > c.observe_min_speed and axle.force is not None
        ]
        if not forces:
            return  # every wheel locked or invalid: keep the last estimate
        decel = train_deceleration(c, forces, mass_kg)
        self.train_decel += (decel - self.train_decel) * min(1.0, dt / c.decel_filter_s)

    # -- per axle ----------------------------------------------------------------------------

    def _axle(self, now: float, axle: _Axle, v: float | None, braking: bool, dt: float) -> Valve:
        c = self.config
        if v is None:
            return self._speed_lost(now, axle)
        v_ref = self._observe(now, axle, v)
        if not braking or v_ref < c.min_speed:
            return self._to_rolling(axle, now)
        if now < axle.inhibit_until:
            return self._to_rolling(axle, now)
        excess = -axle.accel - self.train_decel
        onset = slide_onset(c, axle.slip, v_ref, excess, axle.noise)
        if axle.mode in (Mode.ROLLING, Mode.LEVEL) and onset:
            axle.level = learnt_level(c, self._peak_force(axle, now))
            axle.onset_at = now
            self._enter(axle, Mode.RECOVERING, now)
        elif axle.mode == Mode.RECOVERING and recovered(c, axle.slip, axle.slip_pred, v_ref):
            axle.cycles += 1
            self._enter(axle, Mode.LEVEL, now)
        elif axle.mode == Mode.LEVEL:
            self._creep_level(axle, now, v_ref, dt)
        valve = FILL
        if axle.mode != Mode.ROLLING:
            axle.command = pressure_command(
                c,
                axle.level,
                axle.force if axle.force is not None else 0.0,
                self.train_decel,
                axle.slip_pred,
                v_ref,
                axle.mode == Mode.RECOVERING,
            )
            valve = servo_valve(c, axle.pressure, axle.command, axle.fill_step, axle.vent_step)
        if valve == VENT:
            axle.vent_time += dt
        at_reference = axle.slip < readhesion_threshold(c, v_ref)
        axle.out_of_fill_since, tripped = watchdog(
            c.safety_time_s, axle.out_of_fill_since, now, valve == FILL, at_reference
        )
        if tripped:
            self.safety_trips += 1
            axle.inhibit_until = now + c.inhibit_s
            return self._to_rolling(axle, now)
        return valve

    def _observe(self, now: float, axle: _Axle, v: float) -> float:
        """Slope, creep force, slip and predicted slip of a valid sample; returns v_ref."""
        c = self.config
        axle.valid = True
        axle.speeds.append((now, v))
        axle.accel, residual = line_fit(axle.speeds)
        if residual is not None:
            gain = min(1.0, 0.010 / c.noise_filter_s)
            axle.noise += gain * (residual - axle.noise)
        lag = 0.5 * (len(axle.speeds) - 1) * 0.010  # the slope's centre
        behind = now - c.loop_delay_s - lag
        if v > c.observe_min_speed and len(axle.speeds) >= 3:
            axle.forces.append((now, creep_force(c, axle.history.at(behind), axle.accel)))
        while axle.forces and axle.forces[0][0] < now - c.peak_window_s:
            axle.forces.popleft()
        recent = [f for _, f in itertools.islice(reversed(axle.forces), c.force_samples)]
        axle.force = sum(recent) / len(recent) if recent else None
        v_ref = self.v_ref if self.v_ref is not None else v
        axle.slip = max(0.0, v_ref - v)
        integral = axle.history.excess_integral(now - c.loop_delay_s)
        axle.slip_pred = predicted_slip(c, axle.slip, axle.accel, self.train_decel, integral)
        return v_ref

    def _peak_force(self, axle: _Axle, now: float) -> float:
        """The highest creep force (averaged over ``force_samples``) of the peak window."""
        values = [f for _, f in axle.forces]
        n = max(1, min(self.config.force_samples, len(values)))
        if not values:
            return self.config.brake_n_per_kpa * axle.pressure
        return max(sum(values[i : i + n]) / n for i in range(len(values) - n + 1))

    def _creep_level(self, axle: _Axle, now: float, v_ref: float, dt: float) -> None:
        """At the level: L creeps up; back to ROLLING once the cylinder has filled as far
        as the BCU lets it for ``release_s`` without a slide."""
        c = self.config
        if axle.slip < slip_setpoint(c, v_ref) and v_ref > c.creep_min_speed:
            axle.level *= 1.0 + level_creep_rate(c, now - axle.onset_at) * dt
        if (
            axle.level > axle.pressure + c.fill_band_kpa
            and axle.pressure <= axle.history.at(now - 0.1) + 1.0
        ):
            if now - axle.since > c.release_s:
                self._enter(axle, Mode.ROLLING, now)
        else:
            axle.since = now

    def _speed_lost(self, now: float, axle: _Axle) -> Valve:
        """An invalid speed: bridge a short outage of an axle under control, else FILL."""
        if axle.valid:
            self.invalid_events += 1
            axle.invalid_since = now
        axle.valid = False
        axle.speeds.clear()
        if axle.mode != Mode.ROLLING and now - axle.invalid_since <= self.config.bridge_s:
            return HOLD  # keep the pressure, never vent blind
        return self._to_rolling(axle, now)

    def _to_rolling(self, axle: _Axle, now: float) -> Valve:
        self._enter(axle, Mode.ROLLING, now)
        axle.level = float("inf")
        axle.out_of_fill_since = None
        return FILL

    @staticmethod
    def _enter(axle: _Axle, mode: Mode, now: float) -> None:
        if axle.mode != mode:
            axle.mode = mode
            axle.since = now

    # -- read-outs ---------------------------------------------------------------------------

    def active(self, axle: int) -> bool:
        """The WSP is acting on ``axle`` (anything but rolling)."""
        return self.axles[axle].mode != Mode.ROLLING

    @property
    def standstill(self) -> bool:
        return self.v_ref is not None and self.v_ref < 0.1 and all(a.valid for a in self.axles)

    @property
    def cycles(self) -> list[int]:
        return [a.cycles for a in self.axles]
