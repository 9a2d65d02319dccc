"""Plant and brake unit cores in one loop (no bus): the WSP against the seed conditions."""

from __future__ import annotations

import pytest

from bench.closedloop.rig import ClosedLoop
from brake_unit_emulator.wsp import WspConfig

#: whole braking stops, judged as the paper and a WSP test judge them (pytest -m acceptance)
pytestmark = pytest.mark.acceptance


@pytest.fixture(scope="module")
def c1():
    loop = ClosedLoop("C1")
    return loop, loop.run()


def _longest_lock(trace) -> float:
    longest = 0
    for i in range(4):
        run = 0
        for omega, v in zip(trace.omega, trace.v, strict=True):
            run = run + 1 if omega[i] < 1e-6 and v > 0.5 else 0
            longest = max(longest, run)
    return longest * 0.01


def test_c1_wsp_cycles_and_no_long_lock(c1) -> None:
    loop, trace = c1
    assert min(loop.unit.wsp.cycles) >= 10  # slide cycles on every axle
    assert _longest_lock(trace) < 1.0
    assert loop.train.stopped


def test_c1_creep_bounded(c1) -> None:
    """Slip velocity never exceeds the vent threshold by more than the wheel can gain in the
    WSP's reaction time: ~14 m/s^2 of excess wheel deceleration on low adhesion at full
    emergency force, times ~70 ms (slope filter, 10 ms valve delay, first part of the vent),
    about 1 m/s."""
    loop, trace = c1
    config: WspConfig = loop.unit.wsp.config
    for creeps, v in zip(trace.creep, trace.v, strict=True):
        if v < config.min_speed:
            continue
        bound = config.vent_offset + config.vent_ratio * v + 1.0
        assert max(creeps) * v <= bound


def test_c1_stopping_distance_within_15_percent_of_ideal(c1) -> None:
    loop, trace = c1
    distance = trace.x[-1] - trace.x_apply
    ideal = loop.ideal_stopping_distance()
    assert distance >= ideal  # nothing beats the adhesion limit
    assert distance <= 1.15 * ideal


def test_c2_wsp_never_acts() -> None:
    loop = ClosedLoop("C2")
    trace = loop.run()
    assert not any(any(active) for active in trace.wsp_active)
    assert loop.unit.wsp.cycles == [0, 0, 0, 0]
    assert loop.train.stopped


def test_delay_compensation_helps_on_a_delayed_loop() -> None:
    """With the bench's 100 ms each way, predicting the speed one loop delay ahead from the
    unit's own pressure history stops the train shorter than reacting to stale speeds."""
    distances = {}
    for compensate in (False, True):
        loop = ClosedLoop(
            "C1",
            latency=0.1,
            speed_noise=0.05,
            pressure_noise=3.0,
            wsp_delay_compensation=compensate,
        )
        trace = loop.run()
        distances[compensate] = trace.x[-1] - trace.x_apply
        assert loop.unit.wsp.safety_trips == 0
    assert distances[True] < 0.95 * distances[False]  # measured: 4544 m against 4912 m
