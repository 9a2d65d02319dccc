"""The message catalogue itself: loads strictly, follows the bench conventions, fits the bus."""

from __future__ import annotations

import enum
import re
from pathlib import Path

import cantools
import pytest

from bench.codec import Catalogue, CatalogueError
from bench.codec.busload import frame_bits_nominal, frame_bits_worst_case, segment_load
from bench.codec.catalogue import NotInCatalogueError
from bench.paths import default_dbc_path

from .support.segments import NODES, THREE, dbc_with_segments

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


def _listed_codes(comment: str | None) -> dict[int, str]:
    """Codes a CM_ comment enumerates ("0 release, 1 service, ..."): code -> its words."""
    if not comment:
        return {}
    found = list(re.finditer(r"(?:^|[:,]\s*)(\d+) (?=[a-z])", comment))
    if len(found) < 2:
        return {}
    ends = [m.start() for m in found[1:]] + [len(comment)]
    return {int(m.group(1)): comment[m.end() : end] for m, end in zip(found, ends, strict=True)}


def _letters(text: str) -> str:
    return re.sub(r"[^a-z]", "", text.lower())


def test_every_enumerated_signal_has_its_val_table(catalogue: Catalogue) -> None:
    """A signal whose comment lists codes has a VAL_ table of exactly those codes, each
    labelled with the comment's word for it; and every VAL_ table has such a comment."""
    enumerated = 0
    for message in catalogue.db.messages:
        for sig in message.signals:
            listed = _listed_codes(sig.comment)
            where = f"{message.name}.{sig.name}"
            if not listed and not sig.choices:
                continue
            enumerated += 1
            assert sig.choices, f"{where}: its comment lists codes but it has no VAL_ table"
            assert listed, f"{where}: a VAL_ table but no comment that explains the codes"
            assert set(listed) == set(sig.choices), where
            for code, label in sig.choices.items():
                assert _letters(str(label)) in _letters(listed[code]), (where, code, label)
    # Mode, SensorStatus 1-4, ValveState 1-4, Method 1-4, FsmState, the five State
    assert enumerated == 1 + 4 + 4 + 4 + 1 + 5


def test_enumerated_signals_as_intenums(catalogue: Catalogue) -> None:
    mode = catalogue.choices("BrakeCommand", "Mode")
    assert issubclass(mode, enum.IntEnum)
    assert [m.name for m in mode] == ["RELEASE", "SERVICE", "EMERGENCY"]
    sensor = catalogue.choices("AxleSpeed", "SensorStatus")
    assert catalogue.choices("AxleSpeed3", "SensorStatus") is sensor
    assert "NO_PULSE" in sensor.__members__
    fsm = catalogue["BrakeControlState"].dbc.get_signal_by_name("FsmState")
    by_label = {str(label): code for code, label in fsm.choices.items()}
    assert catalogue.code("BrakeControlState", "FsmState", "FAILSAFE") == by_label["Failsafe"]
    with pytest.raises(NotInCatalogueError, match="no VAL_ entry SLIDE"):
        catalogue.code("BrakeCylinderPressure1", "ValveState", "SLIDE")
    with pytest.raises(NotInCatalogueError, match=r"BrakeCommand\.Demand"):
        catalogue.choices("BrakeCommand", "Demand")


def _broken(tmp_path: Path, old: str, new: str) -> Path:
    text = default_dbc_path().read_text()
    assert old in text
    path = tmp_path / "broken.dbc"
    path.write_text(text.replace(old, new, 1))
    return path


@pytest.mark.parametrize(
    ("old", "new", "error"),
    [
        ('VAL_ 273 SensorStatus 0 "Ok"', 'VAL_ 273 SensorStatus 0 "Good"', "differs from"),
        ('VAL_ 290 ValveState 0 "Fill" 1 "Hold" 2 "Vent" ;\n', "", "differs from"),
        ('2 "Emergency" ;\nVAL_ 272', ";\nVAL_ 272", r"codes \[0, 1\] are not its range"),
        ('3 "Failsafe"', '3 "Emergency"', "not a distinct identifier"),
        ('3 "Failsafe"', '3 "Fail safe"', "not a distinct identifier"),
    ],
)
def test_val_tables_are_checked_at_load(tmp_path: Path, old: str, new: str, error: str) -> None:
    with pytest.raises(CatalogueError, match=error):
        Catalogue.load(_broken(tmp_path, old, new))


def test_the_segments_are_the_dbcs(catalogue: Catalogue, tmp_path: Path) -> None:
    """The bench's two, then a DBC with a third segment (the gateway and the recorder on
    every one): its own messages appear on all three, the others where they did."""
    assert catalogue.segments == ("plant", "vehicle")
    assert catalogue.segments_of("Gateway") == ("plant", "vehicle")
    assert catalogue.segments_of("Estimator") == ("vehicle",)
    three = Catalogue.load(
        dbc_with_segments(tmp_path / "segments.dbc", THREE, {"Gateway": 3, "Recorder": 3})
    )
    assert three.segments == ("plant", "vehicle", "train")
    assert three["GatewayStatus"].segments == ("plant", "vehicle", "train")
    assert three["AxleSpeed1"].segments == ("plant", "vehicle")
    assert three.on_segment("train") == [three["GatewayStatus"]]


def test_a_message_for_two_other_segments_is_a_clear_error(tmp_path: Path) -> None:
    """The estimator on a segment of its own: the axle speeds would have to go from the
    plant's segment to two others, which one gateway hop cannot do."""
    path = dbc_with_segments(
        tmp_path / "segments.dbc", THREE, {"Estimator": 2, "Gateway": 3, "Recorder": 3}
    )
    with pytest.raises(CatalogueError, match="AxleSpeed1: receivers on vehicle and train"):
        Catalogue.load(path)


def test_a_dbc_without_segments_is_a_clear_error(tmp_path: Path) -> None:
    path = dbc_with_segments(tmp_path / "segments.dbc", '"both"', {n: 0 for n in NODES})
    with pytest.raises(CatalogueError, match="no segments"):
        Catalogue.load(path)
