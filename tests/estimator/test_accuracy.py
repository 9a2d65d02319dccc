"""Accuracy against the paper's claims (design.md section 5), plant and brake-unit cores
wired in one process with the bench's nominal impairment: 100 ms each way through the
gateway, axle speed noise 0.05 rad/s, pressure noise 3 kPa, and the bench's default
(adaptive) wheel-slide protection.

Every condition holds the paper's claim, p95 <= 5 % (measured on this seed: paper p95
C1 3.09, C2 1.78, C3 2.11, C4 3.38, C5 3.53 %). The sliding conditions miss the moonshot of
3 %, a strict expected failure below. With the classic WSP they missed even 5 % (12-15 %):
its slides ran deep under the 200 ms loop and the truth swung from ~0.08 to ~0.015 within
0.1-0.2 s at each re-adhesion (README, "Estimator accuracy"). A wheel held at zero by its
brake makes F_mu unobservable from omega and F_b: such samples are wrong by construction
and make the max errors.
"""

from __future__ import annotations

import math
from concurrent.futures import ProcessPoolExecutor

import pytest

from bench.closedloop.accuracy import estimate, run_condition, score

#: whole braking stops, judged as the paper and a WSP test judge them (pytest -m acceptance)
pytestmark = pytest.mark.acceptance

MOONSHOT = (
    "C1/C4/C5 still slide (shallow slides under the adaptive WSP, about 90 vents per axle): "
    "p95 3.09 / 3.38 / 3.53 % measured on this seed, above the 3 % moonshot"
)


def _evaluate(name: str) -> dict:
    loop, trace = run_condition(name)
    out = {}
    for method in ("paper", "kalman", "fixed-lag"):
        out[method] = score(loop, trace, estimate(loop, trace, method, pressure_delay=0.21))
    if name == "C1":
        for label, delay in (("none", 0.0), ("auto", None)):
            out[label] = score(loop, trace, estimate(loop, trace, "paper", pressure_delay=delay))
    return out


@pytest.fixture(scope="module")
def results() -> dict:
    names = ("C1", "C2", "C3", "C4", "C5")
    with ProcessPoolExecutor(2) as pool:
        return dict(zip(names, pool.map(_evaluate, names), strict=True))


def test_c2_median_within_1_percent(results) -> None:
    assert results["C2"]["paper"].shifted.median <= 1.0


@pytest.mark.parametrize("name", ["C1", "C2", "C3", "C4", "C5"])
def test_p95_within_the_papers_5_percent(results, name: str) -> None:
    assert results[name]["paper"].shifted.p95 <= 5.0


@pytest.mark.xfail(reason=MOONSHOT, strict=True)
@pytest.mark.parametrize("name", ["C1", "C4", "C5"])
def test_sliding_conditions_p95_within_3_percent(results, name: str) -> None:
    assert results[name]["paper"].shifted.p95 <= 3.0


@pytest.mark.parametrize("name", ["C1", "C4", "C5"])
def test_sliding_conditions_still_track(results, name: str) -> None:
    """What does hold while sliding: half the samples within 3.5 %, the lag that of the
    gateway plus the filter, and no divergence."""
    acc = results[name]["paper"]
    assert acc.shifted.median <= 3.5
    assert 0.1 <= acc.lag_s <= 0.2
    assert math.isfinite(acc.shifted.max) and acc.shifted.rmse < 0.005


def test_c1_unimpaired_meets_the_paper_bound() -> None:
    """The same C1 with no latency and no bus noise: what the estimator itself can do."""
    loop, trace = run_condition("C1", latency=0.0, noise_scale=0.0)
    acc = score(loop, trace, estimate(loop, trace, "paper", pressure_delay=0.01, speed_sigma=0.01))
    assert acc.shifted.p95 <= 5.0


@pytest.mark.parametrize("name", ["C1", "C2", "C3", "C4", "C5"])
def test_fixed_lag_within_3_percent_at_its_published_lag(results, name: str) -> None:
    """Beyond the paper: the fixed-lag method (100 ms published lag, each estimate aligned
    by it) meets the 3 % moonshot on every condition, and beats the paper's p95."""
    fixed, paper = results[name]["fixed-lag"], results[name]["paper"]
    assert fixed.shifted.samples == paper.shifted.samples
    assert fixed.shifted.p95 <= 3.0
    assert fixed.shifted.p95 < paper.shifted.p95
    # aligned by its lag, what is left to remove is the rig's: the gateway plus the sensor
    assert 0.08 <= fixed.lag_s <= 0.13 or name in ("C2", "C3")


def test_kalman_baseline_on_the_same_runs(results) -> None:

    for name, res in results.items():
        kalman, paper = res["kalman"].shifted, res["paper"].shifted
        assert kalman.samples == paper.samples  # same samples, same metric
        assert math.isfinite(kalman.p95) and kalman.rmse < 0.005, name


def test_alignment_is_what_makes_it_work(results) -> None:
    c1 = results["C1"]
    configured, none, auto = c1["paper"].shifted, c1["none"].shifted, c1["auto"].shifted
    assert none.p95 > 5 * configured.p95  # pairing speeds with the wrong pressures
    assert auto.p95 < 2 * configured.p95  # the automatic estimate gets close
