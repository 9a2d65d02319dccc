"""WSP decisions on synthetic axle speeds: reference, vent / hold / fill, safety, stale data."""

from __future__ import annotations

import pytest

from brake_unit_emulator.pneumatics import FILL, HOLD, VENT
from brake_unit_emulator.wsp import AxleState, WheelSlideProtection, WspConfig

R = 0.42
SAMPLE_S = 0.010  # the axle speeds' period (the DBC's AxleSpeed cycle time)
DECEL = 1.0  # m/s^2, the synthetic train's


def mass_for(config: WspConfig, pressure: float, decel: float = DECEL) -> float:
    """The car mass that four brakes at ``pressure`` decelerate at ``decel`` (eq. 2 with
    the WSP's nominal pad friction)."""
    return config.axles * config.newton_per_kpa * config.pad_friction * pressure / decel


def feed(
    wsp: WheelSlideProtection,
    seconds: float,
    speeds_of_t,
    t0: float = 0.0,
    pressures=(300.0,) * 4,
    mass_kg: float | None = None,
):
    mass = mass_kg if mass_kg is not None else mass_for(wsp.config, 300.0)
    out = []
    t = t0
    while t < t0 + seconds - 1e-9:
        valves = wsp.update(
            t,
            [None if v is None else v / R for v in speeds_of_t(t)],
            True,
            list(pressures),
            mass,
        )
        out.append((t, valves))
        t += 0.01
    return out, t


def train(t: float) -> float:
    return 60.0 - DECEL * t


def test_no_slip_no_action() -> None:
    wsp = WheelSlideProtection(WspConfig(axles=4, sample_s=SAMPLE_S, wheel_radius_m=R))
    out, _ = feed(wsp, 3.0, lambda t: [train(t)] * 4)
    assert all(v == [FILL] * 4 for _, v in out)
    assert wsp.v_ref is not None and abs(wsp.v_ref - train(2.99)) < 0.02
    assert 0.8 < wsp.train_decel < 1.2


def test_sliding_axle_is_vented_then_refilled_and_counted() -> None:
    wsp = WheelSlideProtection(WspConfig(axles=4, sample_s=SAMPLE_S, wheel_radius_m=R))
    _, t = feed(wsp, 2.0, lambda t: [train(t)] * 4)

    def slide(t: float):
        dt = t - 2.0
        slip = 8.0 * dt if dt < 0.5 else max(0.0, 4.0 - 10.0 * (dt - 0.5))
        return [train(t) - slip, train(t), train(t), train(t)]

    out, t = feed(wsp, 2.0, slide, t0=t)
    axle1 = [v[0] for _, v in out]
    assert VENT in axle1 and HOLD in axle1
    assert all(v[1:] == [FILL] * 3 for _, v in out)  # the rolling axles are left alone
    assert wsp.cycles == [1, 0, 0, 0]
    assert axle1[-1] in (FILL, HOLD)  # refilling in pulses after re-adhesion
    assert wsp.axles[0].state in (AxleState.REFILLING, AxleState.ADHESION)


def test_all_axles_sliding_together_detected_by_deceleration() -> None:
    wsp = WheelSlideProtection(WspConfig(axles=4, sample_s=SAMPLE_S, wheel_radius_m=R))
    _, t = feed(wsp, 2.0, lambda t: [train(t)] * 4)
    out, _ = feed(wsp, 0.4, lambda t: [train(t) - 10.0 * (t - 2.0) ** 1.0 * 1.0] * 4, t0=t)
    assert any(VENT in v for _, v in out)
    assert wsp.v_ref > train(2.4) - 0.2  # the reference kept the train's speed


def test_invalid_axle_is_never_vented() -> None:
    wsp = WheelSlideProtection(WspConfig(axles=4, sample_s=SAMPLE_S, wheel_radius_m=R))
    _, t = feed(wsp, 2.0, lambda t: [train(t)] * 4)
    out, _ = feed(wsp, 1.0, lambda t: [train(t) - 10.0 * (t - 2.0)] * 3 + [None], t0=t)
    assert all(v[3] == FILL for _, v in out)
    assert any(v[0] == VENT for _, v in out)
    assert wsp.invalid_events == 1


def test_a_short_speed_outage_mid_slide_holds_then_fills() -> None:
    """Lost speed frames while the WSP acts on a slide: hold (never vent blind) for up to
    ``bridge_s``, then fail safe to FILL; a slide caught again afterwards is vented again."""
    wsp = WheelSlideProtection(WspConfig(axles=4, sample_s=SAMPLE_S, wheel_radius_m=R))
    _, t = feed(wsp, 2.0, lambda t: [train(t)] * 4)
    out, t = feed(wsp, 0.5, lambda t: [train(t) - 8.0 * (t - 2.0), *[train(t)] * 3], t0=t)
    assert out[-1][1][0] == VENT
    gap, t = feed(wsp, 0.4, lambda t: [None, *[train(t)] * 3], t0=t)
    bridged = [v[0] for tt, v in gap if tt < 2.5 + wsp.config.bridge_s - 0.005]
    after = [v[0] for tt, v in gap if tt > 2.5 + wsp.config.bridge_s + 0.005]
    assert bridged and set(bridged) == {HOLD}
    assert after and set(after) == {FILL}
    assert wsp.invalid_events == 1
    back, _ = feed(wsp, 0.5, lambda t: [train(t) - 4.0, *[train(t)] * 3], t0=t)
    assert VENT in [v[0] for _, v in back]


def test_safety_timer_ends_a_long_vent() -> None:
    config = WspConfig(
        axles=4, sample_s=SAMPLE_S, wheel_radius_m=R, safety_time_s=1.0, inhibit_s=0.5
    )
    wsp = WheelSlideProtection(config)
    _, t = feed(wsp, 2.0, lambda t: [train(t)] * 4)
    # axle 1 stays far below the reference and never recovers (e.g. a seized wheel)
    out, _ = feed(
        wsp,
        2.0,
        lambda t: [5.0, train(t), train(t), train(t)],
        t0=t,
        pressures=(300.0, 300.0, 300.0, 300.0),
    )
    assert wsp.safety_trips >= 1
    out_of_fill = 0
    longest = 0
    for _, valves in out:
        out_of_fill = out_of_fill + 1 if valves[0] != FILL else 0
        longest = max(longest, out_of_fill)
    assert longest * 0.01 <= config.safety_time_s + 0.02


def test_inactive_below_minimum_speed_and_when_not_braking() -> None:
    wsp = WheelSlideProtection(WspConfig(axles=4, sample_s=SAMPLE_S, wheel_radius_m=R))
    out, _ = feed(wsp, 1.0, lambda t: [0.5, 0.2, 0.5, 0.5])
    assert all(v == [FILL] * 4 for _, v in out)
    valves = wsp.update(2.0, [20.0 / R, 10.0 / R, 20.0 / R, 20.0 / R], False, [300.0] * 4, 60e3)
    assert valves == [FILL] * 4


def test_train_deceleration_is_observed_from_the_brake_forces() -> None:
    """Rolling wheels at 300 kPa on a car of the matching mass: the observer finds the
    train's 1.0 m/s^2; on a car twice as heavy, half of it."""
    for mass, decel in (
        (mass_for(WspConfig(axles=4, sample_s=SAMPLE_S, wheel_radius_m=R), 300.0), 1.0),
        (None, 0.5),
    ):
        wsp = WheelSlideProtection(WspConfig(axles=4, sample_s=SAMPLE_S, wheel_radius_m=R))
        heavy = mass_for(wsp.config, 300.0, 0.5)
        feed(wsp, 3.0, lambda t, d=decel: [60.0 - d * t] * 4, mass_kg=mass or heavy)
        assert abs(wsp.train_decel - decel) < 0.05 * decel + 0.02, (decel, wsp.train_decel)


def test_reference_holds_the_train_speed_while_every_wheel_is_locked() -> None:
    """All four wheels locked while the train still runs (what the latency sweep provokes):
    the reference must follow the train (at the observed deceleration plus the margin),
    not fall onto the locked wheels."""
    config = WspConfig(axles=4, sample_s=SAMPLE_S, wheel_radius_m=R)
    wsp = WheelSlideProtection(config)
    _, t = feed(wsp, 2.0, lambda t: [train(t)] * 4)
    lock_at, ref_at_lock, observed = t, wsp.v_ref, wsp.train_decel
    assert abs(observed - DECEL) < 0.1
    out, t = feed(wsp, 5.0, lambda t: [0.0] * 4, t0=t)
    # locked wheels tell nothing: the deceleration is held, the reference extrapolated
    assert wsp.train_decel == observed
    expected = ref_at_lock - (observed + config.decel_margin) * (t - lock_at)
    assert wsp.v_ref == pytest.approx(expected, abs=0.05)
    assert train(t) - 1.0 < wsp.v_ref < train(t)
    # and the WSP keeps venting the locked wheels rather than re-applying them
    assert all(VENT in [v[i] for _, v in out] for i in range(4))
    assert sum(v[0] == FILL for _, v in out) < 0.2 * len(out)


def test_a_hold_that_does_not_stop_the_slip_becomes_a_vent() -> None:
    """A wheel creeping past the adhesion peak: slip growing slowly, under the vent
    threshold; holding cannot save it, so after ``hold_limit_s`` the WSP vents."""
    config = WspConfig(axles=4, sample_s=SAMPLE_S, wheel_radius_m=R)
    wsp = WheelSlideProtection(config)
    _, t = feed(wsp, 2.0, lambda t: [train(t)] * 4)
    start = t
    threshold = config.vent_offset + config.vent_ratio * train(t)

    def creeping(t: float):
        slip = min(0.5 * (t - start), threshold - 0.2)  # hold, never vent by slip
        return [train(t) - slip, train(t), train(t), train(t)]

    out, _ = feed(wsp, 3.5, creeping, t0=t)
    first_vent = next(tt for tt, v in out if v[0] == VENT)
    first_hold = next(tt for tt, v in out if v[0] == HOLD)
    assert first_hold < first_vent
    assert first_vent - first_hold == pytest.approx(config.hold_limit_s, abs=0.1)


def test_a_long_recovery_does_not_trip_the_watchdog() -> None:
    """A deep slide on low adhesion takes seconds to spin back up (measured 2-3 s on the
    bench's low-adhesion set at 250 km/h with a 0.3 s loop delay); a watchdog that re-applies
    the brake before then locks the wheel again. 20 m/s of slip recovered in 3 s."""
    config = WspConfig(axles=4, sample_s=SAMPLE_S, wheel_radius_m=R)
    wsp = WheelSlideProtection(config)
    _, t = feed(wsp, 2.0, lambda t: [train(t)] * 4)
    start = t

    def deep_slide(t: float):
        dt = t - start
        slip = min(20.0, 40.0 * dt) if dt < 0.5 else max(0.0, 20.0 - 6.7 * (dt - 0.5))
        return [train(t) - slip, train(t), train(t), train(t)]

    out, _ = feed(wsp, 5.0, deep_slide, t0=t)
    assert wsp.safety_trips == 0
    assert VENT in [v[0] for _, v in out]
    assert wsp.cycles[0] == 1
