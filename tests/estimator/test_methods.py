"""Both estimators against exact wheelset dynamics (no bus, no noise unless said)."""

from __future__ import annotations

import math
import random

import pytest

from estimator_node.kalman import KalmanConfig, KalmanEstimator
from estimator_node.paper import PaperConfig, ParameterEstimator

R, I = 0.42, 140.0


def wheel(force_of_t, brake_of_t, seconds: float, dt: float = 1e-4, omega0: float = 150.0):
    """Integrate I dw/dt = R (F_mu - F_b) finely; sample every 10 ms: (t, omega, F_b, F_mu)."""
    t, omega, out = 0.0, omega0, []
    next_sample = 0.0
    while t <= seconds + 1e-12:
        if t >= next_sample - 1e-12:
            out.append((t, omega, brake_of_t(t), force_of_t(t)))
            next_sample += 0.010
        omega += dt * R * (force_of_t(t) - brake_of_t(t)) / I
        t += dt
    return out


def make(method: str):
    if method == "paper":
        return ParameterEstimator(PaperConfig(), R, I)
    return KalmanEstimator(KalmanConfig(measurement_sigma=0.01), R, I)


@pytest.mark.parametrize("method", ["paper", "kalman"])
def test_constant_force_is_recovered(method: str) -> None:
    samples = wheel(lambda t: 9000.0, lambda t: 12000.0, 3.0)
    est = make(method)
    for t, omega, fb, _ in samples:
        est.update(t, omega, fb)
    assert est.force == pytest.approx(9000.0, rel=0.002)
    assert est.converged(3.0)


@pytest.mark.parametrize("method", ["paper", "kalman"])
def test_tracks_a_ramp_with_bounded_lag(method: str) -> None:
    force = lambda t: 5000.0 + 2000.0 * t  # noqa: E731
    samples = wheel(force, lambda t: 12000.0, 4.0)
    est = make(method)
    errors = []
    for t, omega, fb, true in samples:
        est.update(t, omega, fb)
        if t > 1.0:
            errors.append(true - est.force)
    # a ramp of 2 kN/s through a lag of well under 0.1 s
    assert max(abs(e) for e in errors) < 2000.0 * 0.1


def test_paper_regressor_and_gain_are_normalised() -> None:
    est = ParameterEstimator(PaperConfig(), R, I)
    assert est.w_inf == pytest.approx(R / (I * 50.0))  # W of order 1e-4 in SI units
    assert 1e-5 < est.w_inf < 1e-3
    for t, omega, fb, _ in wheel(lambda t: 9000.0, lambda t: 12000.0, 2.0):
        est.update(t, omega, fb)
        assert 0.0 < est.gain <= est.config.gain_bound  # bounded-gain forgetting


@pytest.mark.parametrize("method", ["paper", "kalman"])
def test_irregular_and_missing_samples(method: str) -> None:
    rng = random.Random(4)
    samples = wheel(lambda t: 7000.0, lambda t: 11000.0, 3.0)
    kept = [s for s in samples if rng.random() > 0.3]  # 30 % lost, intervals irregular
    jittered = [(t + rng.uniform(-0.002, 0.002), w, fb, f) for t, w, fb, f in kept]
    est = make(method)
    for t, omega, fb, _ in sorted(jittered):
        est.update(t, omega, fb)
    assert est.force == pytest.approx(7000.0, rel=0.02)


@pytest.mark.parametrize("method", ["paper", "kalman"])
def test_long_gap_restarts_and_repeated_time_is_ignored(method: str) -> None:
    est = make(method)
    samples = wheel(lambda t: 7000.0, lambda t: 11000.0, 1.0)
    for t, omega, fb, _ in samples:
        est.update(t, omega, fb)
    before, last = est.force, samples[-1][0]
    assert est.update(last, 100.0, 11000.0) == before  # same time again: nothing new
    assert est.update(last - 0.5, 100.0, 11000.0) == before  # out of order: ignored
    assert est.converged(last)
    est.update(last + 1.0, 100.0, 11000.0)  # one second without samples: filters restart
    assert not est.converged(last + 1.05)


def test_paper_noise_is_filtered() -> None:
    rng = random.Random(2)
    samples = wheel(lambda t: 9000.0, lambda t: 12000.0, 4.0)
    est = ParameterEstimator(PaperConfig(), R, I)
    values = []
    for t, omega, fb, _ in samples:
        est.update(t, omega + rng.gauss(0.0, 0.05), fb)
        if t > 1.0:
            values.append(est.force)
    mean = sum(values) / len(values)
    spread = math.sqrt(sum((v - mean) ** 2 for v in values) / len(values))
    # raw inverse dynamics I/R * d(omega)/dt would scatter by ~2400 N at 100 Hz
    assert spread < 400.0
    assert mean == pytest.approx(9000.0, rel=0.01)
