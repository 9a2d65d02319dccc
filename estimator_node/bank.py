"""The estimators of all axles and the inputs they need, assembled from timed samples.

Pure: speed and pressure samples go in with their time stamps, estimates come out. Shared by
the bus node, the log replay and the CSV mode, so all three compute exactly the same thing.

Per speed sample of an axle: the pressure aligned with it (see ``alignment``), the brake
force by the vehicle's brake-force law (seed eq. 2 with its pad friction phi_K(v, v0); v is
the wheel's speed omega R, v0 the fastest wheel's speed when a cylinder pressure first
exceeded the application threshold), the estimator update, and mu_hat = F_hat / Q with
Q = m g / n from the load of the brake command (or the configured mass).

Observability, decided from the inputs alone: a speed sample whose sensor reported no pulse
in its window, or slower than half a tooth per sensor window, tells nothing of the adhesion
force (a wheel held at zero by its brake does not move whatever the rail does). Such samples
are passed on flagged; each method says whether its estimate rests on one (``observable``).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from estimator_node.alignment import DelayEstimator, PressureHistory
from estimator_node.available import AvailableTracker
from estimator_node.reference import SpeedReference

GRAVITY = 9.81
#: no pressure above the application threshold for this long: the wheels roll free
FREE_ROLLING_S = 0.4


@dataclass(frozen=True)
class Assumptions:
    """What the estimator believes about the vehicle (from the vehicle file and flags)."""

    wheel_radius_m: float
    inertia_kgm2: float
    axles: int
    mass_kg: float  # used until a brake command brings the load
    application_threshold_kpa: float
    brake_force: Callable[[float, float, float], float]  # (kPa, v, v0) -> N
    #: a speed sample is the mean over its sensor window: it stands for the wheel half a
    #: window back, and the pressure that acted on it is the one received a window earlier
    sensor_window_s: float
    #: the axle speeds' period (s): the DBC's AxleSpeed cycle time where there is a bus
    sample_s: float
    #: slower than this (rad/s) a wheel is taken as held: half a tooth per sensor window
    min_observable_omega: float = 0.0
    #: running resistance (mass kg, speed m/s) -> N: with mu_hat, the train's deceleration
    #: for the speed reference of the available adhesion
    running_resistance: Callable[[float, float], float] | None = None


class Estimate(NamedTuple):
    """One axle's estimate (immutable: a held one is a new one; a named tuple, made a
    few times faster than a frozen dataclass, as every speed sample makes one)."""

    axle: int  # 0-based
    time: float  # of the speed sample that produced it
    mu: float
    force: float
    converged: bool
    stale: bool
    observable: bool = True
    lag_s: float = 0.0  # the estimate is of the wheel at ``time - lag_s``
    available: float = math.nan  # the available adhesion (peak of the curve), this axle
    available_valid: bool = False  # a slide has shown the peak, not too long ago

    @property
    def refers_to(self) -> float:
        return self.time - self.lag_s

    @property
    def valid(self) -> bool:
        return self.converged and not self.stale and self.observable


class Follower:
    """Another method's estimators on a bank's pairing: the same inputs at the same
    moments as the bank's own (the pairing does not depend on the method), so a replay of
    several methods aligns its inputs once. The bank hands it every paired input and every
    hold as they come; :meth:`estimates` runs the method over them afterwards, one compiled
    loop per axle, with the values and flags the bank's own estimates would have."""

    def __init__(self, make_estimator: Callable[[], object], axles: int) -> None:
        self.estimators = [make_estimator() for _ in range(axles)]
        # per axle: (t, omega, brake force, observable, q); a hold has q NaN
        self._inputs: list[list[tuple[float, float, float, bool, float]]] = [
            [] for _ in range(axles)
        ]

    def update(
        self, axle: int, t: float, omega: float, brake_force: float, observable: bool, q: float
    ) -> None:
        self._inputs[axle].append((t, omega, brake_force, observable, q))

    def hold(self, axle: int, t: float) -> None:
        self._inputs[axle].append((t, math.nan, math.nan, False, math.nan))

    def estimates(self, axle: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The axle's estimates, one per input since the first update: the time each is of
        (``refers_to``), mu, whether it is valid and whether it was produced (converged on
        fresh inputs; a hold keeps the last estimate flagged stale, so neither)."""
        rows = self._inputs[axle]
        self._inputs[axle] = []
        columns = np.array(rows, np.float64).reshape(-1, 5)
        t, omega, force, observable, q = columns.T
        estimator = self.estimators[axle]
        mu, converged, seen = estimator.replay(
            t.copy(), omega.copy(), force.copy(), observable.astype(np.bool_), q.copy()
        )
        fresh = ~np.isnan(q)
        made = np.cumsum(fresh) > 0  # a hold before any estimate holds nothing
        produced = converged & fresh
        valid = produced & seen
        lag = estimator.lag_s
        return t[made] - lag, mu[made], valid[made], produced[made]


def _held(last: Estimate | None, t: float) -> Estimate | None:
    """``last`` kept at ``t``, flagged stale (None if there is none yet)."""
    if last is None:
        return None
    return Estimate(
        last.axle,
        t,
        last.mu,
        last.force,
        last.converged,
        True,
        last.observable,
        last.lag_s,
        last.available,
        last.available_valid,
    )


class EstimatorBank:
    """One estimator per axle plus the alignment of their inputs."""

    def __init__(
        self,
        make_estimator: Callable[[], object] | None,
        assumptions: Assumptions,
        pressure_delay_s: float | None = 0.2,
        max_pressure_age_s: float = 0.1,
        available: bool = True,
    ) -> None:
        """``pressure_delay_s`` None: estimate the delay from the data. A speed sample whose
        pressure has not arrived yet waits for it up to ``max_pressure_age_s``.
        ``available`` False: no available-adhesion estimate (NaN, never valid), for a replay
        that scores only the adhesion in use (the tracker is a third of a replay's cost).
        ``make_estimator`` None: the pairing alone, for :meth:`follow`-ers (a replay, whose
        methods all run compiled over the paired inputs afterwards); it makes no estimate."""
        self.assumptions = assumptions
        n = assumptions.axles
        self.estimators = [make_estimator() for _ in range(n)] if make_estimator is not None else []
        horizon = max(2.0, (pressure_delay_s or 0.0) + 4.0 * max_pressure_age_s + 0.5)
        self.history = [PressureHistory(horizon) for _ in range(n)]
        self.fixed_delay = pressure_delay_s
        self.delay_estimator = (
            DelayEstimator(
                assumptions.wheel_radius_m, assumptions.inertia_kgm2, sample_s=assumptions.sample_s
            )
            if pressure_delay_s is None
            else None
        )
        self._auto_delay = assumptions.sensor_window_s  # until the data says otherwise
        self.max_pressure_age = max_pressure_age_s
        self.mass_kg = assumptions.mass_kg
        self.v0: float | None = None
        self._wheel_speed = [0.0] * n
        self.latest: list[Estimate | None] = [None] * n
        #: every estimate made, in order, is also given to this (replay collects them here)
        self.on_estimate: Callable[[Estimate], None] | None = None
        # pairing: speed samples waiting for their pressure, and what became of them
        self._waiting: list[deque[tuple[float, float]]] = [deque() for _ in range(n)]
        self.speeds = [0] * n
        self.pressures = [0] * n
        self.paired = [0] * n
        self.gave_up = [0] * n  # waited max_pressure_age_s, no pressure: held
        self.too_early = [0] * n  # t - delay before the oldest stored pressure: held
        self._short = [0.0] * n  # by how much the newest pressure missed t - delay, last give-up
        # the available adhesion: a train-speed reference from the axle speeds, per axle the
        # peak of the curve from the (creep, mu_hat) pairs of slides
        self.available = (
            AvailableTracker(SpeedReference(assumptions.wheel_radius_m, n), n)
            if available
            else None
        )
        self._last_applied = -math.inf  # the last time a pressure above the threshold came
        self.followers: list[Follower] = []

    def follow(self, make_estimator: Callable[[], object]) -> Follower:
        """Another method on this bank's pairing (see :class:`Follower`)."""
        follower = Follower(make_estimator, self.assumptions.axles)
        self.followers.append(follower)
        return follower

    @property
    def delay_s(self) -> float:
        if self.fixed_delay is not None:
            return self.fixed_delay
        found = self.delay_estimator.delay_s if self.delay_estimator is not None else None
        return found if found is not None else self._auto_delay

    def alignment(self) -> str:
        """How the pressure delay was chosen: given, or found (or not) from the data."""
        if self.fixed_delay is not None:
            return f"given, {self.fixed_delay:.3f} s"
        est = self.delay_estimator
        if est is not None and est.delay_s is not None:
            return f"auto: {est.status}"
        status = est.status if est is not None else "not found"
        return f"auto: {status}; using {self._auto_delay:.3f} s (the sensor window)"

    def stats(self) -> dict[str, object]:
        """The pairing's counters, for the node's and the replay's reports."""
        return {
            "pressure_delay_s": self.delay_s,
            "alignment": self.alignment(),
            "speeds": list(self.speeds),  # speed samples received, per axle
            "paired": list(self.paired),
            "unpaired": [g + e for g, e in zip(self.gave_up, self.too_early, strict=True)],
            # of which: no pressure that much older than the speed had come yet (the data's
            # first delay's worth), and waited for one in vain
            "too_early": list(self.too_early),
            "gave_up": list(self.gave_up),
        }

    def unpaired_reason(self) -> str | None:
        """None if some speed sample was paired with a pressure; else why none was (one
        line, for an error message)."""
        if sum(self.paired) or not sum(self.speeds):
            return None
        d = self.delay_s
        head = f"no speed sample could be paired with a pressure received {d:.3f} s earlier"
        for i in range(self.assumptions.axles):
            if not self.speeds[i]:
                continue
            if not self.pressures[i]:
                return f"{head}: no pressure of axle {i + 1} arrived"
            if self.gave_up[i]:
                return (
                    f"{head}: the pressures of axle {i + 1} come more than "
                    f"{self.max_pressure_age:.3f} s (the longest a speed waits) after the "
                    f"speeds they pair with; when a speed stopped waiting, the newest was "
                    f"{self._short[i]:.3f} s older than needed (are the data in time order?)"
                )
            if self.too_early[i]:
                return (
                    f"{head}: axle {i + 1} has no pressure that much older than its speeds "
                    "(the data are shorter than the delay); try a shorter --pressure-delay "
                    "or auto"
                )
        return head

    def set_mass(self, mass_kg: float) -> None:
        self.mass_kg = mass_kg

    def pressure(self, axle: int, t: float, pressure_kpa: float) -> Estimate | None:
        """A pressure sample; returns the newest estimate of a speed sample that was waiting
        for it, if any."""
        self.pressures[axle] += 1
        self.history[axle].add(t, pressure_kpa)
        if pressure_kpa > self.assumptions.application_threshold_kpa:
            self._last_applied = t
        if self.delay_estimator is not None:
            self.delay_estimator.add_pressure(axle, t, pressure_kpa)
        return self._release(axle, t) if self._waiting[axle] else None

    def hold(self, axle: int, t: float) -> Estimate | None:
        """The axle's input went stale: keep the last estimate, flagged."""
        for follower in self.followers:
            follower.hold(axle, t)
        held = _held(self.latest[axle], t)
        if held is not None:
            self.latest[axle] = held
        return held

    def speed(self, axle: int, t: float, omega: float, sensor_ok: bool = True) -> Estimate | None:
        """A speed sample (``sensor_ok`` False: its sensor saw no pulse in the window),
        paired with the pressure received ``delay_s`` before it: at once
        if that pressure is in, else when it arrives (see :meth:`pressure`); a sample that
        waited ``max_pressure_age`` in vain is held. Returns the newest estimate this call
        made (all of them go to ``on_estimate``)."""
        self.speeds[axle] += 1
        if self.available is not None:
            self._reference(axle, t, omega)
        if self.delay_estimator is not None:
            v = omega * self.assumptions.wheel_radius_m
            gain = self.assumptions.brake_force(1.0, v, self.v0 if self.v0 is not None else v)
            self.delay_estimator.add_speed(axle, t, omega, gain)
        waiting = self._waiting[axle]
        if not waiting:  # the common case: nothing waits, the pressure is in
            when = t - self.delay_s
            if when <= self.history[axle].latest_time:
                estimate = self._pair(axle, t, omega, when, sensor_ok)
                if estimate is not None and self.on_estimate is not None:
                    self.on_estimate(estimate)
                return estimate
        waiting.append((t, omega, sensor_ok))
        return self._release(axle, t)

    def finish(self) -> None:
        """End of the data: the speed samples still waiting for a pressure are held."""
        for axle in range(self.assumptions.axles):
            self._release(axle, float("inf"))

    def _release(self, axle: int, now: float) -> Estimate | None:
        """Pair the axle's waiting speed samples whose pressure is in (oldest first); hold
        those that waited too long."""
        waiting = self._waiting[axle]
        history = self.history[axle]
        newest = None
        while waiting:
            t, omega, sensor_ok = waiting[0]
            when = t - self.delay_s
            if when <= history.latest_time:
                waiting.popleft()
                estimate = self._pair(axle, t, omega, when, sensor_ok)
            elif now - t > self.max_pressure_age:
                waiting.popleft()
                self.gave_up[axle] += 1
                self._short[axle] = when - history.latest_time
                estimate = self.hold(axle, t)
            else:
                break
            if estimate is not None:
                newest = estimate
                if self.on_estimate is not None:
                    self.on_estimate(estimate)
        return newest

    def _pair(
        self, axle: int, t: float, omega: float, when: float, sensor_ok: bool
    ) -> Estimate | None:
        a = self.assumptions
        pressure = self.history[axle].at(when)
        if pressure is None:
            self.too_early[axle] += 1
            return self.hold(axle, t)
        self.paired[axle] += 1
        v_wheel = omega * a.wheel_radius_m
        self._wheel_speed[axle] = v_wheel
        if self.v0 is None and pressure > a.application_threshold_kpa:
            self.v0 = max(self._wheel_speed)
        elif self.v0 is not None and all(
            (h.held(when) or 0.0) < 0.5 * a.application_threshold_kpa for h in self.history
        ):
            self.v0 = None  # released: the next application sets a new v0
        v0 = self.v0 if self.v0 is not None else v_wheel
        brake_force = a.brake_force(pressure, v_wheel, v0)
        observable = sensor_ok and omega >= a.min_observable_omega
        q = self.mass_kg * GRAVITY / a.axles
        for follower in self.followers:
            follower.update(axle, t, omega, brake_force, observable, q)
        if not self.estimators:
            return None  # the pairing alone
        estimator = self.estimators[axle]
        force = estimator.update(t, omega, brake_force, observable)
        mu, converged = force / q, estimator.converged(t)
        valid = converged and estimator.observable
        # the available adhesion pairs mu with the creep of the instant it is of
        if self.available is not None:
            of = t - estimator.lag_s - estimator.pairing_lag_s
            available, available_valid = self.available.estimate(axle, of, mu, valid)
        else:
            available, available_valid = math.nan, False
        estimate = Estimate(
            axle,
            t,
            mu,
            force,
            converged,
            False,
            estimator.observable,
            estimator.lag_s,
            available,
            available_valid,
        )
        self.latest[axle] = estimate
        return estimate

    def _reference(self, axle: int, t: float, omega: float) -> None:
        """The speed sample to the available adhesion's train-speed reference, with what the
        bank knows: whether a brake acts (no pressure above the threshold for 0.4 s before the
        one that acts now: the wheels roll free) and the deceleration the estimates give."""
        a = self.assumptions
        free = t - self.delay_s - self._last_applied > FREE_ROLLING_S
        decel = None
        mus = [e.mu for e in self.latest if e is not None and e.valid]
        speed = self.available.reference.speed
        if mus and speed is not None:
            resistance = a.running_resistance(self.mass_kg, speed) if a.running_resistance else 0.0
            decel = GRAVITY * sum(mus) / len(mus) + resistance / self.mass_kg
        self.available.speed(axle, t, omega, free_rolling=free, decel=decel)
