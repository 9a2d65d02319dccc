"""The fixed-lag method as the estimator node of a rig: chosen in the scenario, its lag on
the bus, and judged at that lag like the same method replayed on the recorded frames."""

from __future__ import annotations

import math
from dataclasses import asdict

import numpy as np
import pytest

from bench.analysis.evaluate import (
    evaluate,
    online_estimates,
    replay_methods,
    replayed_estimates,
    supervised_vehicle_inputs,
    truth,
)
from bench.analysis.logs import RunData, read_segment
from bench.analysis.metrics import accuracy
from bench.codec import Catalogue
from bench.rig.lockstep import Lockstep
from bench.rig.node_process import host_from_plan, plan_node
from bench.rig.plan import make_plan
from bench.rig.planfile import load_plan, write_plan
from bench.scenario import load_scenario
from bench.vehicle import load_vehicle
from estimator_node.node import PRESSURE, make_bank, sensor_codes
from estimator_node.replay import BankInputs, run_bank, supervise

SCENARIO = """
name = "smoke-fixed-lag"
description = "the smoke stop with the fixed-lag estimator at 50 ms"
[train]
initial_speed_kmh = 60
load = "full"
[adhesion]
condition = "high"
[driver]
lead_in_s = 1.0
max_duration_s = 30
[[brake]]
at_s = 0
mode = "emergency"
[estimator]
method = "fixed-lag"
lag_s = 0.05
[gateway]
latency_ms = 100
[gateway.noise]
"AxleSpeed.Omega" = 0.05
"BrakeCylinderPressure.Pressure" = 3.0
"""


@pytest.fixture(scope="module")
def rig(tmp_path_factory, catalogue: Catalogue):
    path = tmp_path_factory.mktemp("fixed-lag") / "smoke-fixed-lag.toml"
    path.write_text(SCENARIO)
    scenario = load_scenario(path)
    plan = make_plan(scenario, str(path), scenario.gateway, catalogue)
    sim = Lockstep(plan, catalogue)
    result = sim.run()
    segments = {s: read_segment(s, result.frames[s], catalogue) for s in catalogue.segments}
    delay = sim.by_name["estimator"].host.node.bank.delay_s
    nodes = {"estimator": {"host": {"node_stats": {"pressure_delay_s": delay}}}}
    manifest = {"scenario": asdict(scenario), "gateway": asdict(plan.gateway)}
    return plan, RunData(None, manifest, segments, nodes)


def test_the_process_is_told_the_method_and_its_lag(rig, catalogue, tmp_path) -> None:
    plan, _ = rig
    node = plan_node(load_plan(write_plan(plan, tmp_path)), "estimator")
    host, _ = host_from_plan(plan, node, catalogue)
    assert host.node.method == "fixed-lag"
    assert host.node.bank.estimators[0].lag_s == 0.05


def test_the_online_estimate_is_aligned_by_its_published_lag(rig, catalogue) -> None:
    _, run = rig
    online = online_estimates(run)
    assert online is not None and online.method == "fixed-lag" and online.lag_s == 0.05
    sent = run.series("vehicle", "AdhesionEstimate1")
    assert online.times[0] == pytest.approx(sent.t - 0.05)
    metrics = evaluate(run, catalogue, methods=("paper",), tradeoff_lags_s=())
    acc = metrics["accuracy"]["fixed-lag"]
    assert metrics["online_method"] == "fixed-lag" and acc["online"]
    assert acc["published_lag_s"] == 0.05
    # the same method replayed on the frames the node received, at the same lag, scored
    # on the same window: the node's 10 ms transmission is all that differs
    delay = run.nodes["estimator"]["host"]["node_stats"]["pressure_delay_s"]
    again = replayed_estimates(run, catalogue, "fixed-lag", delay, lag_s=0.05)
    t_truth, mu_truth = truth(run)
    replayed = accuracy(
        t_truth,
        mu_truth,
        again.times,
        again.mu,
        tuple(metrics["accuracy_window_s"]),
        configured_lag_s=0.1,
    )
    assert acc["lag_removed"]["median"] == pytest.approx(replayed.shifted.median, abs=0.1)
    assert acc["lag_removed"]["p95"] == pytest.approx(replayed.shifted.p95, abs=0.3)
    assert acc["lag_removed"]["p95"] < 5.0
    # high adhesion, no slide: the available adhesion was never shown, and is never valid
    assert metrics["available"] == {"valid": False, "why": "no slide showed the peak of the curve"}


def test_a_replay_without_the_available_adhesion_gives_the_same_estimates(rig, catalogue) -> None:
    """The report's replays skip the available-adhesion tracker: it only reads the
    estimates, so the adhesion in use must be the same, value for value."""
    _, run = rig
    inputs = supervised_vehicle_inputs(run, catalogue)
    vehicle = load_vehicle(run.manifest["scenario"]["vehicle"])
    delay = run.nodes["estimator"]["host"]["node_stats"]["pressure_delay_s"]
    rows = {
        available: run_bank(
            inputs,
            make_bank(
                vehicle,
                "kalman",
                delay,
                available=available,
                sample_s=catalogue.period("AxleSpeed"),
            ),
            sensor_codes(catalogue),
        )
        for available in (True, False)
    }
    with_it, without = rows[True], rows[False]
    assert len(with_it) == len(without) > 1000
    assert [(r.axle, r.time, r.mu_hat, r.valid) for r in with_it] == [
        (r.axle, r.time, r.mu_hat, r.valid) for r in without
    ]
    assert not any(r.available_valid for r in without)
    assert all(math.isnan(r.mu_available) for r in without)


def test_methods_replayed_on_one_pairing_match_their_own_banks(rig, catalogue) -> None:
    """The report replays every method on one bank that only pairs (each follows it, run
    compiled afterwards): each must be what a bank of that method's own estimators makes,
    estimate for estimate, holds included (axle 2's pressures lost for half a second)."""
    _, run = rig
    delay = run.nodes["estimator"]["host"]["node_stats"]["pressure_delay_s"]
    methods = [("kalman", {}), ("fixed-lag", {"lag_s": 0.05}), ("paper", {}), ("fixed-lag", {})]
    inputs = supervised_vehicle_inputs(run, catalogue)
    cut = float(np.median(inputs.t))
    axle_2 = (inputs.kind == PRESSURE) & (inputs.axle == 1)
    lost = axle_2 & (cut < inputs.t) & (inputs.t < cut + 0.5)
    assert lost.sum() > 20
    inputs = inputs.where(~lost)
    together = replay_methods(run, catalogue, methods, delay, inputs)
    assert [e.method for e in together] == [m for m, _ in methods]
    vehicle = load_vehicle(run.manifest["scenario"]["vehicle"])
    for (method, overrides), shared in zip(methods, together, strict=True):
        bank = make_bank(
            vehicle,
            method,
            delay,
            available=False,
            sample_s=catalogue.period("AxleSpeed"),
            **overrides,
        )
        rows = run_bank(inputs, bank, sensor_codes(catalogue))
        assert shared.lag_s == bank.estimators[0].lag_s
        held = [r for r in rows if r.axle == 2 and cut < r.time < cut + 1.0 and not r.produced]
        assert len(held) > 10
        for axle in range(4):
            own = [r for r in rows if r.axle == axle + 1]
            assert len(own) > 500
            assert np.array_equal(shared.times[axle], [r.refers_to for r in own])
            assert np.array_equal(
                shared.mu[axle], [r.mu_hat if r.produced else np.nan for r in own], equal_nan=True
            )
            assert np.array_equal(shared.valid[axle], [r.valid for r in own])


def test_the_replays_inputs_are_what_the_estimators_receiver_accepts(rig, catalogue) -> None:
    """The replays take the vehicle segment's inputs from its batch decode: the inputs of
    the very frames (values, stamps, sensor states) a receiver of the estimator's messages
    accepts from the log, in the log's order."""
    _, run = rig
    fast = supervised_vehicle_inputs(run, catalogue)
    accepted = supervise(run.segments["vehicle"].items, catalogue, run.axles)[0]
    slow = BankInputs.of_frames(accepted)
    assert len(fast) == len(slow) == len(accepted) > 10_000
    assert set(fast.kind.tolist()) == {0, 1, 2}  # speeds, pressures and the load
    assert fast == slow
    # the comparison can fail: one value moved is seen
    moved = BankInputs(fast.kind, fast.axle, fast.t, fast.value.copy(), fast.status)
    moved.value[len(moved) // 2] += 1e-9
    assert moved != slow
