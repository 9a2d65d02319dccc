"""Nodes that write their messages' rows in place (bench.runtime.rows): a DBC whose
messages lack a signal a node writes, or carry one it does not, or lack a slot of one of
the car's axles, fails when the host is built, naming the message; the rig's own DBC gives
every node its rows."""

from __future__ import annotations

import pytest

from bench.codec import Catalogue
from bench.config import ConfigError
from bench.paths import default_dbc_path
from bench.runtime.host import NodeHost
from bench.scenario import load_scenario
from bench.vehicle import load_vehicle
from brake_unit_emulator.node import BrakeUnitNode
from estimator_node.bank import EstimatorBank
from estimator_node.node import EstimatorNode, assumptions_from_vehicle, make_estimator_factory
from plant.node import PlantNode


def _brake_unit(catalogue: Catalogue) -> BrakeUnitNode:
    return BrakeUnitNode.from_vehicle(load_vehicle(), sample_s=catalogue.period("AxleSpeed"))


def _estimator(catalogue: Catalogue) -> EstimatorNode:
    assumptions = assumptions_from_vehicle(load_vehicle(), sample_s=catalogue.period("AxleSpeed"))
    bank = EstimatorBank(make_estimator_factory("paper", assumptions), assumptions, 0.21)
    return EstimatorNode(bank, "paper")


def _plant(catalogue: Catalogue) -> PlantNode:
    return PlantNode.from_scenario(load_scenario("C2"), load_vehicle())


CASES = [
    # a slot of the fourth axle missing (a DBC made for a car of three)
    (_plant, " SG_ MuAvailable4 : 51|13", " SG_ MuSpare : 51|13",
     "GroundTruthAvailable: no signal MuAvailable4 in the DBC for a car of 4 axles"),
    (_estimator, " SG_ Valid4 : 15|1", " SG_ Spare : 15|1",
     "AdhesionAvailableEstimate: no signal Valid4 in the DBC for a car of 4 axles"),
    (_brake_unit, " SG_ AirConsumed ", " SG_ AirUsed ", "BrakeControlState: signals"),
    (_brake_unit, " SG_ WspActive ", " SG_ SlideActive ", "BrakeCylinderPressure: signals"),
    (_estimator, " SG_ Observable ", " SG_ Seen ", "AdhesionEstimate: signals"),
]  # fmt: skip


@pytest.mark.parametrize(("make", "old", "new", "error"), CASES)
def test_a_dbc_without_a_signal_a_node_writes_fails_when_its_host_is_built(
    tmp_path, make, old: str, new: str, error: str
) -> None:
    text = default_dbc_path().read_text()
    assert old in text
    dbc = tmp_path / "bench.dbc"
    dbc.write_text(text.replace(old, new))
    catalogue = Catalogue.load(dbc)
    with pytest.raises(ConfigError, match=error):
        NodeHost(make(catalogue), catalogue)


@pytest.mark.parametrize("make", [_brake_unit, _estimator])
def test_a_node_writes_into_the_rows_its_host_packs(catalogue: Catalogue, make) -> None:
    """Every message a row-writing node publishes is its host transmitter's own row (so
    nothing is copied between the node and the bus)."""
    node = make(catalogue)
    host = NodeHost(node, catalogue)
    published = node._published
    assert published
    for name, row in published.items():
        assert row is not None and row.base is not None
        assert (
            row.__array_interface__["data"][0]
            == (host.transmitter.rows[name].__array_interface__["data"][0])
        ), name
