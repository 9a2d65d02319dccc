"""Observability: a wheel held at zero by its brake says nothing of the adhesion force, and
every method says so (``Observable`` = 0, not ``Valid``), from its own inputs only."""

from __future__ import annotations

import pytest

from bench.closedloop.rig import ClosedLoop
from bench.codec import Catalogue, Encoder
from bench.runtime.host import NodeHost
from bench.vehicle import load_vehicle
from estimator_node.bank import EstimatorBank
from estimator_node.node import (
    METHODS,
    EstimatorNode,
    assumptions_from_vehicle,
    make_bank,
    make_estimator_factory,
)

DELAY = 0.21  # what the bench tells the estimator at 100 ms each way


@pytest.fixture(scope="module")
def locked():
    """C1 without wheel-slide protection: the wheels slide to a lock and stay there."""
    loop = ClosedLoop("C1", wsp="off", latency=0.1, speed_noise=0.05, pressure_noise=3.0)
    return loop, loop.run(limit=25.0)


@pytest.mark.parametrize("method", METHODS)
def test_every_method_flags_the_samples_of_a_locked_wheel(locked, method: str) -> None:
    loop, trace = locked
    assumptions = assumptions_from_vehicle(loop.vehicle, sample_s=loop.sample_s)
    bank = EstimatorBank(make_estimator_factory(method, assumptions), assumptions, DELAY)
    bank.set_mass(loop.mass)
    lag = round(0.1 / 0.01)  # a speed received at k was measured at k - lag
    locked_flags, turning_flags = [], []
    for k, t in enumerate(trace.t):
        for i in range(4):
            bank.pressure(i, t, trace.pressure_rx[k][i])
        omega = trace.omega_rx[k][0]
        if omega is None or k < lag:
            continue
        est = bank.speed(0, t, omega)
        if est is None or not est.converged:
            continue
        true_omega = trace.omega[k - lag][0]
        if true_omega == 0.0:
            locked_flags.append((est.observable, est.valid))
        elif true_omega > 20.0 and trace.omega[k - lag - 30][0] > 20.0:  # turning for 0.3 s
            turning_flags.append(est.observable)
    assert len(locked_flags) > 100, "the wheel did not lock: the test shows nothing"
    assert not any(observable or valid for observable, valid in locked_flags)
    assert sum(turning_flags) >= 0.99 * len(turning_flags) > 100


def test_the_node_publishes_the_flag_and_the_lag(catalogue: Catalogue) -> None:
    """On the bus, through the DBC and the node's host: a locked wheel's estimate has
    Observable = 0 and Valid = 0; the fixed-lag method's frames carry its lag in ms and its
    method code."""
    node = EstimatorNode(
        make_bank(load_vehicle(), "fixed-lag", 0.0, sample_s=catalogue.period("AxleSpeed")),
        "fixed-lag",
    )
    host = NodeHost(node, catalogue)
    encoder = Encoder(catalogue)
    codes = catalogue.choices("AxleSpeed", "SensorStatus")
    fill = catalogue.code("BrakeCylinderPressure", "ValveState", "FILL")
    sent = []
    for k in range(300):
        t = host.tick_period * k  # the node's tick, the sensors' period
        held = t >= 1.5  # from 1.5 s axle 1 stands still: no pulse
        for i in range(4):
            stopped = held and i == 0
            for name, signals in (
                (
                    f"BrakeCylinderPressure{i + 1}",
                    {"Pressure": 300.0, "ValveState": fill, "WspActive": 0},
                ),
                (
                    f"AxleSpeed{i + 1}",
                    {
                        "Omega": 0.0 if stopped else 100.0 - t,
                        "SensorStatus": int(codes.NO_PULSE if stopped else codes.OK),
                    },
                ),
            ):
                host.receive("vehicle", *encoder.encode(name, signals), t)
        for _, frame_id, data in host.step(t):
            if frame_id == catalogue["AdhesionEstimate1"].frame_id:
                sent.append((t, catalogue.db.decode_message(frame_id, data)))
    assert {int(d["Lag"]) for _, d in sent} == {100}
    assert {str(d["Method"]) for _, d in sent} == {"FixedLag"}
    late = [d for t, d in sent if t > 1.6]
    early = [d for t, d in sent if 0.5 < t < 1.4]
    assert late and all(d["Observable"] == 0 and d["Valid"] == 0 for d in late)
    assert early and all(d["Observable"] == 1 and d["Valid"] == 1 for d in early)
