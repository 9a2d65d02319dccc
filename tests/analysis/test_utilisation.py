"""The adhesion-utilisation metric against physics: the plant's own integrator, braked at a
constant pressure on a rail of constant friction (Polach with B = 0: mu does not fall with
the slip velocity, so the force-creep curve rises to its peak at full slide)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from bench.analysis.metrics import braking_window
from bench.analysis.utilisation import (
    deepest_slips,
    ideal_stopping_distance,
    longest_locks,
    utilisation,
)
from bench.scenario import Condition, load_scenario
from bench.vehicle import load_vehicle
from plant.node import build_train

CONSTANT = (0.6, 0.5, 0.12, 0.4, 0.0)  # kA, kS, mu0, A, B = 0: mu = mu0 at any slip
SAMPLE = 10  # plant steps per 10 ms sample


def brake(pressure_kpa: float, initial_kmh: float = 100.0) -> dict[str, np.ndarray]:
    """10 ms means of what the plant's ground truth carries, from a constant pressure."""
    scenario = load_scenario("C1")
    scenario = replace(
        scenario,
        adhesion=Condition("custom", CONSTANT),
        train=replace(scenario.train, initial_speed_kmh=initial_kmh),
    )
    vehicle = load_vehicle(scenario.vehicle)
    train = build_train(scenario, vehicle)
    n = train.n
    out: dict[str, list] = {k: [] for k in ("t", "v", "mu", "creep", "omega", "avail")}
    sums = np.zeros((3, n))
    k = 0
    while not train.stopped and k < 400_000:
        train.step([pressure_kpa] * n)
        k += 1
        sums += [
            [f / train.normal_force for f in train.creep_force],
            [train.creep(i) for i in range(n)],
            train.omega,
        ]
        if k % SAMPLE == 0:
            out["t"].append(train.t)
            out["v"].append(train.v)
            for key, row in zip(("mu", "creep", "omega"), sums / SAMPLE, strict=True):
                out[key].append(row)
            out["avail"].append([train.available_adhesion()] * n)
            sums[:] = 0.0
    result = {k: np.asarray(v) for k, v in out.items()}
    result["t_applied"] = np.asarray(train.t_applied)
    result["mass"] = np.asarray(train.mass)
    return result


def _columns(a: np.ndarray) -> list[np.ndarray]:
    return [a[:, i] for i in range(a.shape[1])]


def test_available_adhesion_of_a_constant_rail_is_its_friction() -> None:
    run = brake(50.0, initial_kmh=20.0)
    # the curve's peak is at full slide, where F = (2/pi) Q mu [kA e/(1+(kA e)^2) + atan(kS e)]
    assert run["avail"].max() == pytest.approx(CONSTANT[2], rel=0.01)
    assert run["avail"].min() == pytest.approx(CONSTANT[2], rel=0.01)


def test_held_above_the_limit_the_utilisation_is_one() -> None:
    """Pressure beyond what the rail can take: every wheel slides at the peak of the curve
    (with B = 0 sliding loses nothing), so all the available adhesion is used."""
    run = brake(450.0)
    window = braking_window(run["t"], run["v"], float(run["t_applied"]))
    u = utilisation(run["t"], _columns(run["mu"]), _columns(run["avail"]), window)
    assert u.car == pytest.approx(1.0, abs=0.01)
    assert u.axles == pytest.approx([1.0] * 4, abs=0.01)
    locks = longest_locks(run["t"], _columns(run["omega"]), run["v"])
    assert min(locks) > 0.9 * (window[1] - window[0])  # locked all the way down


def test_below_the_limit_the_utilisation_is_what_the_car_body_felt() -> None:
    """At a pressure the rail can take, the adhesion used is the car's deceleration less the
    running resistance: the metric (from the wheelsets' forces) against the kinematics of
    the car body (from its speed), two independent measures of the same thing."""
    run = brake(150.0)
    t, v = run["t"], run["v"]
    window = braking_window(t, v, float(run["t_applied"]))
    u = utilisation(t, _columns(run["mu"]), _columns(run["avail"]), window)
    assert 0.3 < u.car < 0.9  # really below the limit, really braking
    inside = (t >= window[0]) & (t <= window[1])
    vehicle = load_vehicle("emu_car")
    mass = float(run["mass"])
    i0, i1 = np.nonzero(inside)[0][[0, -1]]
    resistance = sum(vehicle.resistance.force(mass, x) for x in v[i0 + 1 : i1 + 1]) * 0.01
    braking_force_time = mass * (v[i0] - v[i1]) - resistance  # integral of sum F_mu dt
    available = 9.81 * mass * float(np.mean(run["avail"][i0 + 1 : i1 + 1])) * (t[i1] - t[i0])
    assert u.car == pytest.approx(braking_force_time / available, rel=0.001)  # 1e-5 measured
    assert max(longest_locks(t, _columns(run["omega"]), v)) == 0.0
    slips = deepest_slips(t, _columns(run["creep"]), v, window)
    assert 0.0 < max(slips) < 0.5  # rolling: a small slip velocity


def test_ideal_stop_on_a_constant_rail_is_v_squared_over_2a() -> None:
    speed = np.linspace(0.0, 40.0, 50)
    mu = np.full_like(speed, 0.1)
    distance = ideal_stopping_distance(speed, mu, 30.0)
    assert distance == pytest.approx(30.0**2 / (2 * 0.981), rel=0.002)


def test_a_lock_lasts_its_samples_at_the_logs_own_period() -> None:
    """A log sampled every 20 ms with a wheel at rest for 15 samples while the train runs:
    a lock of 0.3 s, whatever the bench's own sample period."""
    t = np.arange(100) * 0.020
    v = np.full(100, 10.0)
    omega = np.full(100, 20.0)
    omega[40:55] = 0.0
    assert longest_locks(t, [omega, np.full(100, 20.0)], v) == pytest.approx([0.3, 0.0])


def test_an_ideal_stop_with_nothing_to_slow_the_car_is_infinite() -> None:
    """No adhesion and no running resistance: no stop (and no endless loop)."""
    speed = np.linspace(0.0, 40.0, 50)
    assert ideal_stopping_distance(speed, np.zeros_like(speed), 30.0) == float("inf")
