"""The train-speed reference and the available-adhesion estimate (issue part 4).

Analytic tests on synthetic axle speeds and on pairs sampled from a known Polach curve, then
the closed loop: C1, C4 and C5 (the sliding conditions) and C2 with the bench's nominal
impairment and the default (adaptive) WSP, on seed 1. The method's settings were chosen on
seeds 31-34 only (tests.support.available.TRAINING_SEEDS): seed 1 is held out.
"""

from __future__ import annotations

import math
import random
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from bench.closedloop.available import TRAINING_SEEDS, AvailableScore, evaluate, polach_speed_law
from bench.vehicle import load_vehicle
from estimator_node import available
from estimator_node.available import AvailableAdhesion, AvailableConfig, SpeedLaw
from estimator_node.reference import SpeedReference
from plant.polach import CONDITIONS, creep_force, peak_adhesion

RADIUS = 0.42
DT = 0.010
VEHICLE = load_vehicle("emu_car")
STIFFNESS = VEHICLE.contact.stiffness
Q = VEHICLE.axle_load(VEHICLE.mass_full_kg)
LOW = CONDITIONS["low"]
HIGH = CONDITIONS["high"]


def mu_of(params, creep: float, speed: float) -> float:
    """The adhesion of a known curve (Polach, the vehicle's contact) at a creep and speed."""
    return creep_force(params, creep, creep * speed, Q, STIFFNESS) / Q


# -- the reference ------------------------------------------------------------------------


def test_four_equal_axles_give_their_speed() -> None:
    ref = SpeedReference(RADIUS, 4)
    for k in range(200):
        v = ref.update(k * DT, [50.0] * 4)
    assert v == pytest.approx(50.0 * RADIUS, rel=1e-12)
    assert all(ref.creep(i) == pytest.approx(0.0, abs=1e-12) for i in range(4))


def test_a_sliding_axle_does_not_pull_the_reference_down() -> None:
    """A decelerating train with axle 3 sliding ever deeper: the reference stays with the
    three rolling axles and axle 3's creep is its own."""
    ref = SpeedReference(RADIUS, 4)
    decel = 0.8
    for k in range(300):
        t = k * DT
        v = 60.0 - decel * t
        slide = 0.0 if t < 1.0 else min(0.3, 0.2 * (t - 1.0))  # creep of axle 3
        ref.update(t, [v / RADIUS] * 3 + [v * (1.0 - slide) / RADIUS], decel=decel)
    assert ref.speed == pytest.approx(v, abs=0.02)
    assert ref.creep(3) == pytest.approx(0.3, abs=0.002)
    assert ref.creep(0) == pytest.approx(0.0, abs=0.002)


def test_four_axles_sliding_together_are_extrapolated_at_a_bounded_deceleration() -> None:
    """All four wheels drop 20 % below the train together: the reference keeps falling at
    the given deceleration plus the margin, not with the wheels."""
    ref = SpeedReference(RADIUS, 4, decel_margin=0.1)
    decel = 0.8
    for k in range(100):  # rolling, 1 s
        t = k * DT
        ref.update(t, [(60.0 - decel * t) / RADIUS] * 4, decel=decel)
    v_start = ref.speed
    for k in range(100, 150):  # 0.5 s of four sliding wheels
        t = k * DT
        ref.update(t, [0.8 * (60.0 - decel * t) / RADIUS] * 4, decel=decel)
    assert ref.speed == pytest.approx(v_start - (decel + 0.1) * 0.5, abs=0.02)
    assert not ref.anchored
    assert ref.creep(0) == pytest.approx(0.2, abs=0.01)


def test_the_deceleration_is_learnt_from_the_fastest_axle_when_not_given() -> None:
    """Learning from 0 at the start of braking, the reference runs high meanwhile and then
    comes down at the margin's rate: within 2 cm/s after 8 s."""
    ref = SpeedReference(RADIUS, 4)
    for k in range(800):
        t = k * DT
        ref.update(t, [(60.0 - 0.9 * t) / RADIUS] * 4)
    assert ref.decel == pytest.approx(0.9, abs=0.02)
    assert ref.speed == pytest.approx(60.0 - 0.9 * t, abs=0.02)


def test_noisy_speeds_give_a_reference_within_a_few_centimetres_per_second() -> None:
    """0.05 rad/s of noise on each of four speeds every 10 ms, the train decelerating at
    0.8 m/s^2 with 0.5 % creep on every axle: the reference follows the axles (on a fully
    braked car it cannot know their creep) without riding the noise peaks: one sample's
    noise is 0.021 m/s, the fastest of four about one sigma high; error against the axles'
    speed under 0.035 m/s on average, 97.5 % of it under 0.045 m/s. (A WSP's reference, the
    fastest raw sample falling at most at d + 0.15 m/s^2, measures 0.040 and 0.061.)"""
    rng = random.Random(7)
    ref = SpeedReference(RADIUS, 4)
    errors = []
    for k in range(3000):
        t = k * DT
        v_axle = 0.995 * (60.0 - 0.8 * t)
        omegas = [v_axle / RADIUS + rng.gauss(0.0, 0.05) for _ in range(4)]
        ref.update(t, omegas, decel=0.8)
        if t > 2.0:
            errors.append(ref.speed - v_axle)
    errors.sort()
    mean = sum(errors) / len(errors)
    assert abs(mean) < 0.035
    assert errors[int(0.025 * len(errors))] > -0.045 and errors[int(0.975 * len(errors))] < 0.045


def test_radius_ratios_are_learnt_while_no_brake_acts() -> None:
    """Axle 2's wheel is 2 % smaller than assumed: free rolling teaches it, and it then
    reads no creep; never taught, it reads 2 % creep (a slide's worth on a low rail)."""
    radii = [RADIUS, RADIUS, 0.98 * RADIUS, RADIUS]
    taught, untaught = SpeedReference(RADIUS, 4), SpeedReference(RADIUS, 4)
    for k in range(300):
        t = k * DT
        v = 60.0 if t < 1.0 else 60.0 - 0.8 * (t - 1.0)
        omegas = [v / r for r in radii]
        taught.update(t, omegas, free_rolling=t < 1.0, decel=0.8 if t >= 1.0 else 0.0)
        untaught.update(t, omegas, decel=0.8 if t >= 1.0 else 0.0)
    assert taught.ratios[2] / taught.ratios[0] == pytest.approx(0.98, abs=1e-4)
    assert all(taught.creep(i) == pytest.approx(0.0, abs=1e-3) for i in range(4))
    # the untaught axle 2 is the fastest: it holds the reference up, the others read creep
    assert untaught.creep(0) == pytest.approx(0.02, abs=3e-3)


def test_invalid_speeds_are_left_out() -> None:
    ref = SpeedReference(RADIUS, 4)
    for k in range(50):
        ref.update(k * DT, [50.0, None, 50.0, 50.0])
    assert ref.speed == pytest.approx(50.0 * RADIUS)
    assert ref.creep(1) is None and ref.slip_velocity(1) is None


# -- the available adhesion: a known curve ------------------------------------------------


def slide_cycles(
    est: AvailableAdhesion,
    params,
    speed: float,
    t0: float,
    cycles: int,
    rng: random.Random,
    depth: float = 3.0,
    noise: float = 0.02,
    creep_bias: float = 0.0,
) -> float:
    """Drive ``est`` with pairs of a braking beyond the limit on a known curve: per cycle
    the creep rises from 0.5 to ``depth`` times the peak creep over 0.5 s and back, then
    stays at 0.7 times it for 1 s (the WSP's refill). mu_hat carries ``noise`` relative
    Gaussian noise, the creep the noise of 0.05 rad/s of speed and ``creep_bias`` (the
    reference's). Returns the time after the last sample."""
    s_peak = peak_adhesion(params, speed, Q, STIFFNESS)[1]
    sigma_creep = 0.05 * RADIUS / speed
    t = t0
    for _ in range(cycles):
        profile = [0.5 + (depth - 0.5) * k / 50 for k in range(50)]
        profile += profile[::-1] + [0.7] * 100
        for share in profile:
            creep = share * s_peak
            mu = mu_of(params, creep, speed) * (1.0 + noise * rng.gauss(0.0, 1.0))
            seen = creep - creep_bias + rng.gauss(0.0, sigma_creep)
            est.update(t, speed, seen, mu, True)
            t += DT
    return t


def rising_branch(
    est: AvailableAdhesion, params, speed: float, t0: float, seconds: float, share: float
) -> float:
    """Braking on the rising branch only: the creep held at ``share`` of the peak creep."""
    s_peak = peak_adhesion(params, speed, Q, STIFFNESS)[1]
    t = t0
    for _ in range(round(seconds / DT)):
        est.update(t, speed, share * s_peak, mu_of(params, share * s_peak, speed), True)
        t += DT
    return t


@pytest.mark.parametrize("params", [LOW, HIGH], ids=["low", "high"])
@pytest.mark.parametrize("speed", [60.0, 20.0, 5.0])
def test_slides_on_a_known_curve_converge_to_its_peak(params, speed: float) -> None:
    """Noisy pairs (2 % on mu_hat, 0.05 rad/s on the speeds) of slides past the peak, the
    creep 0.3 % low as under a fully braked car: the estimate is within 3 % of the peak."""
    peak = peak_adhesion(params, speed, Q, STIFFNESS)[0]
    est = AvailableAdhesion()
    slide_cycles(est, params, speed, 0.0, 6, random.Random(3), creep_bias=0.003)
    value, valid = est.value, est.valid
    assert valid
    assert value == pytest.approx(peak, rel=0.03)


def test_invalid_before_any_slide() -> None:
    """Braking at 90 % of the peak creep for 20 s (the rising branch: nothing says where the
    curve turns): never valid, no value."""
    est = AvailableAdhesion()
    rising_branch(est, LOW, 40.0, 0.0, 20.0, 0.9)
    assert not est.valid and est.slides == 0 and math.isnan(est.value)
    slide_cycles(est, LOW, 40.0, 20.0, 1, random.Random(1))
    assert est.valid and est.slides == 1


def test_invalid_mu_hat_is_not_used() -> None:
    est = AvailableAdhesion()
    s_peak = peak_adhesion(LOW, 40.0, Q, STIFFNESS)[1]
    t = 0.0
    for share in [0.5 + 2.5 * k / 50 for k in range(50)]:
        est.update(t, 40.0, share * s_peak, mu_of(LOW, share * s_peak, 40.0), False)
        t += DT
    assert not est.valid and est.slides == 0


def test_a_change_of_curve_is_not_taken_for_a_slide() -> None:
    """Braking on the high rail at 60 % of its adhesion, then the low rail under the wheel:
    the adhesion collapses before the creep grows. The first slide on the low rail must
    report the low rail's peak, not the high rail's adhesion in use."""
    speed = 40.0
    est = AvailableAdhesion()
    s_high = peak_adhesion(HIGH, speed, Q, STIFFNESS)[1]
    t = 0.0
    for _ in range(100):
        est.update(t, speed, 0.3 * s_high, mu_of(HIGH, 0.3 * s_high, speed), True)
        t += DT
    used = mu_of(HIGH, 0.3 * s_high, speed)
    low_peak, s_low = peak_adhesion(LOW, speed, Q, STIFFNESS)
    assert used > 1.3 * low_peak  # the fall is well beyond a slide's
    # the adhesion falls to the low rail's at the same creep within 30 ms, then the wheel
    # slides down the low rail's curve
    for k in range(1, 4):
        est.update(
            t, speed, 0.3 * s_high, used + (mu_of(LOW, 0.3 * s_high, speed) - used) * k / 3, True
        )
        t += DT
    for k in range(60):
        creep = 0.3 * s_high + (3.0 * s_low - 0.3 * s_high) * k / 60
        est.update(t, speed, creep, mu_of(LOW, creep, speed), True)
        t += DT
    assert est.valid
    assert est.value == pytest.approx(low_peak, rel=0.05)


def test_a_lower_rail_is_followed_at_its_first_slide() -> None:
    """A valid estimate on the high rail, then the low rail: one slide there replaces it
    (the change is beyond ``jump``), it is not averaged with the old one."""
    speed = 30.0
    est = AvailableAdhesion()
    rng = random.Random(5)
    t = slide_cycles(est, HIGH, speed, 0.0, 3, rng, noise=0.0)
    assert est.value == pytest.approx(peak_adhesion(HIGH, speed, Q, STIFFNESS)[0], rel=0.03)
    slide_cycles(est, LOW, speed, t, 1, rng, noise=0.0)
    assert est.value == pytest.approx(peak_adhesion(LOW, speed, Q, STIFFNESS)[0], rel=0.03)


def test_a_vented_wheel_shows_no_slide() -> None:
    """After slides, the WSP vents the brake: mu ~ 0.01 with 3 % noise while the creep
    swings by 0.25 % either way (the reference moves as the wheels spin up). Falls of 5 %
    with more creep happen by noise alone there; they are no slide, and the estimate
    stays."""
    speed = 50.0
    est = AvailableAdhesion()
    rng = random.Random(8)
    t = slide_cycles(est, LOW, speed, 0.0, 2, rng, noise=0.0)
    before, slides = est.value, est.slides
    for k in range(500):
        creep = 0.0025 * math.sin(2.0 * math.pi * k / 60)
        est.update(t, speed, creep, 0.01 * (1.0 + 0.03 * rng.gauss(0.0, 1.0)), True)
        t += DT
    assert est.slides == slides
    assert est.value == pytest.approx(before, rel=1e-9)


def test_the_adhesion_in_use_is_a_lower_bound() -> None:
    """After a slide on the low rail, the wheel uses more (the rail got better, no slide):
    the estimate rises with it."""
    speed = 30.0
    est = AvailableAdhesion()
    t = slide_cycles(est, LOW, speed, 0.0, 2, random.Random(2), noise=0.0)
    rising_branch(est, HIGH, speed, t, 1.0, 0.8)
    used = mu_of(HIGH, 0.8 * peak_adhesion(HIGH, speed, Q, STIFFNESS)[1], speed)
    assert est.value == pytest.approx(used, rel=1e-6)
    assert est.valid


def test_the_estimate_expires_without_slides() -> None:
    config = AvailableConfig(max_age_s=5.0)
    est = AvailableAdhesion(config)
    t = slide_cycles(est, LOW, 30.0, 0.0, 1, random.Random(4))
    last = est.last_slide
    assert est.valid
    t = rising_branch(est, LOW, 30.0, t, last + 4.9 - t, 0.5)
    assert est.valid
    rising_branch(est, LOW, 30.0, t, 0.3, 0.5)
    assert not est.valid
    assert math.isfinite(est.value)  # still there, no longer trusted


def test_between_slides_the_estimate_follows_the_speed_law() -> None:
    """Slides at 60 m/s, then none while the train slows to 20 m/s: with the rail's own
    speed law the estimate at 20 m/s is the peak there (the law's interpolation aside);
    with no law it would still be the 60 m/s peak, 20 % low."""
    law = polach_speed_law(STIFFNESS, Q, 2, [LOW])
    est = AvailableAdhesion(AvailableConfig(max_age_s=100.0), law)
    flat = AvailableAdhesion(AvailableConfig(max_age_s=100.0), SpeedLaw.flat())
    rng = random.Random(6)
    t = slide_cycles(est, LOW, 60.0, 0.0, 3, rng, noise=0.0)
    slide_cycles(flat, LOW, 60.0, 0.0, 3, rng, noise=0.0)
    for e in (est, flat):
        s_peak = peak_adhesion(LOW, 20.0, Q, STIFFNESS)[1]
        e.update(t, 20.0, 0.3 * s_peak, mu_of(LOW, 0.3 * s_peak, 20.0), True)
    peak_20 = peak_adhesion(LOW, 20.0, Q, STIFFNESS)[0]
    assert est.value == pytest.approx(peak_20, rel=0.02)
    assert flat.value < 0.9 * peak_20


def test_the_nominal_speed_law_lies_between_the_published_sets() -> None:
    law = polach_speed_law(STIFFNESS, Q)
    single = {name: polach_speed_law(STIFFNESS, Q, 2, [p]) for name, p in CONDITIONS.items()}
    for v in (1.0, 10.0, 30.0, 70.0):
        values = [s(v) for s in single.values()]
        assert min(values) <= law(v) <= max(values)
    assert law(0.0) == 1.0 and law(70.0) < law(30.0) < law(10.0) < 1.0
    assert SpeedLaw.flat()(55.0) == 1.0


# -- the closed loop, held-out seed --------------------------------------------------------

SEED = 1
assert SEED not in TRAINING_SEEDS


def _evaluate(name: str) -> AvailableScore:
    return evaluate(name, SEED)


@pytest.fixture(scope="module")
def closed_loop() -> dict[str, AvailableScore]:
    names = ("C1", "C4", "C5", "C2")
    with ProcessPoolExecutor(2) as pool:
        return dict(zip(names, pool.map(_evaluate, names), strict=True))


@pytest.mark.acceptance
@pytest.mark.parametrize("name", ["C1", "C4", "C5"])
def test_sliding_conditions_p95_within_10_percent(closed_loop, name: str) -> None:
    """The issue's goal, once the first slide has been seen, on a seed not tuned on."""
    score = closed_loop[name]
    assert score.samples > 10_000  # four axles over most of a ~80 s window
    assert score.p95 <= 10.0


@pytest.mark.acceptance
@pytest.mark.parametrize("name", ["C1", "C4", "C5"])
def test_sliding_conditions_are_covered_from_the_first_slide(closed_loop, name: str) -> None:
    score = closed_loop[name]
    assert score.first_valid_s is not None and score.first_valid_s < 5.0
    assert score.coverage_after_first > 0.95


@pytest.mark.acceptance
def test_no_slide_no_estimate(closed_loop) -> None:
    """C2 (high adhesion): the wheels never pass the peak, so nothing says where it is."""
    score = closed_loop["C2"]
    assert score.coverage == 0.0 and sum(score.slides) == 0


def test_a_window_that_outgrows_its_first_buffer_loses_nothing(monkeypatch) -> None:
    """Samples every 0.5 ms with the adhesion falling all the while: the window (a second of
    ever lower samples) holds 2000 rows, beyond its first buffer, which doubles as it fills.
    Every estimate is the one of a buffer big enough from the start."""

    def run() -> tuple[list[tuple[float, bool]], AvailableAdhesion]:
        est, rng, out = AvailableAdhesion(), random.Random(3), []
        for k in range(6000):
            mu = 0.2 - 2e-5 * k + rng.gauss(0.0, 1e-5)
            out.append(est.update(5e-4 * k, 20.0, 0.001 + 1e-5 * k, mu, True))
        return out, est

    grown, est = run()
    assert est._win.shape[0] > available.WINDOW_ROWS  # it did grow
    monkeypatch.setattr(available, "WINDOW_ROWS", 8192)
    sized, big = run()
    assert big._win.shape[0] == 8192
    assert est.slides > 0
    np.testing.assert_equal(grown, sized)
