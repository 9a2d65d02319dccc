"""Adaptive WSP: its pure pieces, and its decisions on synthetic axle speeds (safety rules)."""

from __future__ import annotations

import pytest

from brake_unit_emulator import wsp_adaptive as wa
from brake_unit_emulator.pneumatics import FILL, HOLD, VENT
from brake_unit_emulator.wsp_adaptive import AdaptiveConfig, AdaptiveSlideProtection, Mode

R = 0.42
SAMPLE_S = 0.010  # the axle speeds' period (the DBC's AxleSpeed cycle time)
DECEL = 1.0  # m/s^2, the synthetic train's
CONFIG = AdaptiveConfig(axles=4, sample_s=SAMPLE_S, wheel_radius_m=R, loop_delay_s=0.21)
SAFETY_S = CONFIG.safety_time_s


def mass_for(config: AdaptiveConfig, pressure: float, decel: float = DECEL) -> float:
    """The car mass that four brakes at ``pressure`` decelerate at ``decel``."""
    return config.axles * config.brake_n_per_kpa * pressure / decel


def feed(wsp, seconds, speeds_of_t, t0=0.0, pressures=(300.0,) * 4, braking=True):
    mass = mass_for(wsp.config, 300.0)
    out = []
    t = t0
    while t < t0 + seconds - 1e-9:
        speeds = [None if v is None else v / R for v in speeds_of_t(t)]
        out.append((t, wsp.update(t, speeds, braking, list(pressures), mass)))
        t += 0.01
    return out, t


def train(t: float) -> float:
    return 60.0 - DECEL * t


# -- pure pieces ----------------------------------------------------------------------------


def test_slip_setpoint_grows_with_speed_and_is_a_bounded_creep_near_standstill() -> None:
    assert wa.slip_setpoint(CONFIG, 60.0) > wa.slip_setpoint(CONFIG, 20.0) > 0.2
    assert wa.slip_setpoint(CONFIG, 60.0) == pytest.approx(0.2 + 0.008 * 60.0)
    assert wa.slip_setpoint(CONFIG, 1.0) == pytest.approx(0.15)


def test_creep_force_is_brake_force_plus_wheel_inertia() -> None:
    k, m_w = CONFIG.brake_n_per_kpa, CONFIG.wheel_mass_kg
    assert m_w == pytest.approx(140.0 / R**2)
    assert wa.creep_force(CONFIG, 200.0, -1.0) == pytest.approx(200.0 * k - m_w)


def test_train_deceleration_from_creep_forces() -> None:
    k = CONFIG.brake_n_per_kpa
    mass = mass_for(CONFIG, 300.0)
    assert wa.train_deceleration(CONFIG, [300.0 * k] * 2, mass) == pytest.approx(DECEL)
    assert wa.train_deceleration(CONFIG, [], mass) == 0.0
    assert wa.train_deceleration(CONFIG, [1e9], mass) == CONFIG.max_decel


def test_predicted_slip_adds_the_pressures_applied_since() -> None:
    # a wheel following the train at constant pressure keeps its slip
    assert wa.predicted_slip(CONFIG, 0.5, -DECEL, DECEL, 0.0) == pytest.approx(0.5)
    # decelerating 2 m/s^2 beyond the train: one loop delay later 0.42 m/s more
    assert wa.predicted_slip(CONFIG, 0.5, -3.0, DECEL, 0.0) == pytest.approx(0.92)
    # pressure raised since (positive integral): more slip; vented since: less
    assert wa.predicted_slip(CONFIG, 0.5, -DECEL, DECEL, 10.0) > 0.5
    assert wa.predicted_slip(CONFIG, 0.5, -DECEL, DECEL, -10.0) < 0.5


def test_slide_onset_by_slip_or_by_deceleration_with_some_slip() -> None:
    w_set = wa.slip_setpoint(CONFIG, 50.0)
    assert wa.slide_onset(CONFIG, w_set + 0.01, 50.0, 0.0)
    assert not wa.slide_onset(CONFIG, w_set - 0.01, 50.0, 0.0)
    assert wa.slide_onset(CONFIG, 0.6 * w_set, 50.0, 2.0)
    assert not wa.slide_onset(CONFIG, 0.3 * w_set, 50.0, 2.0)  # a brake application alone


def test_recovered_needs_observed_and_predicted_slip_below_the_set_point() -> None:
    w_set = wa.slip_setpoint(CONFIG, 50.0)
    assert wa.recovered(CONFIG, 0.5 * w_set, 0.5 * w_set, 50.0)
    assert not wa.recovered(CONFIG, 0.5 * w_set, 1.5 * w_set, 50.0)
    assert not wa.recovered(CONFIG, 1.5 * w_set, 0.5 * w_set, 50.0)


def test_learnt_level_is_below_the_peak_force() -> None:
    k = CONFIG.brake_n_per_kpa
    assert wa.learnt_level(CONFIG, 200.0 * k) == pytest.approx(200.0 * (1 - CONFIG.level_margin))


def test_level_creeps_faster_the_longer_the_wheel_holds() -> None:
    assert wa.level_creep_rate(CONFIG, 0.0) == CONFIG.level_creep
    assert wa.level_creep_rate(CONFIG, CONFIG.creep_ramp_s) == pytest.approx(2 * CONFIG.level_creep)


def test_pressure_command_regulates_the_predicted_slip_under_the_level() -> None:
    k, m_w = CONFIG.brake_n_per_kpa, CONFIG.wheel_mass_kg
    force = 200.0 * k
    w_set = wa.slip_setpoint(CONFIG, 50.0)
    at_level = wa.pressure_command(CONFIG, 190.0, force, DECEL, w_set + 1.0, 50.0, False)
    assert at_level == 190.0
    deep = wa.pressure_command(CONFIG, 190.0, force, DECEL, w_set + 1.0, 50.0, True)
    expected = (force - m_w * (DECEL + 1.0 / CONFIG.recover_time_s)) / k
    assert deep == pytest.approx(expected)
    assert deep < 190.0
    # recovered by the time the command acts: back up to the level, never above it
    assert wa.pressure_command(CONFIG, 190.0, force, DECEL, 0.0, 50.0, True) == 190.0
    assert wa.pressure_command(CONFIG, 190.0, 0.0, DECEL, 50.0, 50.0, True) == 0.0


def test_servo_valve_bands_and_no_overshooting_pulse() -> None:
    assert wa.servo_valve(CONFIG, 200.0, 210.0) == FILL
    assert wa.servo_valve(CONFIG, 200.0, 190.0) == VENT
    assert wa.servo_valve(CONFIG, 200.0, 201.0) == HOLD
    assert wa.servo_valve(CONFIG, 200.0, 196.0) == HOLD  # inside the vent band
    # one sample of FILL moves 30 kPa: opening it for a 10 kPa error overshoots more
    assert wa.servo_valve(CONFIG, 200.0, 210.0, fill_step=30.0) == HOLD
    assert wa.servo_valve(CONFIG, 200.0, 220.0, fill_step=30.0) == FILL
    assert wa.valve_step(10.0, -20.0, gain=0.5) == pytest.approx(15.0)


def test_pressure_history_interpolates_and_integrates_the_excess() -> None:
    history = wa.PressureHistory(span_s=1.0)
    for i in range(11):
        history.append(0.1 * i, 100.0 + 100.0 * i)  # 1000 kPa/s
    assert history.at(0.25) == pytest.approx(350.0)
    assert history.at(-1.0) == 100.0
    # from 0.5 s: P - P(0.5) rises linearly from 0 to 500 kPa over 0.5 s
    assert history.excess_integral(0.5) == pytest.approx(0.5 * 500.0 * 0.5)
    history.append(3.0, 0.0)
    assert len(history.samples) <= 3


def test_watchdog_trips_after_the_safety_time_and_restarts() -> None:
    since, tripped = wa.watchdog(SAFETY_S, None, 1.0, filling=False, at_reference=False)
    assert since == 1.0 and not tripped
    since, tripped = wa.watchdog(SAFETY_S, since, 1.0 + CONFIG.safety_time_s + 0.01, False, False)
    assert since is None and tripped
    assert wa.watchdog(SAFETY_S, 1.0, 5.0, filling=True, at_reference=False) == (None, False)
    assert wa.watchdog(SAFETY_S, 1.0, 5.0, filling=False, at_reference=True) == (None, False)


def test_slope_is_least_squares() -> None:
    assert wa.slope([(0.01 * i, 5.0 - 2.0 * 0.01 * i) for i in range(8)]) == pytest.approx(-2.0)
    assert wa.slope([(0.0, 1.0), (0.01, 2.0)]) == 0.0


# -- decisions on synthetic speeds ----------------------------------------------------------


def test_no_slip_no_action() -> None:
    wsp = AdaptiveSlideProtection(CONFIG)
    out, _ = feed(wsp, 3.0, lambda t: [train(t)] * 4)
    assert all(v == [FILL] * 4 for _, v in out)
    assert not any(wsp.active(i) for i in range(4))
    assert 0.8 < wsp.train_decel < 1.2


def test_sliding_axle_is_relieved_learnt_and_counted() -> None:
    wsp = AdaptiveSlideProtection(CONFIG)
    _, t = feed(wsp, 2.0, lambda t: [train(t)] * 4)

    def slide(t: float):
        dt = t - 2.0
        slip = 6.0 * dt if dt < 0.4 else max(0.1, 2.4 - 6.0 * (dt - 0.4))
        return [train(t) - slip, train(t), train(t), train(t)]

    out, _ = feed(wsp, 2.0, slide, t0=t)
    axle1 = [v[0] for _, v in out]
    assert VENT in axle1
    assert all(v[1:] == [FILL] * 3 for _, v in out)  # the rolling axles are left alone
    assert wsp.cycles == [1, 0, 0, 0]
    assert wsp.axles[0].mode == Mode.LEVEL
    # the level is learnt from the creep force (300 kPa of brake minus the wheel's
    # deceleration beyond the train's), below the 300 kPa the wheel could not carry
    assert 200.0 < wsp.axles[0].level < 300.0


def test_invalid_axle_is_never_vented() -> None:
    wsp = AdaptiveSlideProtection(CONFIG)
    _, t = feed(wsp, 2.0, lambda t: [train(t)] * 4)
    out, _ = feed(wsp, 1.0, lambda t: [train(t) - 10.0 * (t - 2.0)] * 3 + [None], t0=t)
    assert all(v[3] == FILL for _, v in out)
    assert any(v[0] == VENT for _, v in out)
    assert wsp.invalid_events == 1


def test_a_speed_outage_mid_slide_holds_then_fills_never_vents() -> None:
    wsp = AdaptiveSlideProtection(CONFIG)
    _, t = feed(wsp, 2.0, lambda t: [train(t)] * 4)
    out, t = feed(wsp, 0.5, lambda t: [train(t) - 8.0 * (t - 2.0), *[train(t)] * 3], t0=t)
    assert VENT in [v[0] for _, v in out] and wsp.active(0)
    gap, t = feed(wsp, 0.4, lambda t: [None, *[train(t)] * 3], t0=t)
    bridged = [v[0] for tt, v in gap if tt < 2.5 + CONFIG.bridge_s - 0.005]
    after = [v[0] for tt, v in gap if tt > 2.5 + CONFIG.bridge_s + 0.005]
    assert bridged and set(bridged) == {HOLD}
    assert after and set(after) == {FILL}
    assert not wsp.active(0)


def test_safety_timer_ends_a_wheel_kept_below_the_reference() -> None:
    """A wheel that never comes back (a seized axle, a sensor reading low): the valve may be
    out of FILL for at most ``safety_time_s`` at a time, and the trip is counted."""
    config = AdaptiveConfig(
        axles=4, sample_s=SAMPLE_S, wheel_radius_m=R, loop_delay_s=0.21, safety_time_s=1.0
    )
    wsp = AdaptiveSlideProtection(config)
    _, t = feed(wsp, 2.0, lambda t: [train(t)] * 4)
    out, _ = feed(wsp, 4.0, lambda t: [train(t) - 5.0, *[train(t)] * 3], t0=t)
    assert wsp.safety_trips >= 1
    run = longest = 0
    for _, valves in out:
        run = run + 1 if valves[0] != FILL else 0
        longest = max(longest, run)
    assert 0.5 < longest * 0.01 <= config.safety_time_s + 0.02
    # after a trip the axle is left alone (FILL) for ``inhibit_s``
    trip = next(i for i, (_, v) in enumerate(out) if i > longest and v[0] == FILL)
    assert all(v[0] == FILL for _, v in out[trip : trip + int(config.inhibit_s / 0.01) - 1])


def test_inactive_below_minimum_speed_and_when_not_braking() -> None:
    wsp = AdaptiveSlideProtection(CONFIG)
    out, _ = feed(wsp, 1.0, lambda t: [0.5, 0.2, 0.5, 0.5])
    assert all(v == [FILL] * 4 for _, v in out)
    out, _ = feed(wsp, 1.0, lambda t: [20.0, 10.0, 20.0, 20.0], t0=1.0, braking=False)
    assert all(v == [FILL] * 4 for _, v in out)
