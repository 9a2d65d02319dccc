"""The toothed-wheel sensor: quantisation of a real one, low speed, standstill."""

from __future__ import annotations

import math
import statistics

import pytest

from plant.sensor import SensorStatus, ToothedWheelSensor

TEETH, RES, WINDOW, DT = 100, 1e-6, 0.010, 0.001
OK, NO_PULSE = SensorStatus.OK, SensorStatus.NO_PULSE


def drive(
    sensor: ToothedWheelSensor, omega_of_t, seconds: float, t0: float = 0.0, theta0: float = 0.0
):
    """Turn the wheel at omega(t) in 1 ms steps; sample every 10 ms. Returns (t, omega_true_mean,
    measured, status) per window and the final angle."""
    t, theta = t0, theta0
    out, acc = [], 0.0
    for k in range(round(seconds / DT)):
        w0, w1 = omega_of_t(t), omega_of_t(t + DT)
        theta_new = theta + 0.5 * (w0 + w1) * DT
        sensor.advance(t, theta, t + DT, theta_new)
        acc += 0.5 * (w0 + w1)
        t, theta = t + DT, theta_new
        if (k + 1) % round(WINDOW / DT) == 0:
            measured, status = sensor.sample(t)
            out.append((t, acc / round(WINDOW / DT), measured, status))
            acc = 0.0
    return out, theta


def test_constant_speed_measured_to_timer_quantisation() -> None:
    sensor = ToothedWheelSensor(TEETH, RES)
    omega = (250 / 3.6) / 0.42
    windows, _ = drive(sensor, lambda t: omega, 2.0)
    errors = [m - omega for _, _, m, s in windows[1:] if s == OK]
    assert len(errors) == len(windows) - 1
    # whole teeth timed with a 1 us clock over ~10 ms: relative error ~1e-4
    assert max(abs(e) for e in errors) < 3e-4 * omega
    assert any(e != 0.0 for e in errors)  # it does quantise: not a copy of the true speed
    assert abs(statistics.fmean(errors)) < 5e-5 * omega  # unbiased


def test_decelerating_wheel_tracks_the_window_mean() -> None:
    sensor = ToothedWheelSensor(TEETH, RES)
    windows, _ = drive(sensor, lambda t: 160.0 - 20.0 * t, 3.0)
    for _, true_mean, measured, status in windows[1:]:
        assert status == OK
        assert measured == pytest.approx(true_mean, abs=0.1)


def test_slow_wheel_reports_no_pulse_and_a_bound() -> None:
    sensor = ToothedWheelSensor(TEETH, RES)
    omega = 0.3  # one tooth every 0.21 s: most windows see no edge
    windows, _ = drive(sensor, lambda t: omega, 3.0)
    statuses = [s for *_, s in windows]
    assert statuses.count(NO_PULSE) > 0.6 * len(statuses)
    later = [m for t, _, m, s in windows if t > 1.0 and s == OK]
    assert later and all(m == pytest.approx(omega, rel=0.01) for m in later)
    bounded = [m for t, _, m, s in windows if t > 1.0 and s == NO_PULSE]
    assert all(0.0 < m <= omega * 1.01 for m in bounded)


def test_standstill_reads_zero_after_timeout() -> None:
    sensor = ToothedWheelSensor(TEETH, RES, standstill_timeout=0.5)
    windows, theta = drive(sensor, lambda t: 50.0, 0.5)
    assert windows[-1][2] == pytest.approx(50.0, rel=1e-3)
    windows, _ = drive(sensor, lambda t: 0.0, 1.0, t0=0.5, theta0=theta)
    assert windows[-1][2] == 0.0 and windows[-1][3] == NO_PULSE
    assert all(m <= 50.0 * 1.001 for _, _, m, _ in windows)


def test_optional_sensor_noise_has_the_configured_sigma() -> None:
    sensor = ToothedWheelSensor(TEETH, RES, noise_sigma=0.05, seed=3)
    windows, _ = drive(sensor, lambda t: 100.0, 10.0)
    errors = [m - 100.0 for *_, m, _ in windows[1:]]
    assert statistics.pstdev(errors) == pytest.approx(0.05, rel=0.1)


def test_teeth_must_be_positive() -> None:
    with pytest.raises(ValueError):
        ToothedWheelSensor(0, RES)
    assert math.isclose(ToothedWheelSensor(120, RES).pitch, 2 * math.pi / 120)
