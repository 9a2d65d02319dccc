"""Scenario files: what a bench run sets up, in TOML, so a user adds one without code.

A scenario names a vehicle file and says what the plant really has (initial speed, load,
true wheel radii), which adhesion condition holds where and when, what the driver commands,
what the gateway impairs (its schema lives with the gateway) and what the estimator is
told. The built-in scenarios live in ``bench/scenarios``; any other path works too. Each
field's default and range are stated once, on the dataclasses below; errors name the file
and the field.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench.config import ConfigError, Table, load_toml, read, setting
from bench.gateway.setup import GatewaySetup, ImpairmentRule
from bench.vehicle import DEFAULT_VEHICLE, WHEEL_RADIUS_M

__all__ = [
    "BrakeStep",
    "Condition",
    "EstimatorSetup",
    "GatewaySetup",
    "ImpairmentRule",
    "Scenario",
    "TrainSetup",
    "Zone",
    "ZoneBounds",
    "builtin_scenarios",
    "load_scenario",
    "scenario_path",
]

SCENARIOS_DIR = Path(__file__).resolve().parent / "scenarios"
MODES = ("release", "service", "emergency")


@dataclass(frozen=True)
class PolachTable:
    """The five Polach parameters of a condition given inline instead of by name."""

    kA: float = setting(positive=True)
    kS: float = setting(positive=True)
    mu0: float = setting(positive=True)
    A: float = setting(minimum=0.0, below=1.0)
    B: float = setting(positive=True)


POLACH_KEYS = tuple(f.name for f in dataclasses.fields(PolachTable))


@dataclass(frozen=True)
class Condition:
    """An adhesion condition: a built-in name (``low``, ``high``, ``dry``, ``wet``) or the
    five Polach parameters given inline."""

    name: str
    params: tuple[float, float, float, float, float] | None = None


def _read_condition(t: Table, key: str, default: Condition | Any) -> Condition:
    """A condition's name, or an inline table of :class:`PolachTable`."""
    raw = t.raw(key)
    if raw is None:
        if isinstance(default, Condition):
            return default
        raise t.error(key, "missing")
    if isinstance(raw, str):
        return Condition(raw)
    if isinstance(raw, dict):
        return Condition("custom", dataclasses.astuple(read(PolachTable, t.table(key))))
    raise t.error(key, f"expected a condition name or a table of {', '.join(POLACH_KEYS)}")


@dataclass(frozen=True)
class ZoneBounds:
    """Where and when a zone holds: ``[from_m, to_m)`` and ``[after_s, until_s)``, counted
    from the brake application; a bound left out is open."""

    from_m: float = setting(-math.inf, minimum=0.0)
    to_m: float = setting(math.inf, minimum=0.0)
    after_s: float = setting(-math.inf, minimum=0.0)
    until_s: float = setting(math.inf, minimum=0.0)

    def contains(self, distance: float, elapsed: float) -> bool:
        return self.from_m <= distance < self.to_m and self.after_s <= elapsed < self.until_s

    def conflict(self) -> tuple[str, str] | None:
        if self.from_m >= self.to_m or self.after_s >= self.until_s:
            return "", "empty zone (start >= end)"
        return None


@dataclass(frozen=True)
class Zone(ZoneBounds):
    """A ``[[adhesion.zone]]``: the condition that holds within its bounds."""

    condition: Condition = setting(parse=_read_condition, kw_only=True)


@dataclass(frozen=True)
class TrainSetup:
    initial_speed_kmh: float = setting(250.0, minimum=0.0, maximum=400.0)
    load: str | float = setting(
        "full",
        choices=("full", "empty"),
        number_means="a mass in kg",
        minimum=1000.0,
        maximum=200000.0,
    )
    #: What the plant really has, per axle (None: the vehicle file's radius).
    wheel_radius_m: tuple[float, ...] | None = setting(None, rule=WHEEL_RADIUS_M)
    cruise_until_braking: bool = setting(True)
    sensor_noise_rad_s: float = setting(0.0, minimum=0.0, maximum=10.0)


@dataclass(frozen=True)
class BrakeStep:
    """From ``at_s`` (after the lead-in) the driver commands ``mode`` at ``demand`` %."""

    at_s: float = setting(minimum=0.0)
    mode: str = setting("emergency", choices=MODES)
    demand: float = setting(100.0, minimum=0.0, maximum=100.0)


@dataclass(frozen=True)
class EstimatorSetup:
    """What the estimator is told; None: the vehicle file's value or the bench's choice."""

    method: str = setting("paper", choices=("paper", "kalman", "fixed-lag"))
    #: fixed-lag only: the published lag, s (None: the method's default, 0.1 s)
    lag_s: float | None = setting(None, positive=True, maximum=0.255)
    wheel_radius_m: float | None = setting(None, rule=WHEEL_RADIUS_M)
    #: "bench" (2 x latency + 0.01), "auto" (estimated from the data) or seconds, as text
    pressure_delay: str = setting(
        "bench", choices=("bench", "auto"), number_means="seconds", minimum=0.0, maximum=2.0
    )


@dataclass(frozen=True)
class Scenario:
    name: str = setting()  # default: the file's stem
    description: str = setting("")
    vehicle: str = setting(DEFAULT_VEHICLE)
    train: TrainSetup = setting(default_factory=TrainSetup)
    adhesion: Condition = setting(
        Condition("high"), key="adhesion.condition", parse=_read_condition
    )
    zones: tuple[Zone, ...] = setting((), key="adhesion.zone")
    brake: tuple[BrakeStep, ...] = setting((BrakeStep(0.0),))
    lead_in_s: float = setting(2.0, key="driver.lead_in_s", minimum=0.0, maximum=60.0)
    max_duration_s: float = setting(
        400.0, key="driver.max_duration_s", positive=True, maximum=3600.0
    )
    gateway: GatewaySetup = setting(default_factory=GatewaySetup)
    estimator: EstimatorSetup = setting(default_factory=EstimatorSetup)
    #: wheel-slide protection of the brake unit, by the brake unit's names (checked by
    #: bench.rig.hosts.check_plan): adaptive (default), classic or off
    wsp: str = setting("adaptive", key="brake_unit.wsp")
    seed: int = setting(0, minimum=0)
    source: str = ""  # the file it was read from

    @property
    def label(self) -> str:
        """How error messages name this scenario's file: ``scenario C1.toml``."""
        return f"scenario {Path(self.source).name if self.source else self.name}"

    def conflict(self) -> tuple[str, str] | None:
        if any(b.at_s < a.at_s for a, b in itertools.pairwise(self.brake)):
            return "brake", "steps must be in time order (at_s)"
        return None


def scenario_path(name_or_path: str | Path) -> Path:
    """A built-in scenario name (``C1``) or a path to a TOML file."""
    candidate = Path(name_or_path)
    if candidate.suffix == ".toml" or candidate.exists():
        return candidate
    return SCENARIOS_DIR / f"{name_or_path}.toml"


def builtin_scenarios() -> list[Path]:
    return sorted(SCENARIOS_DIR.glob("*.toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Read and check a scenario; any problem is a :class:`ConfigError` naming the field."""
    path = scenario_path(name_or_path)
    if not path.exists() and path.parent == SCENARIOS_DIR:
        known = ", ".join(p.stem for p in builtin_scenarios())
        raise ConfigError(f"no built-in scenario {str(name_or_path)!r} (known: {known})")
    return read(Scenario, load_toml(path, "scenario"), name=path.stem, source=str(path))
