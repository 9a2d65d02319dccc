"""Wheel-slide protection: per-axle anti-slip valve decisions from the four axle speeds.

Reference speed: the fastest valid axle, never allowed to fall faster than the train can
decelerate (the last train deceleration seen while an axle rolled, plus a margin, at most
``max_decel``), so when every axle slides together the reference keeps the train's speed.

Per axle, every speed sample (10 ms): slip velocity dv = v_ref - v_axle, and the axle's
acceleration from a least-squares slope over the last ``slope_samples`` speeds (the raw
difference would be all noise). Thresholds grow with speed (offset + ratio x v_ref):

* hold:  dv > 0.4 m/s + 1 % v_ref, or the axle decelerates 1.5 m/s^2 beyond the train;
* vent:  dv > 0.8 m/s + 2.5 % v_ref, or 4.0 m/s^2 beyond the train with dv above the fill
  threshold;
* re-adhesion (fill): dv < 0.25 m/s + 0.5 % v_ref and no longer decelerating.

Per-axle states: ADHESION (valve FILL), HOLDING (HOLD), VENTING (VENT), RECOVERING (HOLD while
the wheel spins back up), REFILLING. The cylinder pressure at which the slide began is kept:
on re-adhesion the valve fills straight back to ``refill_fraction`` of it, then pulses
(``pulse_fill_s`` fill, ``pulse_hold_s`` hold) so the pressure creeps up to the adhesion limit
instead of jumping over it.
A slide cycle is counted each time an axle goes from VENTING through re-adhesion. A vent
takes off ``1 - vent_fraction`` of the pressure it started from; the WSP then holds for at
least ``recover_wait_s`` (or the loop delay it compensates, if longer) before venting again
(each further vent takes the same fraction

again), so that speeds which arrive late (the bench's gateway delays them) do not drive it
to vent a wheel that is already recovering.

Delay compensation (``loop_delay_s`` > 0, off by default): when the speeds arrive late and the
valves act late (on the bench both cross the gateway), the WSP predicts the speed it will
observe one loop delay ahead, Smith-predictor style. The wheel's measured acceleration a
already contains the creep force; the pressures applied since (known: they are the unit's
own) change it by ``-(R^2 / I) dF_b``, so

    v_pred = v + a D - (R^2 / I) * integral over the last D of (F_b(P(tau)) - F_b(P(t - D))) dtau

with F_b from the nominal brake-force chain (``newton_per_kpa`` x ``pad_friction``). Slip is
judged on the prediction (capped at the reference speed), while the WSP acts on the axle: a
wheel rolling in adhesion carries any brake force increase as creep force, which the
prediction would read as the start of a slide.



Safety: the valve may not stay out of FILL (holding or venting) for more than
``safety_time_s``; the watchdog then forces FILL and inhibits venting on that axle for
``inhibit_s`` (EN 15595 asks for such a timer). An axle whose speed is invalid never vents:
its valve is forced to FILL and the axle is flagged. Below ``min_speed`` the WSP is inactive
so the train can stop.
"""

from __future__ import annotations

import enum
import itertools
from collections import deque
from dataclasses import dataclass

from brake_unit_emulator.pneumatics import FILL, HOLD, VENT


class AxleState(enum.IntEnum):
    ADHESION = 0
    HOLDING = 1
    VENTING = 2
    RECOVERING = 3
    REFILLING = 4


VALVE_OF = {
    AxleState.ADHESION: FILL,
    AxleState.HOLDING: HOLD,
    AxleState.VENTING: VENT,
    AxleState.RECOVERING: HOLD,
}


@dataclass(frozen=True)
class WspConfig:
    wheel_radius_m: float
    axles: int = 4
    hold_offset: float = 0.4
    hold_ratio: float = 0.01
    vent_offset: float = 0.8
    vent_ratio: float = 0.025
    fill_offset: float = 0.25
    fill_ratio: float = 0.005
    hold_decel: float = 1.5  # m/s^2 beyond the train's deceleration
    vent_decel: float = 4.0
    reaccel: float = 1.0  # the wheel spins back up faster than this: re-adhesion under way
    slope_samples: int = 8
    max_decel: float = 1.6
    decel_margin: float = 0.3
    min_speed: float = 1.0
    vent_fraction: float = 0.7
    recover_wait_s: float = 0.1  # let a vent show in the speeds before venting again
    refill_fraction: float = 0.85
    pulse_fill_s: float = 0.03
    pulse_hold_s: float = 0.07
    refill_timeout_s: float = 2.0
    safety_time_s: float = 3.0
    inhibit_s: float = 1.5
    # delay compensation (0: off)
    loop_delay_s: float = 0.0
    inertia_kgm2: float = 140.0
    newton_per_kpa: float = 144.5  # pad clamping force per kPa, eq. (2) without phi
    pad_friction: float = 0.35


@dataclass
class _Axle:
    state: AxleState = AxleState.ADHESION
    speeds: deque | None = None
    since: float = 0.0  # entered the current state
    out_of_fill_since: float | None = None
    inhibit_until: float = -1.0
    valid: bool = False
    accel: float = 0.0
    slip: float = 0.0
    cycles: int = 0
    vent_time: float = 0.0
    history: deque | None = None  # (t, pressure) applied by the unit, for the predictor
    slide_pressure: float = 0.0  # cylinder pressure when the slide began, kPa
    vent_from: float = 0.0  # cylinder pressure when the current vent began, kPa
    pressure: float = 0.0


class WheelSlideProtection:
    """Pure: feed it the axle speeds each sample, read the valve commands."""

    def __init__(self, config: WspConfig) -> None:
        self.config = config
        horizon = max(2, round(config.loop_delay_s / 0.010) + 2)
        self.axles = [
            _Axle(speeds=deque(maxlen=config.slope_samples), history=deque(maxlen=horizon))
            for _ in range(config.axles)
        ]
        self.v_ref: float | None = None
        self.train_decel = 0.0
        self._ref_history: deque = deque(maxlen=50)
        self._t_prev: float | None = None
        self.safety_trips = 0
        self.invalid_events = 0
        self._recover_wait = max(config.recover_wait_s, config.loop_delay_s)

    def update(
        self,
        now: float,
        speeds: list[float | None],
        braking: bool,
        pressures: list[float] | None = None,
    ) -> list[int]:
        """One sample: axle speeds in rad/s (None when invalid) and the cylinder pressures
        (kPa); returns the valve commands."""
        c = self.config
        dt = 0.0 if self._t_prev is None else now - self._t_prev
        self._t_prev = now
        v_axle = [None if w is None else w * c.wheel_radius_m for w in speeds]
        self._update_reference(now, v_axle, dt)
        valves = []
        for i, (axle, v) in enumerate(zip(self.axles, v_axle, strict=True)):
            if pressures is not None:
                axle.pressure = pressures[i]
                axle.history.append((now, pressures[i]))
            valves.append(self._axle(now, axle, v, braking, dt))
        return valves

    def _predict(self, axle: _Axle, v: float) -> tuple[float, float]:
        """(speed the WSP will observe one loop delay from now, measured acceleration).

        Only the speed is extrapolated. Extrapolating the acceleration too (constant creep
        force) was tried and makes things worse: on the falling branch the creep force
        drops as the slip grows, so the predicted recovery comes too early and vents end
        before the wheel is saved."""

        c = self.config
        delay = c.loop_delay_s
        if delay <= 0.0 or len(axle.history) < 2 or axle.state == AxleState.ADHESION:
            # a rolling wheel's creep force follows the brake force, which the prediction
            # (constant creep force) would read as a slip at every brake application
            return v, axle.accel
        k = c.wheel_radius_m**2 / c.inertia_kgm2 * c.newton_per_kpa * c.pad_friction
        history = list(axle.history)
        p0 = history[0][1]  # the pressure behind the acceleration now observed
        integral = 0.0
        for (t0, p_a), (t1, p_b) in itertools.pairwise(history):
            integral += 0.5 * ((p_a - p0) + (p_b - p0)) * (t1 - t0)
        v_pred = v + axle.accel * delay - k * integral
        return v_pred, axle.accel

    # -- reference speed ----------------------------------------------------------------

    def _update_reference(self, now: float, v_axle: list[float | None], dt: float) -> None:
        c = self.config
        valid = [v for v in v_axle if v is not None]
        if not valid:
            return  # keep the last reference; nothing to learn from
        fastest = max(valid)
        if self.v_ref is None:
            self.v_ref = fastest
        else:
            limit = min(c.max_decel, self.train_decel + c.decel_margin)
            self.v_ref = max(fastest, self.v_ref - max(limit, c.decel_margin) * dt)
        rolling = any(a.state == AxleState.ADHESION and a.valid for a in self.axles)
        self._ref_history.append((now, self.v_ref))
        if rolling and len(self._ref_history) >= 20:
            t0, v0 = self._ref_history[0]
            if now > t0:
                self.train_decel = max(0.0, (v0 - self.v_ref) / (now - t0))

    # -- per axle -------------------------------------------------------------------------

    def _axle(self, now: float, axle: _Axle, v: float | None, braking: bool, dt: float) -> int:
        c = self.config
        if v is None:
            if axle.valid:
                self.invalid_events += 1
            axle.valid = False
            axle.speeds.clear()
            self._enter(axle, AxleState.ADHESION, now)
            axle.out_of_fill_since = None
            return FILL  # never release brakes on stale data
        axle.valid = True
        axle.speeds.append((now, v))
        axle.accel = _slope(axle.speeds)
        v_ref = self.v_ref if self.v_ref is not None else v
        v, accel = self._predict(axle, v)
        v_ref -= self.train_decel * c.loop_delay_s
        v = min(v, v_ref)  # a braked wheel does not overtake the train
        slip = max(0.0, v_ref - v)
        axle.slip = slip
        if not braking or v_ref < c.min_speed:
            self._enter(axle, AxleState.ADHESION, now)
            axle.out_of_fill_since = None
            return FILL
        hold = slip > c.hold_offset + c.hold_ratio * v_ref
        vent = slip > c.vent_offset + c.vent_ratio * v_ref
        fill_ok = slip < c.fill_offset + c.fill_ratio * v_ref
        excess = -accel - self.train_decel  # deceleration beyond the train's
        if excess > c.hold_decel:
            hold = True
        if excess > c.vent_decel and not fill_ok:
            vent = True
        if now < axle.inhibit_until:
            vent = hold = False
        state = axle.state
        if (vent or hold) and (
            state == AxleState.ADHESION
            or (
                state == AxleState.REFILLING
                and axle.pressure >= c.refill_fraction * axle.slide_pressure
            )
        ):
            # the pressure at which the wheel let go: only once it was refilled to near it,
            # so a wheel still recovering does not teach the WSP a needlessly low level
            axle.slide_pressure = axle.pressure
        if state in (AxleState.ADHESION, AxleState.REFILLING, AxleState.HOLDING):
            if vent:
                self._enter(axle, AxleState.VENTING, now)
            elif hold:
                self._enter(axle, AxleState.HOLDING, now)
            elif state == AxleState.HOLDING and fill_ok:
                self._enter(axle, AxleState.REFILLING, now)
            elif state == AxleState.REFILLING and now - axle.since > c.refill_timeout_s:
                self._enter(axle, AxleState.ADHESION, now)
        elif state == AxleState.VENTING:
            deep_enough = axle.pressure < c.vent_fraction * axle.vent_from
            if accel > c.reaccel or not hold or deep_enough:
                self._enter(axle, AxleState.RECOVERING, now)
        elif state == AxleState.RECOVERING:
            if fill_ok and accel < c.reaccel:
                axle.cycles += 1
                self._enter(axle, AxleState.REFILLING, now)
            elif vent and accel < -self.train_decel and now - axle.since > self._recover_wait:
                # still falling behind once the first vent had time to show: vent more
                self._enter(axle, AxleState.VENTING, now)
        if axle.state == AxleState.VENTING:
            axle.vent_time += dt
        valve = self._valve(axle, now)
        # watchdog: never keep a cylinder out of FILL for longer than the safety time
        if valve == FILL:
            axle.out_of_fill_since = None
        elif axle.out_of_fill_since is None:
            axle.out_of_fill_since = now
        elif now - axle.out_of_fill_since > c.safety_time_s:
            self.safety_trips += 1
            axle.inhibit_until = now + c.inhibit_s
            axle.out_of_fill_since = None
            self._enter(axle, AxleState.ADHESION, now)
            valve = FILL
        return valve

    def _valve(self, axle: _Axle, now: float) -> int:
        if axle.state == AxleState.REFILLING:
            c = self.config
            if axle.pressure < c.refill_fraction * axle.slide_pressure:
                axle.since = now  # pulses start once the fast refill is done
                return FILL
            phase = (now - axle.since) % (c.pulse_fill_s + c.pulse_hold_s)
            return FILL if phase < c.pulse_fill_s else HOLD
        return VALVE_OF[axle.state]

    @staticmethod
    def _enter(axle: _Axle, state: AxleState, now: float) -> None:
        if axle.state != state:
            if state == AxleState.VENTING:
                axle.vent_from = axle.pressure
            axle.state = state
            axle.since = now

    # -- read-outs ------------------------------------------------------------------------

    def active(self, axle: int) -> bool:
        """The WSP is acting on ``axle`` (anything but plain adhesion)."""
        return self.axles[axle].state != AxleState.ADHESION

    @property
    def standstill(self) -> bool:
        return self.v_ref is not None and self.v_ref < 0.1 and all(a.valid for a in self.axles)

    @property
    def cycles(self) -> list[int]:
        return [a.cycles for a in self.axles]


def _slope(samples: deque) -> float:
    """Least-squares slope of (t, v) samples, m/s^2 (0 with fewer than 3)."""
    n = len(samples)
    if n < 3:
        return 0.0
    mean_t = sum(t for t, _ in samples) / n
    mean_v = sum(v for _, v in samples) / n
    num = sum((t - mean_t) * (v - mean_v) for t, v in samples)
    den = sum((t - mean_t) ** 2 for t, _ in samples)
    return num / den if den > 0.0 else 0.0
