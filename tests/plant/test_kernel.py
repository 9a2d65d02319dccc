"""The plant's compiled kernel: many steps in one call are the same as one step per call."""

from __future__ import annotations

import numpy as np
import pytest

from bench.codec import Catalogue, Receiver
from bench.runtime import Inputs
from bench.scenario import load_scenario
from bench.vehicle import load_vehicle
from plant.node import PlantNode


def plant(catalogue: Catalogue, scenario: str) -> PlantNode:
    node = PlantNode.from_scenario(load_scenario(scenario), load_vehicle())
    node.bind(catalogue)
    return node


def drive(
    node: PlantNode, catalogue: Catalogue, call_every_ms: int, ms: int, brake_from_ms: int
) -> list[dict[str, list[float]]]:
    """Call the node every ``call_every_ms``, 380 kPa from ``brake_from_ms`` on (a call
    integrates up to its time with the pressure it is given); its outputs."""
    receiver = Receiver(catalogue, node.subscribe)  # nothing arrives: every pressure held
    outputs = []
    for k in range(0, ms + 1, call_every_ms):
        if k >= brake_from_ms:
            node.pressures[:] = 380.0
        out = node.step(k * 0.001, Inputs([], receiver, k * 0.001))
        if out:  # the rows are the node's buffers, written afresh each window: copied
            outputs.append({name: row.tolist() for name, row in out.items()})
    return outputs


@pytest.mark.parametrize(("scenario", "every"), [("C1", 10), ("C3", 5), ("adhesion_drop", 10)])
def test_steps_in_one_call_equal_steps_one_by_one(
    catalogue: Catalogue, scenario: str, every: int
) -> None:
    one = plant(catalogue, scenario)
    many = plant(catalogue, scenario)
    # 6 s: rolling, the application, a slide on the low-adhesion conditions
    # the batched calls take the pressure at 200 ms for the steps since their last call
    batched = drive(many, catalogue, every, 6000, 200)
    assert batched == drive(one, catalogue, 1, 6000, 200 - every + 1)
    for a, b in ((one.train.st, many.train.st), (one.train.ax, many.train.ax)):
        assert np.array_equal(a, b, equal_nan=True)
    assert one.train.applied and one.train.v < load_scenario(scenario).train.initial_speed_kmh / 3.6
