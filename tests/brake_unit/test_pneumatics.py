"""Pneumatics model: ISO 6358 orifice, valves, starting states, air use."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from brake_unit_emulator.calibration import calibrate
from brake_unit_emulator.pneumatics import (
    FILL,
    HOLD,
    LAMINAR_RATIO,
    RHO0,
    RHO_NORMAL,
    VENT,
    PneumaticConfig,
    Pneumatics,
    orifice_flow,
)

AXLES = 4  # the vehicle of the design
CONFIG = calibrate(PneumaticConfig(), AXLES)


def test_orifice_choked_and_subsonic_follow_iso_6358() -> None:
    c, b = 2e-8, 0.3
    p_up = 900e3
    choked = orifice_flow(c, b, p_up, 0.2 * p_up)
    assert choked == pytest.approx(c * RHO0 * p_up)  # psi = 1 below b
    r = 0.7
    expected = c * RHO0 * p_up * math.sqrt(1 - ((r - b) / (1 - b)) ** 2)
    assert orifice_flow(c, b, p_up, r * p_up) == pytest.approx(expected)
    assert orifice_flow(c, b, p_up, p_up) == 0.0
    assert orifice_flow(c, b, 0.7 * p_up, p_up) == pytest.approx(-expected)  # reverses


def test_laminar_end_is_continuous_and_vanishes() -> None:
    c, b, p = 2e-8, 0.3, 500e3
    edge = LAMINAR_RATIO
    below = orifice_flow(c, b, p, (edge - 1e-12) * p)
    above = orifice_flow(c, b, p, (edge + 1e-12) * p)
    assert above == pytest.approx(below, rel=1e-6)
    assert orifice_flow(c, b, p, 0.99999 * p) < 0.01 * below


def test_hold_keeps_pressure_and_vent_reaches_atmosphere() -> None:
    pn = Pneumatics(CONFIG, AXLES)
    for _ in range(3000):
        pn.set_pilot_target(300.0)
        pn.advance(0.001)
    assert pn.cylinder_kpa(0) == pytest.approx(300.0, abs=5.0)
    pn.set_valve(1, HOLD)
    pn.set_valve(2, VENT)
    for _ in range(500):
        pn.set_pilot_target(100.0)
        pn.advance(0.001)
    assert pn.cylinder_kpa(1) == pytest.approx(300.0, abs=5.0)  # held while the rest drops
    assert pn.cylinder_kpa(0) < 200.0
    for _ in range(3000):
        pn.set_pilot_target(100.0)
        pn.advance(0.001)
    assert pn.cylinder_kpa(2) == pytest.approx(0.0, abs=1.0)
    assert pn.asv[0] == FILL


def test_air_drawn_is_air_stored_plus_air_vented() -> None:
    """Mass balance of one application (no refill of the supply from the main pipe)."""
    config = replace(CONFIG, feed_conductance=1e-12)
    pn = Pneumatics(config, AXLES)
    for _ in range(4000):
        pn.set_pilot_target(380.0)
        pn.advance(0.001)
    assert pn.air_drawn_kg == pytest.approx(pn.stored_air_kg() + pn.air_vented_kg, rel=0.01)
    # the supply reservoir lost exactly what was drawn (isothermal ideal gas)
    drop_pa = 1e3 * (config.main_reservoir_kpa - pn.supply_kpa)
    assert pn.air_drawn_kg == pytest.approx(
        drop_pa * 1e-3 * config.supply_volume_l / (287.05 * 293.15), rel=0.01
    )
    # four cylinders of 0.95 l at 380 kPa: roughly 15 normal litres, plus pipes and pilot
    assert 15.0 < pn.air_consumed_nl < 30.0
    assert pn.air_consumed_nl == pytest.approx(1e3 * pn.air_drawn_kg / RHO_NORMAL)


def test_settled_unit_stays_where_it_was_put() -> None:
    """``settle`` sets the air with the pressures: commanded to the same pressure, nothing
    moves and no air is drawn (stale masses would snap the pressures back to zero)."""
    pn = Pneumatics(CONFIG, AXLES)
    pn.settle(380.0)
    assert [pn.cylinder_kpa(i) for i in range(pn.axles)] == pytest.approx([380.0] * 4)
    for _ in range(500):
        pn.set_pilot_target(380.0)
        pn.advance(0.001)
    assert [pn.cylinder_kpa(i) for i in range(pn.axles)] == pytest.approx([380.0] * 4, abs=3.0)
    assert pn.supply_kpa == pytest.approx(CONFIG.main_reservoir_kpa, abs=0.5)
    assert pn.air_consumed_nl < 0.2


def test_one_cylinder_set_low_refills_from_there() -> None:
    """``set_cylinder_kpa`` moves that cylinder's air too: it refills from 100 kPa through
    its open valve (stale air would put it straight back at the relay's pressure)."""
    pn = Pneumatics(CONFIG, AXLES)
    pn.settle(300.0)
    pn.set_cylinder_kpa(0, 100.0)
    assert pn.cylinder_kpa(0) == pytest.approx(100.0)
    pn.set_pilot_target(300.0)
    pn.advance(0.004)
    assert 100.0 < pn.cylinder_kpa(0) < 150.0
    assert pn.cylinder_kpa(1) == pytest.approx(300.0, abs=3.0)
    for _ in range(2000):
        pn.set_pilot_target(300.0)
        pn.advance(0.001)
    # within the EP hysteresis (2 kPa) plus the relay's dead band (3 kPa)
    assert pn.cylinder_kpa(0) == pytest.approx(300.0, abs=5.0)


def test_the_kernels_read_each_setting_by_its_name() -> None:
    """Each ``C_`` index of the pneumatics' configuration vector is its field's place in
    CONFIG_FIELDS, and every name there is a field of PneumaticConfig."""
    from dataclasses import fields

    from brake_unit_emulator import pneumatics

    names = {f.name for f in fields(pneumatics.PneumaticConfig)}
    assert set(pneumatics.CONFIG_FIELDS) <= names
    indices = sorted(value for key, value in vars(pneumatics).items() if key.startswith("C_"))
    assert indices == list(range(len(pneumatics.CONFIG_FIELDS)))
    assert pneumatics.CONFIG_FIELDS[pneumatics.C_ASV_DELAY] == "asv_delay_s"
    assert pneumatics.CONFIG_FIELDS[pneumatics.C_MAIN] == "main_reservoir_kpa"
