"""Brake control unit: load weighing, the documented transition table, latching, limits."""

from __future__ import annotations

import pytest

from bench.vehicle import load_vehicle
from brake_unit_emulator.bcu import BcuConfig, BcuState, BrakeControlUnit, Command, Mode

VEHICLE = load_vehicle()
FULL, EMPTY = VEHICLE.mass_full_kg, VEHICLE.mass_empty_kg


def bcu(**changes) -> BrakeControlUnit:
    brake = VEHICLE.brake
    config = BcuConfig(
        axles=4,
        newton_per_kpa=brake.newton_per_kpa,
        nominal_pad_friction=brake.nominal_pad_friction,
        max_pressure_kpa=brake.max_pressure_kpa,
        full_mass_kg=FULL,
        **changes,
    )
    return BrakeControlUnit(config)


def cmd(mode: Mode, demand: float = 100.0, mass: float = FULL) -> Command:
    return Command(mode, demand, mass)


def settle(unit: BrakeControlUnit, command, standstill=False, t0=0.0, seconds=3.0) -> float:
    t = t0
    while t < t0 + seconds:
        unit.update(t, command, standstill)
        t += 0.01
    return t


def test_emergency_pressure_from_the_brake_force_chain() -> None:
    unit = bcu()
    unit.update(0.0, cmd(Mode.EMERGENCY), False)
    # a M / (n K phi_nom): design.md says 380 kPa gives about 1.2 m/s^2 at full load
    expected = 1.2 * FULL / 4 / (VEHICLE.brake.newton_per_kpa * 0.35)
    assert unit.target_kpa == pytest.approx(expected)
    assert 370 < unit.target_kpa < 390


def test_load_weighing_full_vs_empty_in_mass_ratio() -> None:
    full, empty = bcu(), bcu()
    full.update(0.0, cmd(Mode.EMERGENCY, mass=FULL), False)
    empty.update(0.0, cmd(Mode.EMERGENCY, mass=EMPTY), False)
    assert empty.target_kpa / full.target_kpa == pytest.approx(EMPTY / FULL)


def test_pressure_ceiling() -> None:
    unit = bcu()
    unit.update(0.0, cmd(Mode.EMERGENCY, mass=100000.0), False)  # would need 590 kPa
    assert unit.target_kpa == pytest.approx(VEHICLE.brake.max_pressure_kpa)


def test_service_demand_is_jerk_limited_and_proportional() -> None:
    unit = bcu()
    unit.update(0.0, cmd(Mode.SERVICE, 50.0), False)
    assert unit.state == BcuState.SERVICE
    unit.update(0.1, cmd(Mode.SERVICE, 50.0), False)
    per_decel = unit.pressure_for(1.0, FULL)
    assert unit.target_kpa == pytest.approx(0.75 * per_decel * 0.1)  # 0.75 m/s^3 for 0.1 s
    settle(unit, cmd(Mode.SERVICE, 50.0), t0=0.1)
    assert unit.target_kpa == pytest.approx(unit.pressure_for(0.4, FULL))  # 50 % of 0.8


def test_transition_table() -> None:
    u = bcu()
    assert u.state == BcuState.INIT
    u.update(0.0, cmd(Mode.RELEASE), False)
    assert u.state == BcuState.RELEASE  # INIT -> cmd's state
    u.update(0.1, cmd(Mode.SERVICE, 30.0), False)
    assert u.state == BcuState.SERVICE  # RELEASE -> SERVICE
    u.update(0.2, cmd(Mode.SERVICE, 0.0), False)
    assert u.state == BcuState.RELEASE  # demand 0 releases
    u.update(0.3, cmd(Mode.SERVICE, 30.0), False)
    u.update(0.4, cmd(Mode.RELEASE), False)
    assert u.state == BcuState.RELEASE  # SERVICE -> RELEASE
    u.update(0.5, cmd(Mode.EMERGENCY), False)
    assert u.state == BcuState.EMERGENCY  # RELEASE -> EMERGENCY
    u.update(0.6, cmd(Mode.RELEASE), False)
    assert u.state == BcuState.EMERGENCY  # latched while moving
    u.update(0.7, cmd(Mode.SERVICE, 20.0), True)
    assert u.state == BcuState.SERVICE  # released at standstill, to the commanded state
    u.update(0.8, cmd(Mode.EMERGENCY), False)
    u.update(0.9, cmd(Mode.RELEASE), True)
    assert u.state == BcuState.RELEASE
    assert [(a, b) for _, a, b in u.transitions][:2] == [
        (BcuState.INIT, BcuState.RELEASE),
        (BcuState.RELEASE, BcuState.SERVICE),
    ]


def test_lost_command_goes_failsafe_and_latches() -> None:
    u = bcu()
    u.update(0.0, cmd(Mode.RELEASE), False)
    u.update(0.05, None, False)
    assert u.state == BcuState.RELEASE  # within the timeout
    u.update(0.11, None, False)
    assert u.state == BcuState.FAILSAFE
    assert u.target_kpa == pytest.approx(u.pressure_for(1.2, FULL))
    assert u.failsafe_events == 1
    u.update(0.2, cmd(Mode.RELEASE), False)
    assert u.state == BcuState.FAILSAFE  # commands back, but still moving: latched
    u.update(0.3, cmd(Mode.RELEASE), True)
    assert u.state == BcuState.RELEASE and u.target_kpa == 0.0
    u.update(0.4, None, False)
    u.update(0.6, None, False)
    u.update(0.7, cmd(Mode.EMERGENCY), False)
    assert u.state == BcuState.EMERGENCY  # FAILSAFE -> EMERGENCY


def test_startup_keeps_released_until_its_timeout() -> None:
    u = bcu(startup_timeout_s=2.0)
    u.update(0.0, None, False)
    u.update(1.9, None, False)
    assert u.state == BcuState.INIT and u.target_kpa == 0.0
    u.update(2.1, None, False)
    assert u.state == BcuState.FAILSAFE


def test_last_valid_mass_is_kept_and_full_mass_assumed_without_any() -> None:
    u = bcu()
    u.update(0.0, cmd(Mode.SERVICE, 100.0, mass=EMPTY), False)
    u.update(0.05, None, False)  # briefly missing: keep the service level and the mass
    assert u.mass_kg == EMPTY and u.state == BcuState.SERVICE
    fresh = bcu(startup_timeout_s=0.0)
    fresh.update(0.0, None, False)
    fresh.update(0.01, None, False)
    assert fresh.state == BcuState.FAILSAFE
    assert fresh.target_kpa == pytest.approx(fresh.pressure_for(1.2, FULL))


def test_the_kernels_read_each_setting_by_its_name() -> None:
    """The configuration vector holds every field where its index constant says (each set
    to a value of its own here), and a field the kernels are not told of is refused."""
    from dataclasses import dataclass, fields, replace

    from brake_unit_emulator import bcu

    base = BcuConfig(axles=4, newton_per_kpa=1.0, nominal_pad_friction=1.0,
                     max_pressure_kpa=1.0, full_mass_kg=1.0)  # fmt: skip
    config = replace(base, **{f.name: 10.0 + k for k, f in enumerate(fields(BcuConfig))})
    vector = bcu.config_vector(config)
    indices = {
        "axles": bcu.K_AXLES, "newton_per_kpa": bcu.K_NEWTON_PER_KPA,
        "nominal_pad_friction": bcu.K_PAD_FRICTION, "max_pressure_kpa": bcu.K_MAX_PRESSURE,
        "full_mass_kg": bcu.K_FULL_MASS, "emergency_decel": bcu.K_EMERGENCY_DECEL,
        "service_decel_max": bcu.K_SERVICE_DECEL_MAX, "service_jerk": bcu.K_SERVICE_JERK,
        "command_timeout_s": bcu.K_COMMAND_TIMEOUT, "startup_timeout_s": bcu.K_STARTUP_TIMEOUT,
    }  # fmt: skip
    assert set(indices) == {f.name for f in fields(BcuConfig)}
    for name, index in indices.items():
        assert vector[index] == getattr(config, name), name

    @dataclass(frozen=True)
    class Wider(BcuConfig):
        release_rate: float = 1.0

    with pytest.raises(TypeError, match="release_rate"):
        bcu.config_vector(Wider(axles=4, newton_per_kpa=1.0, nominal_pad_friction=1.0,
                                max_pressure_kpa=1.0, full_mass_kg=1.0))  # fmt: skip
