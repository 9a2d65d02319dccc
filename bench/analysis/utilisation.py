"""How well the brakes used the rail: the measures of a wheel-slide protection test.

All from the plant's ground truth, 10 ms samples on one clock:

* **adhesion utilisation** (the usual WSP-test measure, as in the UIC 541-05 "soap test"
  and EN 15595's "optimising the available adhesion"): over the braking window (from 2 s
  after the brake application until the train is below 5 km/h, the accuracy window of
  design.md section 5), the adhesion the wheelsets transmitted over the adhesion that was
  available to them, both integrated over time. Per axle i

      eta_i = integral(mu_used_i dt) / integral(mu_avail_i dt)

  with mu_used = F_mu / Q (``GroundTruthAxle.Mu``) and mu_avail the peak of the
  force-creep curve at that moment's speed and condition (``GroundTruthAvailable``).
  For the car, the same ratio of the sums over the axles: with equal axle loads it is the
  deceleration the adhesion forces gave the car (running resistance excluded) over
  g times the mean available adhesion;
* the **ideal stopping distance**: every axle at its available adhesion all the way down,
  plus the running resistance, from the speed at the brake command (mu_avail taken from the
  run at each speed), and the run's distance against it;
* **locks**: the longest time a wheel stood still (true angular speed 0) while the train
  ran faster than 0.5 m/s;
* the **deepest slip**: the largest slip velocity (creep times train speed) in the window.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from bench.jit import kernel
from bench.laws import davis_force
from bench.vehicle import GRAVITY

#: a wheel counts as locked when it stands while the train runs faster than this
LOCK_TRAIN_SPEED = 0.5


@dataclass(frozen=True)
class Utilisation:
    car: float
    axles: list[float]

    def as_dict(self) -> dict:
        return asdict(self)


def utilisation(
    t: np.ndarray,
    mu_used: Sequence[np.ndarray],
    mu_available: Sequence[np.ndarray],
    window: tuple[float, float],
) -> Utilisation:
    """Adhesion utilisation per axle and for the car over ``window`` (samples on ``t``)."""
    inside = (t >= window[0]) & (t <= window[1])
    used = [float(np.sum(np.asarray(u)[inside])) for u in mu_used]
    available = [float(np.sum(np.asarray(a)[inside])) for a in mu_available]
    axles = [u / a if a > 0 else float("nan") for u, a in zip(used, available, strict=True)]
    total = sum(available)
    return Utilisation(sum(used) / total if total > 0 else float("nan"), axles)


def ideal_stopping_distance(
    speed: np.ndarray,
    mu_available: np.ndarray,
    v_start: float,
    resistance: tuple[float, float, float] = (0.0, 0.0, 0.0),
    mass_kg: float = 1.0,
    dt: float = 0.001,
) -> float:
    """Distance to stop from ``v_start`` with the available adhesion at every speed
    (``mu_available`` against ``speed``, as the run saw them) plus the running resistance of
    a car of ``mass_kg`` (``resistance``: Davis a, b, c, N per kN of weight, v in km/h);
    infinite if nothing would slow the car down."""
    order = np.argsort(speed)
    v_grid = np.ascontiguousarray(speed[order], np.float64)
    mu_grid = np.ascontiguousarray(mu_available[order], np.float64)
    a, b, c = resistance
    return float(_stop(v_grid, mu_grid, v_start, mass_kg * GRAVITY * 1e-3, a, b, c, mass_kg, dt))


@kernel
def _stop(
    v_grid: np.ndarray,
    mu_grid: np.ndarray,
    v_start: float,
    weight_kn: float,
    a: float,
    b: float,
    c: float,
    mass_kg: float,
    dt: float,
) -> float:
    """The explicit Euler integration of :func:`ideal_stopping_distance`."""
    v, x = v_start, 0.0
    while v > 0.0:
        running = davis_force(weight_kn, a, b, c, v) / mass_kg
        decel = GRAVITY * np.interp(v, v_grid, mu_grid) + running
        if not decel > 0.0:
            return math.inf
        x += v * dt
        v -= decel * dt
    return x


def longest_locks(
    t: np.ndarray, omega: Sequence[np.ndarray], train_speed: np.ndarray
) -> list[float]:
    """Per axle, the longest run of samples (s) with the wheel at rest and the train moving;
    a sample stands for one period of ``t`` (its median step)."""
    out = []
    period = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    moving = train_speed > LOCK_TRAIN_SPEED
    for w in omega:
        locked = (np.asarray(w) <= 0.0) & moving
        longest = run = 0
        for flag in locked:
            run = run + 1 if flag else 0
            longest = max(longest, run)
        out.append(longest * period)
    return out


def deepest_slips(
    t: np.ndarray,
    creep: Sequence[np.ndarray],
    train_speed: np.ndarray,
    window: tuple[float, float],
) -> list[float]:
    """Per axle, the largest slip velocity (m/s) in ``window``."""
    inside = (t >= window[0]) & (t <= window[1])
    return [float(np.max(np.asarray(c)[inside] * train_speed[inside], initial=0.0)) for c in creep]
