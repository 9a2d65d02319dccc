"""Wheel-slide protection: per-axle anti-slip valve decisions from the four axle speeds.

Reference speed: the fastest valid axle; when every axle is slower than the train can have
slowed down, the reference is extrapolated at the train's deceleration (plus
``decel_margin``, at most ``max_decel``), so when every axle slides together it keeps the
train's speed. The train's deceleration comes from the brake forces, not from the
reference itself: each turning wheel's creep force is F_b + (I / R^2) a (its brake force
from the cylinder pressure one loop delay ago, the pressure behind the acceleration now
observed, plus its inertia times its acceleration), and the train decelerates at their sum
over the car's mass (the BCU's load-weighed mass), low-pass filtered. Learnt from the
reference, the deceleration would measure its own extrapolation rate, and the margin would
ratchet it up until the reference collapsed onto four locked wheels. A locked wheel tells
nothing (its creep force is anything up to its brake force) and is left out.

Per axle, every speed sample (10 ms): slip velocity dv = v_ref - v_axle, and the axle's
acceleration a from a least-squares slope over the last ``slope_samples`` speeds (the raw
difference would be all noise). Thresholds grow with speed (offset + ratio x v_ref:
:func:`hold_threshold`, :func:`vent_threshold`, :func:`readhesion_threshold`);
:func:`slip_demand` adds the axle's deceleration beyond the train's:

* hold:  dv > 0.4 m/s + 1 % v_ref, or the axle decelerates 1.5 m/s^2 beyond the train;
* vent:  dv > 0.8 m/s + 2.5 % v_ref, or 4.0 m/s^2 beyond the train with dv above the
  re-adhesion threshold; or a hold that has lasted ``hold_limit_s`` without the slip falling
  below where it began (:func:`hold_has_stalled`: the wheel is past the adhesion peak, where
  holding the pressure cannot save it);
* re-adhesion: dv < 0.25 m/s + 0.5 % v_ref.

While the watchdog inhibits an axle, neither hold nor vent is asked for.

Per-axle states and their valves: ADHESION (FILL), HOLDING (HOLD), VENTING (VENT),
RECOVERING (HOLD while the wheel spins back up), REFILLING (FILL straight back to
``refill_fraction`` of the pressure at which the slide began, then pulses of ``pulse_fill_s``
FILL and ``pulse_hold_s`` HOLD, so the pressure creeps up to the adhesion limit instead of
jumping over it). Transitions (:func:`next_state`), tried in this order, the first that
matches wins; a is the axle's acceleration:

===========  =================================================  ==========
from         event                                              to
===========  =================================================  ==========
ADHESION,    vent                                               VENTING
HOLDING,
REFILLING
ADHESION,    hold                                               HOLDING
HOLDING,
REFILLING
HOLDING      re-adhesion                                        REFILLING
REFILLING    pulsing for more than ``refill_timeout_s``         ADHESION
VENTING      a > ``reaccel`` (spinning back up), no hold, or    RECOVERING
             the pressure below ``vent_fraction`` of where
             the vent began
RECOVERING   re-adhesion and a < ``reaccel``                    REFILLING
RECOVERING   vent, a < ``reaccel`` and in the state for more    VENTING
             than the recovery wait
===========  =================================================  ==========

Before the table, any state goes to ADHESION (valve FILL) when the train is not braking or
the reference is below ``min_speed`` (the WSP is inactive so the train can stop), and on an
invalid speed (below); after it, the watchdog (:func:`watchdog`) may send it to ADHESION.

A slide cycle is counted on each RECOVERING -> REFILLING. A vent takes off
``1 - vent_fraction`` of the pressure it started from; the recovery wait (``recover_wait_s``,
or the loop delay it compensates if longer) keeps the WSP from venting again before the first
vent can show in the speeds (each further vent takes the same fraction again), so that speeds
which arrive late (the bench's gateway delays them) do not drive it to vent a wheel that is
already recovering. The slide's pressure is taken when hold or vent is asked for in ADHESION,
or in REFILLING once the cylinder is back at ``refill_fraction`` of the last one: a wheel
still recovering would teach the WSP a needlessly low level.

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
"""

from __future__ import annotations

import enum
import itertools
import math
from collections import deque
from dataclasses import dataclass

from brake_unit_emulator.pneumatics import FILL, HOLD, VENT
from brake_unit_emulator.slide import reference_speed, speed_outage, watchdog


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
    axles: int
    #: the axle speeds' period: the DBC's AxleSpeed cycle time
    sample_s: float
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


# -- per-axle decisions (pure) ----------------------------------------------------------


def hold_threshold(config: WspConfig, v_ref: float) -> float:
    """Slip velocity (m/s) above which the pressure is held."""
    return config.hold_offset + config.hold_ratio * v_ref


def vent_threshold(config: WspConfig, v_ref: float) -> float:
    """Slip velocity (m/s) above which the cylinder is vented."""
    return config.vent_offset + config.vent_ratio * v_ref


def readhesion_threshold(config: WspConfig, v_ref: float) -> float:
    """Slip velocity (m/s) below which the wheel has re-adhered."""
    return config.fill_offset + config.fill_ratio * v_ref


@dataclass(frozen=True, slots=True)
class Demand:
    """What one speed sample asks of an axle."""

    hold: bool
    vent: bool
    readhesion: bool  # slip below the re-adhesion threshold


def slip_demand(config: WspConfig, slip: float, v_ref: float, excess_decel: float) -> Demand:
    """Hold, vent and re-adhesion from the slip velocity (m/s) at the reference speed and the
    axle's deceleration beyond the train's (``excess_decel``, m/s^2)."""
    readhesion = slip < readhesion_threshold(config, v_ref)
    hold = slip > hold_threshold(config, v_ref) or excess_decel > config.hold_decel
    vent = slip > vent_threshold(config, v_ref) or (
        excess_decel > config.vent_decel and not readhesion
    )
    return Demand(hold=hold, vent=vent, readhesion=readhesion)


def hold_has_stalled(config: WspConfig, held_s: float, slip: float, hold_slip: float) -> bool:
    """A hold of ``held_s`` beyond ``hold_limit_s`` whose slip has not fallen below
    ``hold_slip``, where it began: the wheel is past the adhesion peak."""
    return held_s > config.hold_limit_s and slip >= hold_slip


def next_state(
    config: WspConfig,
    state: AxleState,
    demand: Demand,
    accel: float,
    in_state_s: float,
    vented_deep: bool,
) -> AxleState:
    """The module docstring's transition table, first match wins.

    ``accel``: the axle's acceleration (m/s^2); ``in_state_s``: time since the axle entered
    ``state`` (in REFILLING: since its pulses began); ``vented_deep``: the cylinder is below
    ``vent_fraction`` of where the vent began.
    """
    if state in (AxleState.ADHESION, AxleState.REFILLING, AxleState.HOLDING):
        if demand.vent:
            return AxleState.VENTING
        if demand.hold:
            return AxleState.HOLDING
        if state == AxleState.HOLDING and demand.readhesion:
            return AxleState.REFILLING
        if state == AxleState.REFILLING and in_state_s > config.refill_timeout_s:
            return AxleState.ADHESION
    elif state == AxleState.VENTING:
        if accel > config.reaccel or not demand.hold or vented_deep:
            return AxleState.RECOVERING
    elif state == AxleState.RECOVERING:
        if demand.readhesion and accel < config.reaccel:
            return AxleState.REFILLING
        if demand.vent and accel < config.reaccel and in_state_s > recovery_wait(config):
            # not spinning back up once the first vent had time to show (still falling
            # behind, or held locked by a brake the rail cannot carry): vent more
            return AxleState.VENTING
    return state


def recovery_wait(config: WspConfig) -> float:
    """Time (s) in RECOVERING before venting again: long enough for a vent to show in the
    speeds, at least the loop delay."""
    return max(config.recover_wait_s, config.loop_delay_s)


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
        horizon = max(2, round(config.loop_delay_s / config.sample_s) + 2)
        self.axles = [
            _Axle(speeds=deque(maxlen=config.slope_samples), history=deque(maxlen=horizon))
            for _ in range(config.axles)
        ]
        self.v_ref: float | None = None
        self.train_decel = 0.0
        self._t_prev: float | None = None
        self.safety_trips = 0
        self.invalid_events = 0

    def warm(self) -> None:
        """Load the compiled reference, outage bridge and safety timer now, not on the
        first sample."""
        c = self.config
        reference_speed(math.nan, 1.0, 0.0, c.max_decel, c.decel_margin, 0.01)
        speed_outage(True, math.nan, 0.0, False, c.bridge_s)
        watchdog(1.0, None, 0.0, False, False)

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
        force) would make things worse: on the falling branch the creep force drops as the
        slip grows, so the predicted recovery would come too early and vents would end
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
        fastest = max((v for v in v_axle if v is not None), default=-math.inf)
        v_ref = reference_speed(
            math.nan if self.v_ref is None else self.v_ref,
            fastest,
            self.train_decel,
            c.max_decel,
            c.decel_margin,
            dt,
        )
        self.v_ref = None if math.isnan(v_ref) else v_ref

    # -- per axle -------------------------------------------------------------------------

    def _axle(self, now: float, axle: _Axle, v: float | None, braking: bool, dt: float) -> int:
        """One axle's sample: the module docstring's transition table, then the watchdog."""
        c = self.config
        if v is None:
            return self._speed_lost(now, axle)
        slip, accel, v_ref = self._observe(now, axle, v)
        if not braking or v_ref < c.min_speed:
            return self._to_adhesion(axle, now)
        demand = self._demand(now, axle, slip, v_ref, accel)
        self._note_slide_pressure(axle, demand)
        state = axle.state
        vented_deep = axle.pressure < c.vent_fraction * axle.vent_from
        new = next_state(c, state, demand, accel, now - axle.since, vented_deep)
        if state == AxleState.RECOVERING and new == AxleState.REFILLING:
            axle.cycles += 1
        self._enter(axle, new, now)
        if axle.state == AxleState.VENTING:
            axle.vent_time += dt
        valve = self._valve(axle, now)
        axle.out_of_fill_since, tripped = watchdog(
            c.safety_time_s, axle.out_of_fill_since, now, valve == FILL, demand.readhesion
        )
        if tripped:
            self.safety_trips += 1
            axle.inhibit_until = now + c.inhibit_s
            self._enter(axle, AxleState.ADHESION, now)
            valve = FILL
        return valve

    def _speed_lost(self, now: float, axle: _Axle) -> int:
        """An invalid speed: bridge a short outage of a slide under control, else FILL."""
        began, axle.invalid_since, hold = speed_outage(
            axle.valid,
            axle.invalid_since,
            now,
            axle.state != AxleState.ADHESION,
            self.config.bridge_s,
        )
        self.invalid_events += began
        axle.valid = False
        axle.speeds.clear()  # a slope across the gap would be made up
        if hold:
            return HOLD  # keep the pressure, never vent blind
        return self._to_adhesion(axle, now)  # never release brakes on stale data

    def _to_adhesion(self, axle: _Axle, now: float) -> int:
        self._enter(axle, AxleState.ADHESION, now)
        axle.out_of_fill_since = None
        return FILL

    def _observe(self, now: float, axle: _Axle, v: float) -> tuple[float, float, float]:
        """(slip velocity, acceleration, reference speed) of a valid speed sample, as judged:
        on the prediction one loop delay ahead."""
        c = self.config
        axle.valid = True
        axle.speeds.append((now, v))
        axle.accel = _slope(axle.speeds)
        v_ref = self.v_ref if self.v_ref is not None else v
        v, accel = self._predict(axle, v)
        v_ref -= self.train_decel * c.loop_delay_s
        v = min(v, v_ref)  # a braked wheel does not overtake the train
        slip = max(0.0, v_ref - v)
        axle.slip = slip
        return slip, accel, v_ref

    def _demand(self, now: float, axle: _Axle, slip: float, v_ref: float, accel: float) -> Demand:
        """The thresholds' demand, a stalled hold made a vent, nothing while inhibited."""
        c = self.config
        demand = slip_demand(c, slip, v_ref, -accel - self.train_decel)
        vent = demand.vent or (
            axle.state == AxleState.HOLDING
            and not demand.readhesion
            and hold_has_stalled(c, now - axle.since, slip, axle.hold_slip)
        )
        if now < axle.inhibit_until:
            return Demand(hold=False, vent=False, readhesion=demand.readhesion)
        return Demand(hold=demand.hold, vent=vent, readhesion=demand.readhesion)

    def _note_slide_pressure(self, axle: _Axle, demand: Demand) -> None:
        """The pressure at which the wheel let go: in ADHESION, or in REFILLING only once
        refilled to near the last one."""
        if (demand.vent or demand.hold) and (
            axle.state == AxleState.ADHESION
            or (
                axle.state == AxleState.REFILLING
                and axle.pressure >= self.config.refill_fraction * axle.slide_pressure
            )
        ):
            axle.slide_pressure = axle.pressure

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
