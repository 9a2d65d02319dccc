"""Accuracy against the paper's claims (design.md section 5), plant and brake-unit cores
wired in one process with the bench's nominal impairment: 100 ms each way through the
gateway, axle speed noise 0.05 rad/s, pressure noise 3 kPa.

C2 (median <= 1 %) and C3 (p95 <= 5 %) hold. C1, C4 and C5 do not reach p95 <= 5 %; the
expected-failure markers carry the reason, measured (see README, "Estimator accuracy"):

* it is not the estimator: with no impairment (and its noise level set to the sensor's own,
  0.01 rad/s) C1 reaches p95 2.9 %; with the estimator's inputs delayed and noisy as on the
  bench but the WSP's own loop undelayed, 6.3 % (the Kalman baseline 4.4 %);
* it is the wheel-slide protection's loop on this bench: speeds reach it 100 ms late and its
  pressures reach the plant 100 ms later, so slides run deep (1.45 x the ideal stopping
  distance even with its delay compensation). The truth then swings from ~0.08 to ~0.015
  within 0.1-0.2 s at each re-adhesion, where a 10 % error is 0.0015 of mu;
* a wheel held at zero by its brake makes F_mu unobservable from omega and F_b (any creep
  force below the holding force leaves omega at zero): such samples are wrong by
  construction, and they are the max errors of 150-300 %.
"""

from __future__ import annotations

import math
from concurrent.futures import ProcessPoolExecutor

import pytest

from ..support.accuracy import estimate, run_condition, score

SLIDES = (
    "C1/C4/C5 slide under a WSP whose loop is delayed 200 ms by the bench's gateway: p95 "
    "12-15 % measured (see the module docstring); unimpaired the estimator reaches 2.9 %"
)


def _evaluate(name: str) -> dict:
    loop, trace = run_condition(name)
    out = {}
    for method in ("paper", "kalman"):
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


def test_c3_p95_within_5_percent(results) -> None:
    assert results["C3"]["paper"].shifted.p95 <= 5.0


@pytest.mark.xfail(reason=SLIDES, strict=True)
@pytest.mark.parametrize("name", ["C1", "C4", "C5"])
def test_sliding_conditions_p95_within_5_percent(results, name: str) -> None:
    assert results[name]["paper"].shifted.p95 <= 5.0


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
