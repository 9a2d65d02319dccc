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

from collections.abc import Callable
from dataclasses import dataclass

from estimator_node.alignment import DelayEstimator, PressureHistory

GRAVITY = 9.81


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
    #: slower than this (rad/s) a wheel is taken as held: half a tooth per sensor window
    min_observable_omega: float = 0.0


@dataclass(frozen=True)
class Estimate:
    axle: int  # 0-based
    time: float  # of the speed sample that produced it
    mu: float
    force: float
    converged: bool
    stale: bool
    observable: bool = True
    lag_s: float = 0.0  # the estimate is of the wheel at ``time - lag_s``

    @property
    def refers_to(self) -> float:
        return self.time - self.lag_s

    @property
    def valid(self) -> bool:
        return self.converged and not self.stale and self.observable


class EstimatorBank:
    """One estimator per axle plus the alignment of their inputs."""

    def __init__(
        self,
        make_estimator: Callable[[], object],
        assumptions: Assumptions,
        pressure_delay_s: float | None = 0.2,
        max_pressure_age_s: float = 0.1,
    ) -> None:
        """``pressure_delay_s`` None: estimate the delay from the data."""
        self.assumptions = assumptions
        n = assumptions.axles
        self.estimators = [make_estimator() for _ in range(n)]
        self.history = [PressureHistory() for _ in range(n)]
        self.fixed_delay = pressure_delay_s
        self.delay_estimator = DelayEstimator() if pressure_delay_s is None else None
        self._auto_delay = assumptions.sensor_window_s  # until the data says otherwise
        self.max_pressure_age = max_pressure_age_s
        self.mass_kg = assumptions.mass_kg
        self.v0: float | None = None
        self._wheel_speed = [0.0] * n
        self.latest: list[Estimate | None] = [None] * n
        self._samples = 0

    @property
    def delay_s(self) -> float:
        return self.fixed_delay if self.fixed_delay is not None else self._auto_delay

    def set_mass(self, mass_kg: float) -> None:
        self.mass_kg = mass_kg

    def pressure(self, axle: int, t: float, pressure_kpa: float) -> None:
        self.history[axle].add(t, pressure_kpa)

    def hold(self, axle: int, t: float) -> Estimate | None:
        """The axle's input went stale: keep the last estimate, flagged."""
        last = self.latest[axle]
        if last is None:
            return None
        held = Estimate(
            axle, t, last.mu, last.force, last.converged, True, last.observable, last.lag_s
        )
        self.latest[axle] = held
        return held

    def speed(self, axle: int, t: float, omega: float, sensor_ok: bool = True) -> Estimate | None:
        """A speed sample (``sensor_ok`` False: its sensor saw no pulse in the window);
        returns the axle's new (or held) estimate."""
        a = self.assumptions
        history = self.history[axle]
        delay = self.delay_s
        if self.delay_estimator is not None and axle == 0:
            now_p = history.at(history.latest_time)
            if now_p is not None:
                self.delay_estimator.add(omega, now_p)
                self._samples += 1
                if self._samples % 200 == 0:
                    found = self.delay_estimator.estimate()
                    if found is not None:
                        self._auto_delay = found
        pressure = history.at(t - delay)
        if pressure is None or t - delay - history.latest_time > self.max_pressure_age:
            return self.hold(axle, t)
        v_wheel = omega * a.wheel_radius_m
        self._wheel_speed[axle] = v_wheel
        if self.v0 is None and pressure > a.application_threshold_kpa:
            self.v0 = max(self._wheel_speed)
        elif self.v0 is not None and all(
            (h.at(t - delay) or 0.0) < 0.5 * a.application_threshold_kpa for h in self.history
        ):
            self.v0 = None  # released: the next application sets a new v0
        v0 = self.v0 if self.v0 is not None else v_wheel
        brake_force = a.brake_force(pressure, v_wheel, v0)
        estimator = self.estimators[axle]
        observable = sensor_ok and omega >= a.min_observable_omega
        force = estimator.update(t, omega, brake_force, observable)
        q = self.mass_kg * GRAVITY / a.axles
        estimate = Estimate(
            axle,
            t,
            force / q,
            force,
            estimator.converged(t),
            False,
            estimator.observable,
            estimator.lag_s,
        )
        self.latest[axle] = estimate
        return estimate
