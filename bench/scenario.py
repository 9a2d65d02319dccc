"""Scenario files: what a bench run sets up, in TOML, so a user adds one without code.

A scenario names a vehicle file and says what the plant really has (initial speed, load,
true wheel radii), which adhesion condition holds where and when, and (added by later
sections) what the driver commands and what the gateway impairs. The built-in scenarios live
in ``bench/scenarios``; any other path works too. Errors name the file and the field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from bench.config import ConfigError, Table, load_toml

SCENARIOS_DIR = Path(__file__).resolve().parent / "scenarios"
POLACH_KEYS = ("kA", "kS", "mu0", "A", "B")


@dataclass(frozen=True)
class Condition:
    """An adhesion condition: a built-in name (``low``, ``high``, ``dry``, ``wet``) or the
    five Polach parameters given inline."""

    name: str
    params: tuple[float, float, float, float, float] | None = None


@dataclass(frozen=True)
class Zone:
    condition: Condition
    from_m: float = -math.inf
    to_m: float = math.inf
    after_s: float = -math.inf
    until_s: float = math.inf


@dataclass(frozen=True)
class TrainSetup:
    initial_speed_kmh: float = 250.0
    load: str | float = "full"
    #: What the plant really has, per axle (None: the vehicle file's radius).
    wheel_radius_m: tuple[float, ...] | None = None
    cruise_until_braking: bool = True
    sensor_noise_rad_s: float = 0.0


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str = ""
    vehicle: str = "emu_car"
    train: TrainSetup = field(default_factory=TrainSetup)
    adhesion: Condition = Condition("high")
    zones: tuple[Zone, ...] = ()
    seed: int = 0
    source: str = ""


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
    root = load_toml(path, "scenario")
    scenario = parse_scenario(root, default_name=path.stem, source=str(path))
    root.finish()
    return scenario


def parse_scenario(root: Table, default_name: str, source: str = "") -> Scenario:
    train = _train(root.table("train"))
    adhesion_table = root.table("adhesion")
    base = _condition(adhesion_table, "condition", default="high")
    zones = tuple(_zone(t) for t in adhesion_table.tables("zone"))
    adhesion_table.finish()
    return Scenario(
        name=root.string("name", default_name),
        description=root.string("description", ""),
        vehicle=root.string("vehicle", "emu_car"),
        train=train,
        adhesion=base,
        zones=zones,
        seed=root.integer("seed", 0, minimum=0),
        source=source,
    )


def _train(t: Table) -> TrainSetup:
    load_raw = t.raw("load", "full")
    if isinstance(load_raw, str):
        if load_raw not in ("full", "empty"):
            raise t.error("load", f"must be 'full', 'empty' or a mass in kg; got {load_raw!r}")
        load: str | float = load_raw
    else:
        load = t.number("load", minimum=1000.0, maximum=200000.0)
    radii_raw = t.raw("wheel_radius_m")
    radii: tuple[float, ...] | None = None
    if radii_raw is not None:
        values = radii_raw if isinstance(radii_raw, list) else [radii_raw]
        if not values or not all(
            isinstance(r, int | float) and not isinstance(r, bool) and 0.2 <= r <= 0.7
            for r in values
        ):
            raise t.error(
                "wheel_radius_m", f"expected radii in m between 0.2 and 0.7, got {radii_raw!r}"
            )
        radii = tuple(float(r) for r in values)
    setup = TrainSetup(
        initial_speed_kmh=t.number("initial_speed_kmh", 250.0, minimum=0.0, maximum=400.0),
        load=load,
        wheel_radius_m=radii,
        cruise_until_braking=t.boolean("cruise_until_braking", True),
        sensor_noise_rad_s=t.number("sensor_noise_rad_s", 0.0, minimum=0.0, maximum=10.0),
    )
    t.finish()
    return setup


def _condition(t: Table, key: str, default: str | None = None) -> Condition:
    raw = t.raw(key, default)
    if isinstance(raw, str):
        return Condition(raw)
    if isinstance(raw, dict):
        sub = t.table(key)
        values = tuple(sub.number(k, positive=(k != "A"), minimum=0.0) for k in POLACH_KEYS)
        sub.finish()
        if not values[3] < 1.0:
            raise sub.error("A", f"must be below 1, got {values[3]:g}")
        return Condition("custom", values)  # type: ignore[arg-type]
    if raw is None:
        raise t.error(key, "missing")
    raise t.error(key, f"expected a condition name or a table of {', '.join(POLACH_KEYS)}")


def _zone(t: Table) -> Zone:
    zone = Zone(
        condition=_condition(t, "condition"),
        from_m=t.number("from_m", -math.inf, minimum=0.0) if "from_m" in t else -math.inf,
        to_m=t.number("to_m", minimum=0.0) if "to_m" in t else math.inf,
        after_s=t.number("after_s", minimum=0.0) if "after_s" in t else -math.inf,
        until_s=t.number("until_s", minimum=0.0) if "until_s" in t else math.inf,
    )
    for key in ("from_m", "to_m", "after_s", "until_s"):
        t.raw(key)
    if zone.from_m >= zone.to_m or zone.after_s >= zone.until_s:
        raise ConfigError(f"{t.label}: {t.prefix.rstrip('.')}: empty zone (start >= end)")
    t.finish()
    return zone
