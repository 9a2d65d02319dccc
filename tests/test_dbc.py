"""The message catalogue itself: loads strictly, follows the bench conventions, fits the bus."""

from __future__ import annotations

import cantools
import pytest

from bench.codec import Catalogue
from bench.codec.busload import frame_bits_nominal, frame_bits_worst_case, segment_load
from bench.paths import default_dbc_path

PROCESS_NODES = {"Driver", "Plant", "BrakeUnit", "Estimator", "Gateway", "Recorder"}


def test_loads_in_cantools_strict_mode() -> None:
    db = cantools.database.load_file(str(default_dbc_path()), strict=True)
    assert {n.name for n in db.nodes} == PROCESS_NODES


def test_every_message_has_period_e2e_and_unique_data_id(catalogue: Catalogue) -> None:
    data_ids = [m.data_id for m in catalogue]
    assert len(set(data_ids)) == len(data_ids)
    for m in catalogue:
        assert m.cycle_time > 0, m.name
        assert 0 < m.data_id < 256, m.name
        crc, counter = m.dbc.signals[:2]
        assert (crc.name, crc.start, crc.length) == ("CRC", 0, 8)
        assert (counter.name, counter.start, counter.length) == ("Counter", 8, 4)
        assert m.frame_id < 0x800 and not m.dbc.is_extended_frame


def test_design_message_plan_is_covered(catalogue: Catalogue) -> None:
    names = set(catalogue.messages)
    for family in ("AxleSpeed", "BrakeCylinderPressure", "AdhesionEstimate", "GroundTruthAxle"):
        assert {f"{family}{i}" for i in range(1, 5)} <= names
    assert {"BrakeCommand", "GroundTruthTrain"} <= names
    for node in ("Plant", "BrakeUnit", "Estimator", "Gateway", "Driver"):
        assert catalogue.status_message(node) is not None, node
    bcp = catalogue["BrakeCylinderPressure1"]
    assert {s.name for s in bcp.signals} >= {"Pressure", "ValveState", "WspActive"}
    assert {s.name for s in catalogue["AdhesionEstimate1"].signals} >= {
        "Mu",
        "Force",
        "Valid",
        "InputStale",
    }


@pytest.mark.parametrize(
    ("message", "signal", "resolution"),
    [
        ("AxleSpeed1", "Omega", 0.01),
        ("BrakeCylinderPressure1", "Pressure", 0.1),
        ("AdhesionEstimate1", "Mu", 1e-4),
        ("GroundTruthAxle1", "Mu", 1e-4),
    ],
)
def test_resolution_below_injected_noise(catalogue, message, signal, resolution) -> None:
    assert catalogue[message].signal(signal).scale <= resolution


def test_ground_truth_stays_on_plant_segment(catalogue: Catalogue) -> None:
    for name in ("GroundTruthAxle1", "GroundTruthTrain"):
        assert catalogue[name].segments == ("plant",)
    assert catalogue["AxleSpeed1"].forwarded_to == "vehicle"
    assert catalogue["BrakeCylinderPressure1"].forwarded_to == "plant"


def test_frame_length_bounds() -> None:
    # 8-byte standard frame: 111 bits without stuffing, 135 with the worst case (IFS included)
    assert frame_bits_nominal(8) == 111
    assert frame_bits_worst_case(8) == 135
    assert frame_bits_worst_case(0) == 55
    with pytest.raises(ValueError):
        frame_bits_worst_case(9)


@pytest.mark.parametrize("segment", ["plant", "vehicle"])
def test_bus_load_per_segment_at_most_35_percent(catalogue: Catalogue, segment: str) -> None:
    load = segment_load(catalogue, segment, bitrate=500_000)
    # computed independently here: frames per second times worst-case bits
    bits = sum(
        frame_bits_worst_case(m.length) / m.cycle_time for m in catalogue.on_segment(segment)
    )
    assert load.bits_per_second == pytest.approx(bits)
    assert 0.05 < load.load <= 0.35
