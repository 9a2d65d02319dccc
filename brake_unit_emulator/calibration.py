"""Start-up calibration of the pneumatics: seat sizes from the configured response times.

The requirements of a unit are its response times, not its seat conductances, so the
configuration states the times (emergency fill to 90 %, release below 10 kPa, anti-slip
vent to 10 % and refill to 90 %, all at ``calibration_pressure_kpa``) and :func:`calibrate`
sizes the relay and anti-slip valve seats to meet them by measuring step responses of the
model. The measurements drive :class:`~brake_unit_emulator.pneumatics.Pneumatics` through its
public interface only, on a unit of the vehicle's axle count: one relay valve feeds every
cylinder, so a unit of two cylinders fills faster than one of four through the same seat. The
result is cached per configuration and axle count (a calibration takes seconds).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import replace

from brake_unit_emulator.pneumatics import VENT, PneumaticConfig, Pneumatics


def _time_to(pn: Pneumatics, condition: Callable[[Pneumatics], bool], limit: float) -> float:
    """Advance in the unit's own steps until ``condition``; the time it took."""
    step = pn.substep
    t = 0.0

    while t < limit:
        pn.advance(step)
        t += step
        if condition(pn):
            return t
    return math.inf


def measure_fill_time_90(config: PneumaticConfig, axles: int, target: float | None = None) -> float:
    """Emergency application from released: time for every cylinder to reach 90 % of target."""
    target = config.calibration_pressure_kpa if target is None else target
    pn = Pneumatics(config, axles)
    pn.set_pilot_target(target)

    def reached(p: Pneumatics) -> bool:
        p.set_pilot_target(target)
        return min(p.cylinder_kpa(i) for i in range(p.axles)) >= 0.9 * target

    return _time_to(pn, reached, 10.0)


def measure_dead_time(config: PneumaticConfig, axles: int, target: float | None = None) -> float:
    """Emergency application: time for the cylinders to reach 10 % of target."""
    target = config.calibration_pressure_kpa if target is None else target
    pn = Pneumatics(config, axles)

    def reached(p: Pneumatics) -> bool:
        p.set_pilot_target(target)
        return min(p.cylinder_kpa(i) for i in range(p.axles)) >= 0.1 * target

    return _time_to(pn, reached, 10.0)


def _settled(config: PneumaticConfig, axles: int) -> Pneumatics:
    """A unit at rest at the calibration pressure: pilot, relay output and cylinders."""
    pn = Pneumatics(config, axles)
    pn.settle(config.calibration_pressure_kpa)
    return pn


def measure_release_time(config: PneumaticConfig, axles: int) -> float:
    """From settled at the calibration pressure: time until every cylinder is below 10 kPa."""
    pn = _settled(config, axles)

    def released(p: Pneumatics) -> bool:
        p.set_pilot_target(0.0)
        return max(p.cylinder_kpa(i) for i in range(p.axles)) < 10.0

    return _time_to(pn, released, 20.0)


def measure_asv_vent_time(config: PneumaticConfig, axles: int) -> float:
    """Anti-slip valve of one axle to VENT from settled: time to fall below 10 % of target."""
    pn = _settled(config, axles)
    target = config.calibration_pressure_kpa
    pn.set_valve(0, VENT)

    def vented(p: Pneumatics) -> bool:
        p.set_pilot_target(target)
        return p.cylinder_kpa(0) < 0.1 * target

    return _time_to(pn, vented, 10.0)


def measure_asv_refill_time(config: PneumaticConfig, axles: int) -> float:
    """One cylinder vented to atmosphere, its anti-slip valve back to FILL: time to 90 %."""
    pn = _settled(config, axles)
    target = config.calibration_pressure_kpa
    pn.set_cylinder_kpa(0, 0.0)

    def refilled(p: Pneumatics) -> bool:
        p.set_pilot_target(target)
        return p.cylinder_kpa(0) >= 0.9 * target

    return _time_to(pn, refilled, 10.0)


def _solve(
    config: PneumaticConfig,
    axles: int,
    field: str,
    measure: Callable[[PneumaticConfig, int], float],
    wanted: float,
) -> PneumaticConfig:
    """Bisect ``field`` (a conductance, log scale) until ``measure`` gives ``wanted`` (1 %)."""
    start = getattr(config, field)
    low, high = start / 8.0, start * 8.0
    best = config
    for _ in range(24):
        mid = math.sqrt(low * high)
        best = replace(config, **{field: mid})
        got = measure(best, axles)
        if abs(got - wanted) <= 0.01 * wanted:
            return best
        if got > wanted:  # too slow: a bigger seat
            low = mid
        else:
            high = mid
    raise ValueError(
        f"pneumatics: cannot meet {wanted:g} s by sizing {field} (reached {got:g} s); "
        "the other components limit the response"
    )


@functools.lru_cache(maxsize=16)
def calibrate(config: PneumaticConfig, axles: int) -> PneumaticConfig:
    """Size the seats of a unit of ``axles`` cylinders for the configured response times
    (cached per configuration and axle count).

    Anti-slip vent seat for the vent time, relay supply seat for the emergency fill time,
    anti-slip fill seat for the refill time (these two interact: two rounds), relay exhaust
    seat for the release time.
    """
    if axles < 1:
        raise ValueError(f"a brake unit has at least one cylinder, not {axles}")
    vent, fill, refill, release = (
        measure_asv_vent_time,
        measure_fill_time_90,
        measure_asv_refill_time,
        measure_release_time,
    )
    c = _solve(config, axles, "asv_vent_conductance", vent, config.asv_vent_time_s)
    for _ in range(2):
        c = _solve(c, axles, "relay_supply_conductance", fill, c.fill_time_90_s)
        c = _solve(c, axles, "asv_fill_conductance", refill, c.asv_refill_time_s)
    return _solve(c, axles, "relay_exhaust_conductance", release, c.release_time_s)
