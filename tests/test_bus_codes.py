"""The cores' own enums map onto the DBC's VAL_ tables, by name, and bad maps fail early."""

from __future__ import annotations

import enum

import pytest

from bench.codec import Catalogue, CatalogueError
from bench.codec.catalogue import decode_map, encode_map
from bench.runtime import NodeState
from bench.scenario import MODES
from brake_unit_emulator.bcu import BcuState, Mode
from brake_unit_emulator.pneumatics import Valve
from estimator_node.node import METHODS, method_code
from plant.sensor import SensorStatus

#: (core enum, message family, signal, members never published) for what the cores put on
#: the bus, and (core enum, family, signal) for what they read from it
PUBLISHED = [
    (SensorStatus, "AxleSpeed", "SensorStatus", ()),
    (Valve, "BrakeCylinderPressure", "ValveState", ()),
    (BcuState, "BrakeControlState", "FsmState", (BcuState.INIT,)),
]
READ = [(Mode, "BrakeCommand", "Mode")]


def _status_messages(catalogue: Catalogue) -> list[str]:
    return [m.name for m in catalogue if catalogue.status_message(m.sender) is m]


@pytest.mark.parametrize(("core", "family", "signal", "unpublished"), PUBLISHED)
def test_published_core_enums_map_onto_their_val_table(
    catalogue: Catalogue, core, family: str, signal: str, unpublished
) -> None:
    codes = encode_map(catalogue.choices(family, signal), core, unpublished=unpublished)
    assert set(codes) == set(core) - set(unpublished)
    assert len(set(codes.values())) == len(codes)  # distinct members, distinct codes
    assert all(type(code) is int for code in codes.values())  # plain ints: nodes pickle


@pytest.mark.parametrize(("core", "family", "signal"), READ)
def test_read_core_enums_translate_every_code(catalogue, core, family, signal) -> None:
    bus = catalogue.choices(family, signal)
    members = decode_map(bus, core)
    assert set(members) == {int(code) for code in bus} and set(members.values()) == set(core)


def test_node_state_maps_onto_every_heartbeat(catalogue: Catalogue) -> None:
    names = _status_messages(catalogue)
    assert len(names) == 5
    for name in names:
        assert set(encode_map(catalogue.choices(name, "State"), NodeState)) == set(NodeState)


def test_names_the_bench_uses_for_codes_are_in_the_tables(catalogue: Catalogue) -> None:
    for method in METHODS:
        method_code(catalogue, method)
    for mode in MODES:
        catalogue.code("BrakeCommand", "Mode", mode.upper())
    catalogue.code("AxleSpeed", "SensorStatus", "FAULT")


@pytest.mark.parametrize(
    "core", [SensorStatus, Valve, BcuState, Mode, NodeState], ids=lambda c: c.__name__
)
def test_core_enums_are_not_integers(core: type[enum.Enum]) -> None:
    """A core member cannot go on the bus by accident: it is no number."""
    assert not issubclass(core, int)
    with pytest.raises(TypeError):
        float(next(iter(core)))


class _Lamp(enum.Enum):
    OFF = enum.auto()
    ON = enum.auto()
    BLINKING = enum.auto()


def test_maps_name_what_is_missing() -> None:
    bus = enum.IntEnum("Panel.Lamp", {"OFF": 0, "ON": 1})
    with pytest.raises(CatalogueError, match=r"Panel\.Lamp has no VAL_ entry for _Lamp BLINKING"):
        encode_map(bus, _Lamp)
    assert encode_map(bus, _Lamp, unpublished=(_Lamp.BLINKING,)) == {_Lamp.OFF: 0, _Lamp.ON: 1}
    wider = enum.IntEnum("Panel.Lamp", {"OFF": 0, "ON": 1, "BLINKING": 2, "BROKEN": 3})
    assert encode_map(wider, _Lamp)[_Lamp.BLINKING] == 2  # extra entries: fine to send
    with pytest.raises(CatalogueError, match="_Lamp has no member for VAL_ entry BROKEN"):
        decode_map(wider, _Lamp)  # but a code that could arrive must translate
