"""WSP decisions on synthetic axle speeds: reference, vent / hold / fill, safety, stale data."""

from __future__ import annotations

from brake_unit_emulator.pneumatics import FILL, HOLD, VENT
from brake_unit_emulator.wsp import AxleState, WheelSlideProtection, WspConfig

R = 0.42


def feed(
    wsp: WheelSlideProtection, seconds: float, speeds_of_t, t0: float = 0.0, pressures=(300.0,) * 4
):
    out = []
    t = t0
    while t < t0 + seconds - 1e-9:
        valves = wsp.update(
            t, [None if v is None else v / R for v in speeds_of_t(t)], True, list(pressures)
        )
        out.append((t, valves))
        t += 0.01
    return out, t


def train(t: float) -> float:
    return 60.0 - 1.0 * t


def test_no_slip_no_action() -> None:
    wsp = WheelSlideProtection(WspConfig(wheel_radius_m=R))
    out, _ = feed(wsp, 3.0, lambda t: [train(t)] * 4)
    assert all(v == [FILL] * 4 for _, v in out)
    assert wsp.v_ref is not None and abs(wsp.v_ref - train(2.99)) < 0.02
    assert 0.8 < wsp.train_decel < 1.2


def test_sliding_axle_is_vented_then_refilled_and_counted() -> None:
    wsp = WheelSlideProtection(WspConfig(wheel_radius_m=R))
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
    wsp = WheelSlideProtection(WspConfig(wheel_radius_m=R))
    _, t = feed(wsp, 2.0, lambda t: [train(t)] * 4)
    out, _ = feed(wsp, 0.4, lambda t: [train(t) - 10.0 * (t - 2.0) ** 1.0 * 1.0] * 4, t0=t)
    assert any(VENT in v for _, v in out)
    assert wsp.v_ref > train(2.4) - 0.2  # the reference kept the train's speed


def test_invalid_axle_is_never_vented() -> None:
    wsp = WheelSlideProtection(WspConfig(wheel_radius_m=R))
    _, t = feed(wsp, 2.0, lambda t: [train(t)] * 4)
    out, _ = feed(wsp, 1.0, lambda t: [train(t) - 10.0 * (t - 2.0)] * 3 + [None], t0=t)
    assert all(v[3] == FILL for _, v in out)
    assert any(v[0] == VENT for _, v in out)
    assert wsp.invalid_events == 1


def test_safety_timer_ends_a_long_vent() -> None:
    config = WspConfig(wheel_radius_m=R, safety_time_s=1.0, inhibit_s=0.5)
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
    wsp = WheelSlideProtection(WspConfig(wheel_radius_m=R))
    out, _ = feed(wsp, 1.0, lambda t: [0.5, 0.2, 0.5, 0.5])
    assert all(v == [FILL] * 4 for _, v in out)
    valves = wsp.update(2.0, [20.0 / R, 10.0 / R, 20.0 / R, 20.0 / R], braking=False)
    assert valves == [FILL] * 4
