"""Frame loss on the axle speeds: 10 % random loss plus bursts of 10 consecutive frames, C1
at the nominal 100 ms and noise, on the lock-step (the same nodes and gateway model as a
real-time run, deterministic). Compared with the same run without loss."""

from __future__ import annotations

from dataclasses import replace

import pytest

from bench.analysis.evaluate import evaluate
from bench.analysis.logs import RunData, read_segment
from bench.codec import Catalogue
from bench.rig.lockstep import Lockstep
from bench.rig.plan import make_plan
from bench.scenario import ImpairmentRule, load_scenario

#: whole braking stops, judged as the paper and a WSP test judge them (pytest -m acceptance)
pytestmark = pytest.mark.acceptance

DROP = 0.10
BURST_PROBABILITY = 0.01  # a burst starts at ~1 frame in 100 of each axle's 100 Hz stream
BURST_LENGTH = 10
LOSS = ImpairmentRule(
    direction="plant->vehicle",
    messages=("AxleSpeed",),
    drop=DROP,
    burst_probability=BURST_PROBABILITY,
    burst_length=BURST_LENGTH,
)

ANALYSIS = """C1 at 100 ms, the bench's (adaptive) WSP: the paper's estimator, lag removed,
without loss median 0.73 %, p95 2.74 %; with 10 % loss and bursts of 10 on the axle speeds
(about 19 % of the speed frames lost) median 0.79 %, p95 3.30 %, stopping distance 3118 m
against 3109 m, utilisation 94.8 % against 94.7 %. A lost speed frame is a longer step for the
estimator's filters (they integrate over the frames' own time stamps), a burst of 10 holds
the estimate for 0.1 s; the WSP bridges short outages by holding (never venting blind)."""


def run(catalogue: Catalogue, rules: tuple[ImpairmentRule, ...]) -> tuple[dict, dict]:
    scenario = load_scenario("C1")
    setup = replace(scenario.gateway, rules=rules)
    sim = Lockstep(make_plan(scenario, "C1", setup, catalogue), catalogue)
    result = sim.run()
    assert result.stopped, result.reason
    segments = {s: read_segment(s, result.frames[s], catalogue) for s in catalogue.segments}
    hosts = {h.name: h.host for h in sim.hosts}
    estimator = hosts["estimator"].node
    nodes = {"estimator": {"host": {"node_stats": {"pressure_delay_s": estimator.bank.delay_s}}}}
    manifest = {"scenario": {"vehicle": scenario.vehicle}, "gateway": {"latency_s": 0.1}}
    metrics = evaluate(
        RunData(None, manifest, segments, nodes), catalogue, methods=(), tradeoff_lags_s=()
    )
    return metrics, hosts["gateway"].model.stats()


@pytest.fixture(scope="module")
def runs(catalogue: Catalogue) -> dict:
    return {"clean": run(catalogue, ()), "lossy": run(catalogue, (LOSS,))}


def _paper(metrics: dict) -> dict:
    return metrics["accuracy"]["paper"]["lag_removed"]


@pytest.mark.timeout(300)
def test_the_gateway_loses_what_it_is_told(runs: dict) -> None:
    _, streams = runs["lossy"]
    for i in range(1, 5):
        s = streams[f"AxleSpeed{i}"]
        # a burst takes this frame and the next 9: ~BURST_LENGTH x probability of the frames
        burst_share = s["burst_dropped"] / s["received"]
        assert burst_share == pytest.approx(BURST_LENGTH * BURST_PROBABILITY, rel=0.25)
        # random loss applies to the frames that survived the bursts
        random_share = s["dropped"] / (s["received"] - s["burst_dropped"])
        assert random_share == pytest.approx(DROP, rel=0.1)
    pressures = streams["BrakeCylinderPressure1"]
    assert pressures["dropped"] == pressures["burst_dropped"] == 0  # only the speeds


@pytest.mark.timeout(300)
def test_loss_degrades_the_estimate_boundedly(runs: dict) -> None:
    clean, lossy = _paper(runs["clean"][0]), _paper(runs["lossy"][0])
    assert lossy["samples"] > 0.9 * clean["samples"]  # estimates keep coming
    assert lossy["median"] <= clean["median"] + 0.5
    assert lossy["p95"] <= clean["p95"] + 3.0
    assert lossy["max"] < 500.0


@pytest.mark.timeout(300)
def test_loss_costs_the_wsp_little_stopping_distance(runs: dict) -> None:
    clean, lossy = runs["clean"][0], runs["lossy"][0]
    stop_clean = clean["stopping"]["stopping_distance_m"]
    stop_lossy = lossy["stopping"]["stopping_distance_m"]
    assert stop_lossy <= 1.05 * stop_clean, (stop_lossy, stop_clean)
    assert max(lossy["wsp_cycles"]) <= 1.25 * max(clean["wsp_cycles"])


@pytest.mark.timeout(300)
def test_c1_p95_within_5_percent_under_loss(runs: dict) -> None:
    """The paper's bound holds under the issue's loss (measured 3.30 %, see ANALYSIS)."""
    assert _paper(runs["lossy"][0])["p95"] <= 5.0, ANALYSIS
