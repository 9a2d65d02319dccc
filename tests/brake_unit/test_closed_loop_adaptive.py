"""The adaptive WSP on the delayed closed loop (the bench's nominal impairment: 100 ms each
way, speed noise 0.05 rad/s, pressure noise 3 kPa, delay compensated), against the issue's
targets: adhesion utilisation >= 85 %, no wheel locked longer than 0.2 s, no more air than
the classic WSP. Measured on seeds 11-13 (tuning) and 21-22: utilisation 0.95-0.96 on C1,
C4 and C5, longest lock 0-0.17 s, 160-250 NL against the classic WSP's 460-630 NL."""

from __future__ import annotations

import pytest

from bench.closedloop import wsp as wsp_metrics
from bench.closedloop.rig import ClosedLoop
from brake_unit_emulator.wsp import WheelSlideProtection
from brake_unit_emulator.wsp_adaptive import AdaptiveSlideProtection

#: whole braking stops, judged as the paper and a WSP test judge them (pytest -m acceptance)
pytestmark = pytest.mark.acceptance

NOMINAL = {"latency": 0.1, "speed_noise": 0.05, "pressure_noise": 3.0}


def _run(condition: str, wsp: str, seed: int = 0):
    loop = ClosedLoop(condition, **NOMINAL, wsp_delay_compensation=True, wsp=wsp, seed=seed)
    return loop, loop.run()


def test_the_loop_runs_the_wsp_it_is_given() -> None:
    assert isinstance(ClosedLoop("C1", wsp="adaptive").unit.wsp, AdaptiveSlideProtection)
    assert isinstance(ClosedLoop("C1").unit.wsp, WheelSlideProtection)  # its callers' default


@pytest.fixture(scope="module", params=["C1", "C4", "C5"])
def runs(request):
    """(condition, adaptive (loop, trace), classic (loop, trace)) on the same seed."""
    return request.param, _run(request.param, "adaptive"), _run(request.param, "classic")


@pytest.fixture(scope="module")
def adaptive(runs):
    condition, (loop, trace), _ = runs
    return condition, loop, trace


def test_utilisation_at_least_85_percent(adaptive) -> None:
    _, loop, trace = adaptive
    eta = wsp_metrics.utilisation(loop, trace)
    assert eta.car >= 0.90  # target 0.85; measured 0.95-0.96
    assert min(eta.axles) >= 0.85


def test_no_wheel_locked_longer_than_0_2_s(adaptive) -> None:
    _, loop, trace = adaptive
    assert wsp_metrics.longest_lock(trace) <= 0.2
    assert loop.train.stopped
    assert loop.unit.wsp.safety_trips == 0


def test_stop_close_to_the_adhesion_limit(adaptive) -> None:
    _, loop, trace = adaptive
    distance = trace.x[-1] - trace.x_apply
    ideal = loop.ideal_stopping_distance()
    assert ideal <= distance <= 1.10 * ideal  # measured 1.05-1.07


def test_less_air_than_the_classic_wsp(runs) -> None:
    _, (loop, _), (classic, _) = runs
    assert loop.air_consumed_nl < 0.7 * classic.air_consumed_nl  # measured 0.35-0.5


def test_utilisation_far_better_than_classic(runs) -> None:
    _, (loop, trace), (classic, classic_trace) = runs
    eta = wsp_metrics.utilisation(loop, trace).car
    assert eta > wsp_metrics.utilisation(classic, classic_trace).car + 0.2  # 0.95 vs 0.64


def test_high_adhesion_is_not_hurt() -> None:
    """C2 hardly slides: a noise-triggered onset may vent once or twice (measured 0-1 per
    axle), and must cost nothing against the classic WSP (which measured no vent)."""
    loop, trace = _run("C2", "adaptive")
    classic, classic_trace = _run("C2", "classic")
    assert loop.train.stopped
    assert max(wsp_metrics.vents(trace)) <= 3
    eta = wsp_metrics.utilisation(loop, trace).car
    assert eta >= wsp_metrics.utilisation(classic, classic_trace).car - 0.005
    stop = trace.x[-1] - trace.x_apply
    assert stop <= 1.005 * (classic_trace.x[-1] - classic_trace.x_apply)
