"""Scenario files: what a bench run sets up, in TOML, so a user adds one without code.

A scenario names a vehicle file and says what the plant really has (initial speed, load,
true wheel radii), which adhesion condition holds where and when, and (added by later
sections) what the driver commands and what the gateway impairs. The built-in scenarios live
in ``bench/scenarios``; any other path works too. Errors name the file and the field.
"""

from __future__ import annotations

import itertools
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


MODES = ("release", "service", "emergency")


@dataclass(frozen=True)
class BrakeStep:
    """From ``at_s`` (after the lead-in) the driver commands ``mode`` at ``demand`` %."""

    at_s: float
    mode: str = "emergency"
    demand: float = 100.0


@dataclass(frozen=True)
class ImpairmentRule:
    """How the gateway treats the frames of one direction and message family.

    ``direction``: ``plant->vehicle``, ``vehicle->plant`` or ``both``; ``messages``: families
    or names (``AxleSpeed``, ``BrakeCylinderPressure3``); empty: every forwarded message.
    Fields left None keep the value of the rules before (the ``[gateway]`` table first).
    """

    direction: str = "both"
    messages: tuple[str, ...] = ()
    latency_s: float | None = None
    jitter_s: float | None = None
    drop: float | None = None
    burst_probability: float | None = None
    burst_length: int | None = None
    duplicate: float | None = None
    reorder: float | None = None
    corrupt: float | None = None


@dataclass(frozen=True)
class GatewaySetup:
    latency_s: float = 0.100
    jitter_s: float = 0.0
    drop: float = 0.0
    burst_probability: float = 0.0
    burst_length: int = 10
    duplicate: float = 0.0
    reorder: float = 0.0
    corrupt: float = 0.0
    #: Gaussian noise sigma per signal, physical units: {"AxleSpeed.Omega": 0.05, ...}
    noise: tuple[tuple[str, float], ...] = (
        ("AxleSpeed.Omega", 0.05),
        ("BrakeCylinderPressure.Pressure", 3.0),
    )
    noise_scale: float = 1.0
    rules: tuple[ImpairmentRule, ...] = ()


@dataclass(frozen=True)
class EstimatorSetup:
    """What the estimator is told; None: the vehicle file's value or the bench's choice."""

    method: str = "paper"
    wheel_radius_m: float | None = None
    pressure_delay: str = "bench"  # "bench" (2 x latency + 0.01), "auto" or seconds


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str = ""
    vehicle: str = "emu_car"
    train: TrainSetup = field(default_factory=TrainSetup)
    adhesion: Condition = Condition("high")
    zones: tuple[Zone, ...] = ()
    brake: tuple[BrakeStep, ...] = (BrakeStep(0.0),)
    lead_in_s: float = 2.0
    max_duration_s: float = 400.0
    gateway: GatewaySetup = field(default_factory=GatewaySetup)
    estimator: EstimatorSetup = field(default_factory=EstimatorSetup)
    wsp: bool = True
    seed: int = 0
    source: str = ""

    @property
    def label(self) -> str:
        """How error messages name this scenario's file: ``scenario C1.toml``."""
        return f"scenario {Path(self.source).name if self.source else self.name}"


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
    driver = root.table("driver")
    lead_in = driver.number("lead_in_s", 2.0, minimum=0.0, maximum=60.0)
    max_duration = driver.number("max_duration_s", 400.0, positive=True, maximum=3600.0)
    driver.finish()
    steps = tuple(_brake_step(t) for t in root.tables("brake")) or (BrakeStep(0.0),)
    if any(b.at_s < a.at_s for a, b in itertools.pairwise(steps)):
        raise ConfigError(f"{root.label}: brake: steps must be in time order (at_s)")
    brake_unit = root.table("brake_unit")
    wsp = brake_unit.boolean("wsp", True)
    brake_unit.finish()
    return Scenario(
        name=root.string("name", default_name),
        description=root.string("description", ""),
        vehicle=root.string("vehicle", "emu_car"),
        train=train,
        adhesion=base,
        zones=zones,
        brake=steps,
        lead_in_s=lead_in,
        max_duration_s=max_duration,
        gateway=parse_gateway(root.table("gateway")),
        estimator=_estimator(root.table("estimator")),
        wsp=wsp,
        seed=root.integer("seed", 0, minimum=0),
        source=source,
    )


def _brake_step(t: Table) -> BrakeStep:
    step = BrakeStep(
        at_s=t.number("at_s", minimum=0.0),
        mode=t.string("mode", "emergency", choices=MODES),
        demand=t.number("demand", 100.0, minimum=0.0, maximum=100.0),
    )
    t.finish()
    return step


def _estimator(t: Table) -> EstimatorSetup:
    delay_raw = t.raw("pressure_delay", "bench")
    if isinstance(delay_raw, str):
        if delay_raw not in ("bench", "auto"):
            raise t.error(
                "pressure_delay", f"must be 'bench', 'auto' or seconds; got {delay_raw!r}"
            )
        delay = delay_raw
    else:
        delay = str(t.number("pressure_delay", minimum=0.0, maximum=2.0))
    setup = EstimatorSetup(
        method=t.string("method", "paper", choices=("paper", "kalman")),
        wheel_radius_m=t.optional_number("wheel_radius_m", minimum=0.2, maximum=0.7),
        pressure_delay=delay,
    )
    t.finish()
    return setup


DIRECTIONS = ("plant->vehicle", "vehicle->plant", "both")
_RULE_FIELDS = ("drop", "burst_probability", "duplicate", "reorder", "corrupt")


def parse_gateway(t: Table) -> GatewaySetup:
    """The ``[gateway]`` table: global knobs, ``[gateway.noise]`` and ``[[gateway.rule]]``."""
    base = GatewaySetup()
    noise_table = t.table("noise")
    if "noise" in t.data:
        noise = tuple((key, noise_table.number(key, minimum=0.0)) for key in noise_table.data)
    else:
        noise = base.noise
    setup = GatewaySetup(
        latency_s=t.number("latency_ms", 100.0, minimum=0.0, maximum=5000.0) / 1e3,
        jitter_s=t.number("jitter_ms", 0.0, minimum=0.0, maximum=1000.0) / 1e3,
        drop=t.number("drop", 0.0, minimum=0.0, maximum=1.0),
        burst_probability=t.number("burst_probability", 0.0, minimum=0.0, maximum=1.0),
        burst_length=t.integer("burst_length", 10, minimum=1, maximum=10000),
        duplicate=t.number("duplicate", 0.0, minimum=0.0, maximum=1.0),
        reorder=t.number("reorder", 0.0, minimum=0.0, maximum=1.0),
        corrupt=t.number("corrupt", 0.0, minimum=0.0, maximum=1.0),
        noise=noise,
        noise_scale=t.number("noise_scale", 1.0, minimum=0.0, maximum=100.0),
        rules=tuple(_rule(r) for r in t.tables("rule")),
    )
    t.finish()
    return setup


def _rule(t: Table) -> ImpairmentRule:
    messages = t.raw("messages", [])
    if isinstance(messages, str):
        messages = [messages]
    if not isinstance(messages, list) or not all(isinstance(m, str) for m in messages):
        raise t.error("messages", "expected a list of message names or families")
    latency = t.optional_number("latency_ms", minimum=0.0, maximum=5000.0)
    jitter = t.optional_number("jitter_ms", minimum=0.0, maximum=1000.0)
    length = t.integer("burst_length", 0, minimum=0) if "burst_length" in t else None
    rule = ImpairmentRule(
        direction=t.string("direction", "both", choices=DIRECTIONS),
        messages=tuple(messages),
        latency_s=None if latency is None else latency / 1e3,
        jitter_s=None if jitter is None else jitter / 1e3,
        burst_length=length or None,
        **{k: t.optional_number(k, minimum=0.0, maximum=1.0) for k in _RULE_FIELDS},
    )
    t.finish()
    return rule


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
