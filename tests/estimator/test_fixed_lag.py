"""The fixed-lag method on analytic inputs: a wheelset whose adhesion force is known exactly.

The speed is the exact solution of I domega/dt = R (F_mu - F_b) for the given forces, so the
estimate can be held to the force itself, not to a tolerance found by running the code.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimator_node.fixed_lag import FixedLagConfig, FixedLagEstimator

R, I = 0.42, 140.0  # the default vehicle's wheel radius and wheelset inertia
H = 0.010  # sample interval, s


def run(
    times: np.ndarray, omega: np.ndarray, brake: np.ndarray, lag_s: float = 0.1
) -> tuple[FixedLagEstimator, list[tuple[float, float, float]]]:
    """(sample time, time the estimate is of, estimate) for every converged sample."""
    est = FixedLagEstimator(FixedLagConfig(lag_s=lag_s), R, I)
    out = []
    for t, w, fb in zip(times, omega, brake, strict=True):
        force = est.update(float(t), float(w), float(fb))
        if est.converged(t):
            out.append((float(t), est.refers_to, force))
    return est, out


def test_constant_force_is_exact_once_the_window_is_full() -> None:
    t = np.arange(0.0, 3.0, H)
    f_mu, f_b = 9_000.0, 12_000.0
    omega = 150.0 + R / I * (f_mu - f_b) * t
    est, out = run(t, omega, np.full_like(t, f_b))
    assert out, "no estimate"
    first = out[0][0]
    assert first == pytest.approx(2 * est.lag_s, abs=H + 1e-9)  # a full window: past + lag
    for sample_t, refers_to, force in out:
        assert refers_to == pytest.approx(sample_t - 0.1, abs=1e-12)
        assert force == pytest.approx(f_mu, rel=1e-9)


def test_constant_force_under_a_brake_ramp_and_lost_samples_stays_exact() -> None:
    """The brake force is integrated sample to sample (a ramp exactly) and the fit uses the
    samples' own times: every seventh frame lost changes nothing."""
    t = np.arange(0.0, 4.0, H)
    keep = np.arange(len(t)) % 7 != 3
    f_mu = 8_000.0
    f_b = 5_000.0 + 2_000.0 * t
    integral = 5_000.0 * t + 1_000.0 * t * t
    omega = 160.0 + R / I * (f_mu * t - integral)
    _, out = run(t[keep], omega[keep], f_b[keep])
    assert len(out) > 300
    assert max(abs(force - f_mu) for _, _, force in out) < 1e-6 * f_mu


@pytest.mark.parametrize("lag_s", [0.05, 0.1, 0.2])
@pytest.mark.parametrize("step_at", [1.0, 1.003, 1.0077])
def test_a_force_step_is_half_way_at_the_published_lag(lag_s: float, step_at: float) -> None:
    """The estimate crosses half the step at the step's time plus the published lag, within
    one sample, wherever the step falls between samples."""
    t = np.arange(0.0, 2.5, H)
    before, after, f_b = 8_000.0, 12_000.0, 10_000.0
    rate = R / I
    # exact speed of the wheel for F_mu stepping at step_at
    omega = 150.0 + rate * ((before - f_b) * t + (after - before) * np.maximum(t - step_at, 0.0))
    _, out = run(t, omega, np.full_like(t, f_b), lag_s=lag_s)
    half = 0.5 * (before + after)
    k = next(k for k, (_, _, force) in enumerate(out) if force > half)
    (t0, _, f0), (t1, _, f1) = out[k - 1], out[k]
    crossing = t0 + (half - f0) / (f1 - f0) * (t1 - t0)  # between the two samples around it
    assert crossing == pytest.approx(step_at + lag_s, abs=H)
    assert out[-1][2] == pytest.approx(after, rel=1e-9)  # and settles on the new force


def test_the_estimate_is_flagged_while_its_window_holds_an_unobservable_sample() -> None:
    t = np.arange(0.0, 3.0, H)
    est = FixedLagEstimator(FixedLagConfig(lag_s=0.1), R, I)
    blind = (t >= 1.0) & (t < 1.2)
    flags = []
    for k, tk in enumerate(t):
        est.update(float(tk), 100.0 - tk, 1_000.0, observable=not blind[k])
        if est.converged(tk):
            flags.append((float(tk), est.observable))
    off = [tk for tk, observable in flags if not observable]
    # the window of the estimate at t spans [t - 2 lag, t]: blind from 1.0 to 1.2 + 2 lag
    assert off[0] == pytest.approx(1.0, abs=1e-9)
    assert off[-1] == pytest.approx(1.19 + 0.2, abs=1e-9)
    assert len(off) == round((0.2 + 0.2) / H)


@pytest.mark.parametrize("lag", [0.0, -0.1, 0.3, math.nan])
def test_a_lag_outside_what_the_bus_can_say_is_refused(lag: float) -> None:
    with pytest.raises(ValueError, match="lag"):
        FixedLagEstimator(FixedLagConfig(lag_s=lag), R, I)
