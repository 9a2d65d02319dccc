"""The sample periods come from the DBC: the rig's builder gives the brake unit and the
estimator the catalogue's AxleSpeed and BrakeCylinderPressure cycle times, on a catalogue
whose cycles are not the bench's 10 ms (a third party's DBC)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from bench.codec import Catalogue, CatalogueError
from bench.errors import ConfigError
from bench.rig.hosts import build_host, check_plan
from bench.rig.plan import make_plan
from bench.scenario import load_scenario

from ..conftest import REPO

SLOW = {"AxleSpeed": 20, "BrakeCylinderPressure": 30}


def slower_dbc(tmp_path: Path) -> Path:
    """dbc/bench.dbc with the AxleSpeed and BrakeCylinderPressure families' cycle times
    changed (20 and 30 ms)."""
    text = (REPO / "dbc" / "bench.dbc").read_text()
    ids = {
        family: [int(m) for m in re.findall(rf"^BO_ (\d+) {family}\d+:", text, re.M)]
        for family in SLOW
    }
    for family, frame_ids in ids.items():
        assert frame_ids, family
        for frame_id in frame_ids:
            text, n = re.subn(
                rf'^BA_ "GenMsgCycleTime" BO_ {frame_id} \d+;',
                f'BA_ "GenMsgCycleTime" BO_ {frame_id} {SLOW[family]};',
                text,
                flags=re.M,
            )
            assert n == 1, frame_id
    path = tmp_path / "slower.dbc"
    path.write_text(text)
    return path


def test_a_family_has_one_period(catalogue: Catalogue, tmp_path: Path) -> None:
    assert catalogue.period("AxleSpeed") == pytest.approx(0.010)
    assert catalogue.period("BrakeCommand") == pytest.approx(catalogue["BrakeCommand"].cycle_time)
    with pytest.raises(CatalogueError, match="Nothing: no such message"):
        catalogue.period("Nothing")
    text = slower_dbc(tmp_path).read_text()
    # one member of the family out of step
    first = re.search(r"^BO_ (\d+) AxleSpeed1:", text, re.M).group(1)
    mixed = re.sub(rf'(BA_ "GenMsgCycleTime" BO_ {first}) \d+;', r"\1 10;", text)
    (tmp_path / "mixed.dbc").write_text(mixed)
    with pytest.raises(CatalogueError, match="AxleSpeed: cycle times differ"):
        Catalogue.load(tmp_path / "mixed.dbc").period("AxleSpeed")


def test_the_nodes_sample_at_the_dbcs_periods(tmp_path: Path) -> None:
    catalogue = Catalogue.load(slower_dbc(tmp_path))
    scenario = load_scenario("smoke")
    plan = make_plan(scenario, "smoke", scenario.gateway, catalogue)
    unit = build_host(plan.node("brake_unit"), plan, catalogue).node
    assert unit.wsp.config.sample_s == pytest.approx(0.020)
    assert unit.publish_every * unit.tick_period == pytest.approx(0.030)
    estimator = build_host(plan.node("estimator"), plan, catalogue).node
    assert estimator.bank.assumptions.sample_s == pytest.approx(0.020)
    paper = estimator.bank.estimators[0]
    assert paper.config.nominal_interval_s == pytest.approx(0.020)
    # and with the bench's DBC, its 10 ms
    bench = Catalogue.load()
    unit = build_host(plan.node("brake_unit"), plan, bench).node
    assert unit.wsp.config.sample_s == pytest.approx(0.010)
    assert unit.publish_every * unit.tick_period == pytest.approx(0.010)


def test_a_sensor_window_the_dbc_does_not_send_is_refused(tmp_path: Path) -> None:
    catalogue = Catalogue.load(slower_dbc(tmp_path))
    scenario = load_scenario("smoke")
    plan = make_plan(scenario, "smoke", scenario.gateway, catalogue)
    with pytest.raises(ConfigError) as caught:
        check_plan(plan, catalogue)
    assert caught.value.field == "sensor.window_s"
    assert "is 10 ms, but the DBC sends AxleSpeed every 20 ms" in str(caught.value)
