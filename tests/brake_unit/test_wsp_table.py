"""WSP per-axle decisions as pure functions: thresholds, demand, transition table, watchdog.

Expected values are the module docstring's numbers worked out by hand."""

from __future__ import annotations

import pytest

from brake_unit_emulator.slide import watchdog
from brake_unit_emulator.wsp import (
    AxleState,
    Demand,
    WspConfig,
    hold_has_stalled,
    hold_threshold,
    next_state,
    readhesion_threshold,
    recovery_wait,
    slip_demand,
    vent_threshold,
)

SAMPLE_S = 0.010  # the axle speeds' period (the DBC's AxleSpeed cycle time)
CONFIG = WspConfig(axles=4, sample_s=SAMPLE_S, wheel_radius_m=0.42)
SAFETY_S = CONFIG.safety_time_s
A, H, V, REC, REF = (
    AxleState.ADHESION,
    AxleState.HOLDING,
    AxleState.VENTING,
    AxleState.RECOVERING,
    AxleState.REFILLING,
)
NONE = Demand(hold=False, vent=False, readhesion=False)
HOLD = Demand(hold=True, vent=False, readhesion=False)
VENT = Demand(hold=True, vent=True, readhesion=False)
BACK = Demand(hold=False, vent=False, readhesion=True)


@pytest.mark.parametrize(
    ("v_ref", "hold", "vent", "readhesion"),
    [
        (0.0, 0.4, 0.8, 0.25),  # the offsets
        (40.0, 0.8, 1.8, 0.45),  # 0.4 + 1 % of 40, 0.8 + 2.5 %, 0.25 + 0.5 %
        (80.0, 1.2, 2.8, 0.65),
    ],
)
def test_thresholds_grow_with_speed(
    v_ref: float, hold: float, vent: float, readhesion: float
) -> None:
    assert hold_threshold(CONFIG, v_ref) == pytest.approx(hold)
    assert vent_threshold(CONFIG, v_ref) == pytest.approx(vent)
    assert readhesion_threshold(CONFIG, v_ref) == pytest.approx(readhesion)


@pytest.mark.parametrize(
    ("slip", "excess_decel", "expected"),
    [
        (0.1, 0.0, BACK),  # rolling
        (0.5, 0.0, NONE),  # between re-adhesion (0.45) and hold (0.8)
        (1.0, 0.0, HOLD),
        (2.0, 0.0, VENT),
        (0.1, 1.6, Demand(hold=True, vent=False, readhesion=True)),  # 1.5 m/s^2 beyond
        (0.1, 4.5, Demand(hold=True, vent=False, readhesion=True)),  # no slip: no vent
        (0.5, 4.5, Demand(hold=True, vent=True, readhesion=False)),  # 4.0 beyond, slipping
    ],
)
def test_slip_demand_at_40_m_per_s(slip: float, excess_decel: float, expected: Demand) -> None:
    assert slip_demand(CONFIG, slip, 40.0, excess_decel) == expected


def test_a_hold_stalls_after_its_limit_unless_the_slip_falls() -> None:
    assert hold_has_stalled(CONFIG, 1.05, 0.9, 0.9)
    assert hold_has_stalled(CONFIG, 1.05, 1.2, 0.9)
    assert not hold_has_stalled(CONFIG, 0.95, 1.2, 0.9)  # within hold_limit_s = 1 s
    assert not hold_has_stalled(CONFIG, 3.0, 0.8, 0.9)  # the slip fell: the hold works


@pytest.mark.parametrize(
    ("state", "demand", "accel", "in_state_s", "vented_deep", "expected"),
    [
        (A, NONE, 0.0, 5.0, False, A),
        (A, BACK, 0.0, 5.0, False, A),
        (A, HOLD, 0.0, 5.0, False, H),
        (A, VENT, 0.0, 5.0, False, V),
        (H, VENT, 0.0, 0.1, False, V),
        (H, HOLD, 0.0, 0.1, False, H),
        (H, Demand(hold=True, vent=False, readhesion=True), 0.0, 0.1, False, H),  # hold first
        (H, BACK, 0.0, 0.1, False, REF),
        (H, NONE, 0.0, 0.1, False, H),
        (V, VENT, -2.0, 0.1, False, V),
        (V, VENT, 1.5, 0.1, False, REC),  # spinning back up
        (V, VENT, -2.0, 0.1, True, REC),  # vented deep enough
        (V, NONE, -2.0, 0.1, False, REC),  # no hold asked for
        (REC, BACK, 0.0, 0.05, False, REF),
        (REC, BACK, 1.5, 0.05, False, REC),  # still spinning up fast
        (REC, VENT, 0.0, 0.05, False, REC),  # within recover_wait_s = 0.1 s
        (REC, VENT, 0.0, 0.15, False, V),
        (REC, VENT, 1.5, 0.15, False, REC),  # spinning up: let it
        (REF, NONE, 0.0, 1.0, False, REF),
        (REF, BACK, 0.0, 1.0, False, REF),
        (REF, NONE, 0.0, 2.5, False, A),  # refill_timeout_s = 2 s
        (REF, HOLD, 0.0, 2.5, False, H),
        (REF, VENT, 0.0, 0.1, False, V),
    ],
)
def test_transition_table(
    state: AxleState,
    demand: Demand,
    accel: float,
    in_state_s: float,
    vented_deep: bool,
    expected: AxleState,
) -> None:
    assert next_state(CONFIG, state, demand, accel, in_state_s, vented_deep) == expected


def test_walk_one_slide_cycle_through_the_table() -> None:
    """Slip, vent, spin-up, re-adhesion, refill timeout: back where it started."""
    steps = [
        (VENT, -5.0, 1.0, False, V),
        (VENT, 2.0, 0.05, False, REC),
        (NONE, 2.0, 0.05, False, REC),
        (BACK, 0.2, 0.3, False, REF),
        (NONE, 0.0, 2.1, False, A),
    ]
    state = A
    for demand, accel, in_state_s, vented_deep, expected in steps:
        state = next_state(CONFIG, state, demand, accel, in_state_s, vented_deep)
        assert state == expected


def test_recovery_wait_is_at_least_the_loop_delay() -> None:
    delayed = WspConfig(axles=4, sample_s=SAMPLE_S, wheel_radius_m=0.42, loop_delay_s=0.3)
    assert recovery_wait(CONFIG) == pytest.approx(0.1)
    assert recovery_wait(delayed) == pytest.approx(0.3)
    assert next_state(delayed, REC, VENT, 0.0, 0.2, False) == REC
    assert next_state(delayed, REC, VENT, 0.0, 0.35, False) == V


def test_watchdog_trips_after_the_safety_time_out_of_fill() -> None:
    since, tripped = watchdog(SAFETY_S, None, 10.0, filling=False, at_reference=False)
    assert (since, tripped) == (10.0, False)  # the timer starts
    assert watchdog(SAFETY_S, since, 17.9, filling=False, at_reference=False) == (10.0, False)
    assert watchdog(SAFETY_S, since, 18.1, filling=False, at_reference=False) == (None, True)


def test_watchdog_stops_on_fill_or_re_adhesion() -> None:
    assert watchdog(SAFETY_S, 10.0, 30.0, filling=True, at_reference=False) == (None, False)
    assert watchdog(SAFETY_S, 10.0, 30.0, filling=False, at_reference=True) == (None, False)
