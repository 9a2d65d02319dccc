"""Wheel-slide protection: per-axle anti-slip valve decisions from the four axle speeds.

Reference speed: the fastest valid axle; when every axle is slower than the train can have
slowed down, the reference is extrapolated at the train's deceleration (plus
``decel_margin``, at most ``max_decel``), so when every axle slides together it keeps the
train's speed. The train's deceleration comes from the brake forces, not from the
reference itself: each turning wheel's creep force is F_b + (I / R^2) a (its brake force
from the cylinder pressure one loop delay ago, the pressure behind the acceleration now
observed, plus its inertia times its acceleration), and the train decelerates at their sum
over the car's mass (the BCU's load-weighed mass), low-pass filtered. Learnt from the
reference, as an earlier version did, the deceleration measures its own extrapolation
rate; the margin then ratchets it up until the reference collapses onto four locked wheels.
A locked wheel tells nothing (its creep force is anything up to its brake force) and is
left out.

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



Safety: a wheel may not be kept below the reference with its valve out of FILL (holding or
venting) for more than ``safety_time_s``; the watchdog then forces FILL and inhibits
venting on that axle for ``inhibit_s`` (EN 15595 asks for such a timer). The timer stops
once the wheel is back at the reference (re-adhesion seen in its speed, whatever the state
still waits for): a wheel saved from a deep slide at 250 km/h on the low-adhesion set
with the bench's 0.3 s loop delay takes 2-3 s to spin back up, and a watchdog that
re-applied it then would lock it again. A wheel that never comes back (a seized axle, a
sensor reading low) still trips it. An axle whose speed is invalid never vents: for the
first ``bridge_s`` of the outage an axle the WSP was acting on holds its pressure (a burst of
lost frames should not throw away a slide the WSP has under control), after that, or at
once for an axle it was not acting on, its valve is forced to FILL and the axle is flagged.
Below ``min_speed`` the WSP is inactive so the train can stop.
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
    decel_margin: float = 0.15  # the reference falls a little faster than the train: a low
    # reference is corrected by the next wheel that rolls, a high one by none
    decel_filter_s: float = 0.3  # time constant of the deceleration observer
    observe_min_speed: float = 0.5  # slower wheels are treated as locked (unobservable)
    min_speed: float = 1.0
    vent_fraction: float = 0.7
    recover_wait_s: float = 0.1  # let a vent show in the speeds before venting again
    hold_limit_s: float = 1.0  # a hold that has not stopped the slip growing becomes a vent
    refill_fraction: float = 0.85
    pulse_fill_s: float = 0.03
    pulse_hold_s: float = 0.07
    refill_timeout_s: float = 2.0
    bridge_s: float = 0.2  # a speed outage this short holds (never vents), then fills
    safety_time_s: float = 8.0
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
    invalid_since: float = 0.0
    accel: float = 0.0
    slip: float = 0.0
    cycles: int = 0
    vent_time: float = 0.0
    history: deque | None = None  # (t, pressure) applied by the unit, for the predictor
    hold_slip: float = 0.0  # slip when the current hold began, m/s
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
        self._t_prev: float | None = None
        self.safety_trips = 0
        self.invalid_events = 0
        self._recover_wait = max(config.recover_wait_s, config.loop_delay_s)

    def update(
        self,
        now: float,
        speeds: list[float | None],
        braking: bool,
        pressures: list[float],
        mass_kg: float,
    ) -> list[int]:
        """One sample: axle speeds in rad/s (None when invalid), the cylinder pressures
        (kPa) and the car's mass (kg, as load-weighed); returns the valve commands."""
        c = self.config
        dt = 0.0 if self._t_prev is None else now - self._t_prev
        self._t_prev = now
        v_axle = [None if w is None else w * c.wheel_radius_m for w in speeds]
        self._update_reference(now, v_axle, dt)
        valves = []
        for i, (axle, v) in enumerate(zip(self.axles, v_axle, strict=True)):
            axle.pressure = pressures[i]
            axle.history.append((now, pressures[i]))
            valves.append(self._axle(now, axle, v, braking, dt))
        self._observe_decel(v_axle, mass_kg, dt)
        return valves

    def _observe_decel(self, v_axle: list[float | None], mass_kg: float, dt: float) -> None:
        c = self.config
        k_brake = c.newton_per_kpa * c.pad_friction
        m_wheel = c.inertia_kgm2 / c.wheel_radius_m**2
        forces = [
            k_brake * axle.history[0][1] + m_wheel * axle.accel
            for axle, v in zip(self.axles, v_axle, strict=True)
            if v is not None and v > c.observe_min_speed and axle.history
        ]
        if not forces:
            return  # every wheel locked or invalid: keep the last estimate
        decel = min(c.max_decel, max(0.0, sum(forces) * c.axles / len(forces) / mass_kg))
        self.train_decel += (decel - self.train_decel) * min(1.0, dt / c.decel_filter_s)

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
            rate = min(c.max_decel, self.train_decel + c.decel_margin)
            self.v_ref = max(fastest, self.v_ref - rate * dt)

    # -- per axle -------------------------------------------------------------------------

    def _axle(self, now: float, axle: _Axle, v: float | None, braking: bool, dt: float) -> int:
        c = self.config
        if v is None:
            if axle.valid:
                self.invalid_events += 1
                axle.invalid_since = now
            axle.valid = False
            axle.speeds.clear()  # a slope across the gap would be made up
            if axle.state != AxleState.ADHESION and now - axle.invalid_since <= c.bridge_s:
                return HOLD  # bridge a short outage: keep the pressure, never vent blind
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
        state = axle.state
        if (
            state == AxleState.HOLDING
            and now - axle.since > c.hold_limit_s
            and slip >= axle.hold_slip
            and not fill_ok
        ):
            # holding has not stopped the slip growing: the wheel is past the adhesion
            # peak, where holding the pressure cannot save it
            vent = True
        if now < axle.inhibit_until:
            vent = hold = False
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
            elif vent and accel < c.reaccel and now - axle.since > self._recover_wait:
                # not spinning back up once the first vent had time to show (still falling
                # behind, or held locked by a brake the rail cannot carry): vent more
                self._enter(axle, AxleState.VENTING, now)
        if axle.state == AxleState.VENTING:
            axle.vent_time += dt
        valve = self._valve(axle, now)
        # watchdog: never keep a wheel below the reference with its cylinder out of FILL
        # for longer than the safety time
        if valve == FILL or fill_ok:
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
            elif state == AxleState.HOLDING:
                axle.hold_slip = axle.slip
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
