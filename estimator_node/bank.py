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

from bench.laws import davis_force, tread_force
from bench.vehicle import GRAVITY
from estimator_node import pairing
from estimator_node.alignment import DelayEstimator
from estimator_node.available import AvailableTracker
from estimator_node.pairing import (
    B_LAST_APPLIED,
    B_MASS,
    B_SIZE,
    B_V0,
    NOT_YET,
    TOO_EARLY,
    history_add,
    history_latest,
    pair_sample,
    reference_sample,
)
from estimator_node.reference import SpeedReference


@dataclass(frozen=True)
class Assumptions:
    """What the estimator believes about the vehicle (from the vehicle file and flags)."""

    wheel_radius_m: float
    inertia_kgm2: float
    axles: int
    mass_kg: float  # used until a brake command brings the load
    application_threshold_kpa: float
    #: the brake force law (seed eq. 2): the arguments of ``bench.laws.tread_force`` after
    #: (kPa, v, v0), as ``bench.vehicle.Brake.law`` gives them
    brake_law: tuple[float, ...]
    #: a speed sample is the mean over its sensor window: it stands for the wheel half a
    #: window back, and the pressure that acted on it is the one received a window earlier
    sensor_window_s: float
    #: the axle speeds' period (s): the DBC's AxleSpeed cycle time where there is a bus
    sample_s: float
    #: slower than this (rad/s) a wheel is taken as held: half a tooth per sensor window
    min_observable_omega: float = 0.0
    #: the Davis running resistance's a, b, c (N per kN of weight, v in km/h), None for
    #: none: with mu_hat, the train's deceleration for the speed reference of the available
    #: adhesion
    resistance_law: tuple[float, float, float] | None = None

    def brake_force(self, pressure_kpa: float, v: float, v0: float) -> float:
        """Braking force at the wheel tread, N, for a gauge pressure in kPa."""
        return tread_force(pressure_kpa, v, v0, *self.brake_law)

    def running_resistance(self, mass_kg: float, v: float) -> float:
        """Running resistance (N) of a car of ``mass_kg`` at ``v`` m/s (0 if none)."""
        if self.resistance_law is None:
            return 0.0
        return davis_force(mass_kg * GRAVITY * 1e-3, *self.resistance_law, v)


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


class PairedInputs:
    """Each axle's paired inputs as a bank hands them to its followers, and its holds,
    recorded once for all of them (the pairing does not depend on the method): per input
    (t, omega, brake force, observable, q); a hold has q NaN."""

    def __init__(self, axles: int) -> None:
        self._rows: list[list[tuple[float, float, float, bool, float]]] = [[] for _ in range(axles)]
        self._columns: dict[int, tuple[np.ndarray, ...]] = {}

    @property
    def axles(self) -> int:
        return len(self._rows)

    @property
    def empty(self) -> bool:
        return not any(self._rows)

    def add(
        self, axle: int, t: float, omega: float, brake_force: float, observable: bool, q: float
    ) -> None:
        self._rows[axle].append((t, omega, brake_force, observable, q))
        self._columns.pop(axle, None)

    def hold(self, axle: int, t: float) -> None:
        self.add(axle, t, math.nan, math.nan, False, math.nan)

    def columns(self, axle: int) -> tuple[np.ndarray, ...]:
        """The axle's inputs as columns (t, omega, brake force, observable, q), made once."""
        columns = self._columns.get(axle)
        if columns is None:
            rows = np.array(self._rows[axle], np.float64).reshape(-1, 5)
            t, omega, force, observable, q = (np.ascontiguousarray(c) for c in rows.T)
            columns = self._columns[axle] = (t, omega, force, observable.astype(np.bool_), q)
        return columns


class Follower:
    """Another method's estimators on a bank's pairing: the same inputs at the same
    moments as the bank's own, so a replay of several methods aligns its inputs once. The
    bank records every paired input and every hold as they come (:class:`PairedInputs`,
    shared by its followers); :meth:`estimates` runs the method over them afterwards, one
    compiled loop per axle, with the values and flags the bank's own estimates would
    have."""

    def __init__(self, make_estimator: Callable[[], object], inputs: PairedInputs) -> None:
        self.estimators = [make_estimator() for _ in range(inputs.axles)]
        self.inputs = inputs

    def estimates(self, axle: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The axle's estimates, one per input since the first: the time each is of
        (``refers_to``), mu, whether it is valid and whether it was produced (converged on
        fresh inputs; a hold keeps the last estimate flagged stale, so neither)."""
        t, omega, force, observable, q = self.inputs.columns(axle)
        estimator = self.estimators[axle]
        # copies: a replay's arrays are its own
        mu, converged, seen = estimator.replay(
            t.copy(), omega.copy(), force.copy(), observable.copy(), q.copy()
        )
        fresh = ~np.isnan(q)
        made = np.cumsum(fresh) > 0  # a hold before any estimate holds nothing
        produced = converged & fresh
        valid = produced & seen
        lag = estimator.lag_s
        return t[made] - lag, mu[made], valid[made], produced[made]


#: ``_pair``'s answer when the sample's pressure has not come yet
_WAIT = object()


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
        self.horizon = max(2.0, (pressure_delay_s or 0.0) + 4.0 * max_pressure_age_s + 0.5)
        # each axle's recent pressures (estimator_node.pairing)
        self._times = np.zeros((n, pairing.HISTORY_ROWS))
        self._values = np.zeros((n, pairing.HISTORY_ROWS))
        self._bounds = np.zeros((n, 2))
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
        self._bs = np.zeros(B_SIZE)  # v0, the last application, the mass
        self._bs[B_V0] = math.nan
        self._bs[B_LAST_APPLIED] = -math.inf
        self._bs[B_MASS] = assumptions.mass_kg
        self._law = np.array(assumptions.brake_law, np.float64)
        resistance = assumptions.resistance_law
        self._resistance = np.array(resistance if resistance else (math.nan,) * 3, np.float64)
        self._wheel_speed = np.zeros(n)
        self.latest: list[Estimate | None] = [None] * n
        self._mu_valid = np.full(n, math.nan)  # the valid estimates' mu (NaN: not valid)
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
        self.followers: list[Follower] = []
        #: the inputs its followers are handed (None while it has none)
        self.followed: PairedInputs | None = None

    @property
    def mass_kg(self) -> float:
        """The car's mass the estimates' Q rests on, kg."""
        return float(self._bs[B_MASS])

    @property
    def v0(self) -> float | None:
        """The fastest wheel's speed when a pressure first exceeded the application
        threshold (None: released), m/s."""
        v0 = self._bs[B_V0]
        return None if math.isnan(v0) else float(v0)

    def warm(self) -> None:
        """Load the compiled per-sample kernels (a spare bank of the same assumptions, a
        sample per axle, thrown away), so that the first sample does not wait for them."""
        spare = EstimatorBank(None, self.assumptions, pressure_delay_s=0.0)
        for axle in range(self.assumptions.axles):
            spare.pressure(axle, 0.0, 1.0)
            spare.speed(axle, 0.0, 1.0)
        if spare.available is not None:
            spare.available.estimate(0, 0.0, 0.0, False)
        self.assumptions.brake_force(1.0, 1.0, 1.0)
        self.assumptions.running_resistance(1.0, 1.0)

    def follow(self, make_estimator: Callable[[], object]) -> Follower:
        """Another method on this bank's pairing (see :class:`Follower`)."""
        if self.followed is None:
            self.followed = PairedInputs(self.assumptions.axles)
        elif not self.followed.empty:
            raise ValueError("a follower follows a bank from its first sample: add it before")
        follower = Follower(make_estimator, self.followed)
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
        self._bs[B_MASS] = mass_kg

    def _latest_time(self, axle: int) -> float:
        return history_latest(self._times, self._bounds, axle)

    def pressure(self, axle: int, t: float, pressure_kpa: float) -> Estimate | None:
        """A pressure sample; returns the newest estimate of a speed sample that was waiting
        for it, if any."""
        self.pressures[axle] += 1
        if history_add(
            self._times, self._values, self._bounds, axle, t, pressure_kpa, self.horizon
        ):
            self._grow_history()
        if pressure_kpa > self.assumptions.application_threshold_kpa:
            self._bs[B_LAST_APPLIED] = t
        if self.delay_estimator is not None:
            self.delay_estimator.add_pressure(axle, t, pressure_kpa)
        return self._release(axle, t) if self._waiting[axle] else None

    def hold(self, axle: int, t: float) -> Estimate | None:
        """The axle's input went stale: keep the last estimate, flagged."""
        if self.followed is not None:
            self.followed.hold(axle, t)
        held = _held(self.latest[axle], t)
        if held is not None:
            self.latest[axle] = held
            self._mu_valid[axle] = math.nan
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
            estimate = self._pair(axle, t, omega, sensor_ok)
            if estimate is not _WAIT:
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
        newest = None
        while waiting:
            t, omega, sensor_ok = waiting[0]
            estimate = self._pair(axle, t, omega, sensor_ok)
            if estimate is _WAIT:
                if not now - t > self.max_pressure_age:
                    break
                self.gave_up[axle] += 1
                self._short[axle] = t - self.delay_s - self._latest_time(axle)
                estimate = self.hold(axle, t)
            waiting.popleft()
            if estimate is not None:
                newest = estimate
                if self.on_estimate is not None:
                    self.on_estimate(estimate)
        return newest

    def _pair(self, axle: int, t: float, omega: float, sensor_ok: bool) -> Estimate | object | None:
        """The speed sample with the pressure received ``delay_s`` before it (by
        ``pairing.pair_sample``) through the axle's estimator; :data:`_WAIT` if that
        pressure has not come yet."""
        a = self.assumptions
        verdict, brake_force, observable, q = pair_sample(
            self._times, self._values, self._bounds, self._bs, self._wheel_speed, self._law,
            axle, omega, t - self.delay_s, sensor_ok, a.wheel_radius_m,
            a.application_threshold_kpa, a.min_observable_omega,
        )  # fmt: skip
        if verdict == NOT_YET:
            return _WAIT
        if verdict == TOO_EARLY:
            self.too_early[axle] += 1
            return self.hold(axle, t)
        self.paired[axle] += 1
        if self.followed is not None:
            self.followed.add(axle, t, omega, brake_force, observable, q)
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
        self._mu_valid[axle] = mu if valid else math.nan
        return estimate

    def _reference(self, axle: int, t: float, omega: float) -> None:
        """The speed sample to the available adhesion's train-speed reference
        (``pairing.reference_sample``)."""
        tracker = self.available
        ref = tracker.reference
        if reference_sample(
            ref.p, ref.s, ref.ax, ref.slope, tracker.tr, tracker.pending, tracker.fresh,
            tracker.times, tracker.rows, tracker.history_s, self._bs, self._mu_valid,
            self._resistance, axle, t, omega, self.delay_s,
        ):  # fmt: skip
            tracker.grow_history()

    def _grow_history(self) -> None:
        """Every axle's pressures in buffers twice the size (a kernel said one was full)."""
        n, size = self._times.shape
        times, values = np.zeros((n, 2 * size)), np.zeros((n, 2 * size))
        for i in range(n):
            lo, hi = int(self._bounds[i, 0]), int(self._bounds[i, 1])
            times[i, : hi - lo] = self._times[i, lo:hi]
            values[i, : hi - lo] = self._values[i, lo:hi]
            self._bounds[i] = (0, hi - lo)
        self._times, self._values = times, values
