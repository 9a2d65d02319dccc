"""Calibration: the sized seats give the documented response times, through the public API."""

from __future__ import annotations

import ast
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import pytest

import brake_unit_emulator.calibration as calibration
from brake_unit_emulator.calibration import calibrate, measure_dead_time, measure_fill_time_90
from brake_unit_emulator.pneumatics import FILL, VENT, PneumaticConfig, Pneumatics

AXLES = 4  # the vehicle of the design
CONFIG = calibrate(PneumaticConfig(), AXLES)
STEP = 0.001  # not the calibration's own 2 ms step: an independent measurement


def time_until(pn: Pneumatics, pilot_kpa: float, done: Callable[[Pneumatics], bool]) -> float:
    """Drive the unit like its node does (pilot target, then advance) until ``done``."""
    for k in range(1, 20_001):
        pn.set_pilot_target(pilot_kpa)
        pn.advance(STEP)
        if done(pn):
            return k * STEP
    raise AssertionError("not reached in 20 s")


def cylinders(pn: Pneumatics) -> list[float]:
    return [pn.cylinder_kpa(i) for i in range(pn.axles)]


@pytest.mark.parametrize("axles", [AXLES, 2, 8])
def test_calibrated_unit_meets_the_documented_response_times(axles: int) -> None:
    """The README's figures at 380 kPa, from states the unit reaches by itself: 90 % of an
    emergency application in 1.0 s, anti-slip vent to 10 % in 0.25 s, refill to 90 % in
    0.5 s, release below 10 kPa in 2.5 s; on a unit of any number of cylinders."""
    pn = Pneumatics(calibrate(PneumaticConfig(), axles), axles)
    assert time_until(pn, 380.0, lambda p: min(cylinders(p)) >= 342.0) == pytest.approx(
        1.0, rel=0.05
    )
    time_until(pn, 380.0, lambda p: p.t >= 5.0)  # settle
    pn.set_valve(0, VENT)
    assert time_until(pn, 380.0, lambda p: p.cylinder_kpa(0) < 38.0) == pytest.approx(
        0.25, rel=0.05
    )
    time_until(pn, 380.0, lambda p: p.cylinder_kpa(0) < 0.5)
    pn.set_valve(0, FILL)
    assert time_until(pn, 380.0, lambda p: p.cylinder_kpa(0) >= 342.0) == pytest.approx(
        0.5, rel=0.05
    )
    time_until(pn, 380.0, lambda p: p.t >= 12.0)  # settle again
    assert time_until(pn, 0.0, lambda p: max(cylinders(p)) < 10.0) == pytest.approx(2.5, rel=0.05)


def test_the_seats_are_sized_for_the_units_cylinders() -> None:
    """One relay valve feeds every cylinder: a unit of two fills faster than one of four
    through the same seat, so its seat comes out smaller. Seats sized for four on a unit of
    two would miss the fill time by far more than the calibration's 1 %."""
    two = calibrate(PneumaticConfig(), 2)
    assert two.relay_supply_conductance < 0.8 * CONFIG.relay_supply_conductance
    assert measure_fill_time_90(CONFIG, 2) < 0.9 * measure_fill_time_90(two, 2)


def test_a_unit_without_cylinders_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match="at least one cylinder"):
        calibrate(PneumaticConfig(), 0)


def test_emergency_dead_time_comes_out_near_design() -> None:
    assert 0.2 <= measure_dead_time(CONFIG, AXLES) <= 0.4  # design: about 0.3 s


def test_calibration_follows_a_different_requirement() -> None:
    slower = calibrate(replace(PneumaticConfig(), fill_time_90_s=1.5), AXLES)
    assert measure_fill_time_90(slower, AXLES) == pytest.approx(1.5, rel=0.10)
    assert slower.relay_supply_conductance < CONFIG.relay_supply_conductance


def test_impossible_requirement_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match="cannot meet"):
        calibrate(replace(PneumaticConfig(), release_time_s=0.05), AXLES)


def test_calibration_uses_only_the_models_public_api() -> None:
    """No private attribute read or written, and no attribute of the model assigned: the
    calibration sets starting states through ``settle`` and ``set_cylinder_kpa``."""
    tree = ast.parse(Path(calibration.__file__).read_text())
    private = [
        node.attr
        for node in ast.walk(tree)
        if isinstance(node, ast.Attribute)
        and node.attr.startswith("_")
        and not node.attr.startswith("__")
    ]
    writes = [
        ast.unparse(node)
        for node in ast.walk(tree)
        if isinstance(node, (ast.Attribute, ast.Subscript)) and isinstance(node.ctx, ast.Store)
    ]
    assert private == []
    assert writes == []
