"""The integrator against physics: analytic cases, energy, stiffness, slide or no slide."""

from __future__ import annotations

import itertools
import math

import pytest

from bench.vehicle import load_vehicle
from plant.adhesion import AdhesionProfile
from plant.dynamics import MIN_REFERENCE_SPEED, Train
from plant.polach import CONDITIONS, creep_force, creep_force_and_slope

VEHICLE = load_vehicle()
MASS = VEHICLE.mass("full")
RESISTANCE = VEHICLE.resistance.law(MASS)
Q = VEHICLE.axle_load(MASS)
R = VEHICLE.wheel_radius_m
K = VEHICLE.contact.stiffness
V0 = 250 / 3.6


def make_train(
    condition: str = "high",
    *,
    brake_law=VEHICLE.brake.law,
    resistance_law=RESISTANCE,
    inertia: float = VEHICLE.wheelset_inertia_kgm2,
    v0: float = V0,
    cruise: bool = False,
) -> Train:
    return Train(
        mass=MASS,
        wheel_radii=[R] * 4,
        inertia=inertia,
        normal_force=Q,
        contact_stiffness=K,
        contacts=2,
        brake_law=brake_law,
        resistance_law=resistance_law,
        adhesion=AdhesionProfile(CONDITIONS[condition]),
        initial_speed=v0,
        application_threshold=VEHICLE.brake.application_threshold_kpa,
        cruise_until_braking=cruise,
    )


def run_to_stop(train: Train, pressure: float, limit_s: float = 400.0, record=None) -> None:
    while not train.stopped and train.t < limit_s:
        train.step([pressure] * 4)
        if record is not None:
            record(train)


def test_no_brake_no_resistance_keeps_speed() -> None:
    train = make_train(resistance_law=NO_RESISTANCE)
    for _ in range(60_000):  # 60 s at 1 ms
        train.step([0.0] * 4)
    assert train.v == pytest.approx(V0, rel=1e-6)
    for omega in train.omega:
        assert omega == pytest.approx(V0 / R, rel=1e-6)
    assert train.x == pytest.approx(V0 * 60.0, rel=1e-6)


def test_cruise_holds_speed_until_the_first_application() -> None:
    train = make_train(cruise=True)
    for _ in range(5_000):
        train.step([0.0] * 4)
    assert train.v == pytest.approx(V0, rel=1e-9)  # resistance balanced by traction
    train.step([VEHICLE.brake.application_threshold_kpa + 1.0] * 4)
    assert train.applied and train.v0 == pytest.approx(V0, rel=1e-9)


CONSTANT_BRAKE_N_PER_KPA = 50.0
#: K per kPa and a pad friction of exactly 1 at any speed: phi = (v + 1) / (v + 1)
CONSTANT_BRAKE = (CONSTANT_BRAKE_N_PER_KPA, 1.0, 1.0, 1.0, 0.0, 0.0)
NO_RESISTANCE = (0.0, 0.0, 0.0, 0.0)


def constant_brake(pressure: float, _v: float, _v0: float) -> float:
    return CONSTANT_BRAKE_N_PER_KPA * pressure if pressure > 0 else 0.0


@pytest.mark.parametrize("inertia", [1e-3, VEHICLE.wheelset_inertia_kgm2])
def test_constant_brake_force_deceleration_and_stopping_distance(inertia: float) -> None:
    pressure = 200.0  # 10 kN per axle: mu = 0.064 needed, high adhesion gives ~0.2
    total = 4 * constant_brake(pressure, 0, 0)
    # the braked wheels must be decelerated too: their inertia adds I / R^2 per axle
    expected = total / (MASS + 4 * inertia / R**2)
    train = make_train(brake_law=CONSTANT_BRAKE, resistance_law=NO_RESISTANCE, inertia=inertia)
    speeds = []
    run_to_stop(train, pressure, record=lambda t: speeds.append(t.v))
    # mid-stop deceleration from the speed history (1 s apart)
    i = len(speeds) // 2
    measured = (speeds[i - 500] - speeds[i + 500]) / 1.0
    assert measured == pytest.approx(expected, rel=0.01)
    assert train.x == pytest.approx(V0**2 / (2 * expected), rel=0.01)
    if inertia < 1:
        assert measured == pytest.approx(total / MASS, rel=0.01)  # the sum F_b / M case
    assert not any(train.locked) or train.v == 0.0


def test_energy_balance_over_an_emergency_stop_with_sliding() -> None:
    """Kinetic energy lost = brake work + creep losses + resistance work, each integrated
    here from the model's own laws along the trajectory (not from the integrator's books)."""
    train = make_train("low")
    brake = VEHICLE.brake
    pressure = 380.0
    ke0 = train.kinetic_energy()
    totals = {"brake": 0.0, "creep": 0.0, "resistance": 0.0}
    previous: dict[str, float] = {}
    slid = []

    def power(tr: Train) -> dict[str, float]:
        params = CONDITIONS["low"]
        p_brake = p_creep = 0.0
        for i in range(4):
            w = tr.v - tr.omega[i] * R
            s = w / max(tr.v, MIN_REFERENCE_SPEED)
            p_creep += creep_force(params, s, w, Q, K, 2) * w
            if tr.omega[i] > 0:
                p_brake += brake.brake_force(pressure, tr.omega[i] * R, tr.v0) * R * tr.omega[i]
        return {
            "brake": p_brake,
            "creep": p_creep,
            "resistance": VEHICLE.resistance.force(MASS, tr.v) * tr.v,
        }

    def record(tr: Train) -> None:
        now = power(tr)
        for key, value in now.items():
            totals[key] += 0.5 * (previous.get(key, value) + value) * tr.dt
        previous.update(now)
        slid.append(tr.creep(0) > 0.5)

    train.step([pressure] * 4)  # the first step applies the brakes (v0 set)
    previous.update(power(train))
    run_to_stop(train, pressure, record=record)
    assert train.stopped
    assert sum(slid) > 0.5 * len(slid)  # a stop with sliding
    lost = ke0 - train.kinetic_energy()
    assert sum(totals.values()) == pytest.approx(lost, rel=0.005)
    # and the integrator's own books close to rounding
    books = train.work_brake + train.loss_creep + train.work_resistance
    assert books == pytest.approx(lost, rel=1e-9)


def test_high_adhesion_emergency_stop_is_stable_to_standstill() -> None:
    train = make_train("high")
    creeps, omegas = [], []

    def record(tr: Train) -> None:
        if 0.2 < tr.v < 3.0:
            creeps.append(tr.creep(0))
        omegas.append(min(tr.omega))

    run_to_stop(train, 380.0, record=record)
    assert train.stopped
    assert min(omegas) >= 0.0
    assert creeps and max(creeps) < 0.01 and min(creeps) > 0.0
    assert _extrema(creeps) <= 2  # smooth: no oscillation near standstill


def _extrema(values: list[float]) -> int:
    diffs = [b - a for a, b in itertools.pairwise(values) if b != a]
    return sum(1 for a, b in itertools.pairwise(diffs) if (a > 0) != (b > 0))


def test_explicit_euler_would_oscillate_at_low_speed() -> None:
    """The same forces integrated explicitly at 1 ms: the stiffness check above would fail."""
    params = CONDITIONS["high"]
    inertia = VEHICLE.wheelset_inertia_kgm2
    v, omega = 3.0, 3.0 / R
    fb = VEHICLE.brake.brake_force(380.0, v, V0)
    creeps = []
    for _ in range(2000):
        w = v - omega * R
        f, _ = creep_force_and_slope(params, w / max(v, 0.1), w, Q, K, 2, max(v, 0.1))
        omega = max(0.0, omega + 0.001 * R * (f - fb) / inertia)
        v = max(0.0, v - 0.001 * 4 * f / MASS)
        if v <= 0.2:
            break
        creeps.append((v - omega * R) / v)
    assert _extrema(creeps) > 10 or min(creeps) < 0.0


def test_low_adhesion_emergency_without_wsp_locks_the_wheels() -> None:
    train = make_train("low")
    locked_at = None
    while train.t < 10.0:
        train.step([380.0] * 4)
        if locked_at is None and all(w == 0.0 for w in train.omega):
            locked_at = train.t
    assert locked_at is not None and locked_at < 6.0
    assert train.v > 60.0  # the car still runs at speed on locked wheels
    assert train.creep(0) == pytest.approx(1.0)


def test_high_adhesion_emergency_does_not_lock() -> None:
    train = make_train("high")
    worst = 0.0
    while not train.stopped:
        train.step([380.0] * 4)
        if train.v > 1.0:
            worst = max(worst, max(train.creep(i) for i in range(4)))
            assert all(w > 0 for w in train.omega)
    assert worst < 0.01


def test_brake_holds_at_standstill_and_wheels_never_reverse() -> None:
    train = make_train("high", v0=2.0)
    run_to_stop(train, 380.0)
    assert train.stopped
    for _ in range(2000):
        train.step([380.0] * 4)
    assert train.stopped and train.v == 0.0
    for _ in range(2000):
        train.step([0.0] * 4)  # released on level track: nothing moves
    assert train.stopped


def test_mu_is_the_applied_force_over_q() -> None:
    train = make_train("high")
    for _ in range(3000):
        train.step([300.0] * 4)
    for i in range(4):
        assert train.adhesion_coefficient(i) == pytest.approx(train.creep_force[i] / Q)
    # wheel momentum balance with the applied forces: I dw/dt = R (F - F_b)
    omega_before = list(train.omega)
    train.step([300.0] * 4)
    for i in range(4):
        lhs = VEHICLE.wheelset_inertia_kgm2 * (train.omega[i] - omega_before[i]) / train.dt
        rhs = R * (train.creep_force[i] - train.brake_applied[i])
        assert lhs == pytest.approx(rhs, rel=1e-9, abs=1e-6)
    # rolling wheels and a moving car: the reported forces are the model's own laws
    v_before = train.v
    omega_before = list(train.omega)
    train.step([300.0] * 4)
    for i in range(4):
        model = VEHICLE.brake.brake_force(300.0, omega_before[i] * R, train.v0)
        assert train.brake_applied[i] == pytest.approx(model, rel=1e-9)
    assert train.resistance_applied == pytest.approx(
        VEHICLE.resistance.force(MASS, v_before), rel=1e-6
    )


def test_adhesion_zone_changes_condition_after_braking() -> None:
    from bench.scenario import ZoneBounds
    from plant.adhesion import AdhesionZone

    zone = AdhesionZone(CONDITIONS["low"], ZoneBounds(after_s=2.0))
    profile = AdhesionProfile(CONDITIONS["high"], (zone,))
    train = make_train("high")
    train.adhesion = profile
    mus = []
    while train.t < 4.0:
        train.step([380.0] * 4)
        mus.append(train.adhesion_coefficient(0))
    assert profile.at(-math.inf, -math.inf) == CONDITIONS["high"]
    before, after = mus[1500], mus[3500]
    assert before > 0.09 and after < 0.08  # full brake force carried, then the slide
