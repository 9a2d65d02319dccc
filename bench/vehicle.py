"""The vehicle description shared by the plant, the brake unit and the estimator.

One file (``bench/vehicles/emu_car.toml`` by default) holds every vehicle fact: masses,
wheelsets, the brake-force chain of the seed paper's eq. (2) with its pad friction law,
running resistance, wheel-rail contact, and the speed sensor. The pure cores do not import
this module; their node adapters pass them the numbers and laws they need from here.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path

from bench.config import Rule, load_toml, read, setting
from bench.laws import davis_force, pad_friction, tread_force

GRAVITY = 9.81
VEHICLES_DIR = Path(__file__).resolve().parent / "vehicles"
DEFAULT_VEHICLE = "emu_car"


#: A wheel's rolling radius, m: new to fully worn and then some.
WHEEL_RADIUS_M = Rule(minimum=0.2, maximum=0.7)


@dataclass(frozen=True)
class PadFriction:
    """phi_K(v, v0) = phi_a (v + v_a) / (k_a v + v_a) + c0 (v_r - v0), speeds in km/h."""

    phi_a: float = setting(positive=True, maximum=1.0)
    v_a_kmh: float = setting(positive=True)
    k_a: float = setting(positive=True)
    c0_per_kmh: float = setting(minimum=0.0)
    v_r_kmh: float = setting(minimum=0.0)

    def __call__(self, v: float, v0: float) -> float:
        """Friction coefficient at speed ``v`` after a brake application at ``v0`` (m/s)."""
        return pad_friction(v, v0, *self.law)

    @functools.cached_property
    def law(self) -> tuple[float, float, float, float, float]:
        """The law's numbers in the order the compiled laws take them (bench.laws)."""
        return (self.phi_a, self.v_a_kmh, self.k_a, self.c0_per_kmh, self.v_r_kmh)


@dataclass(frozen=True)
class BrakeRigging:
    """Brake cylinder to tread force: seed eq. (2)."""

    cylinder_bore_m: float = setting(positive=True)
    multiplier: float = setting(positive=True)
    efficiency: float = setting(positive=True, maximum=1.0)
    max_pressure_kpa: float = setting(positive=True, maximum=1000.0)
    application_threshold_kpa: float = setting(positive=True)
    nominal_pad_friction: float = setting(positive=True, maximum=1.0)
    pad: PadFriction = setting(key="pad_friction")

    @property
    def piston_area_m2(self) -> float:
        return 0.25 * math.pi * self.cylinder_bore_m**2

    @functools.cached_property  # on the plant's 1 kHz path: computed once
    def newton_per_kpa(self) -> float:
        """Pad clamping force K per kPa of cylinder pressure."""
        return 1000.0 * self.piston_area_m2 * self.multiplier * self.efficiency

    @functools.cached_property
    def law(self) -> tuple[float, ...]:
        """K per kPa and the pad friction law: the arguments of ``bench.laws.tread_force``."""
        return (self.newton_per_kpa, *self.pad.law)

    def brake_force(self, pressure_kpa: float, v: float, v0: float) -> float:
        """Braking force at the wheel tread, N (eq. 2), for a gauge pressure in kPa."""
        return tread_force(pressure_kpa, v, v0, *self.law)


@dataclass(frozen=True)
class Resistance:
    """Davis running resistance, specific: a + b v + c v^2 N per kN of weight (v in km/h)."""

    a: float = setting(minimum=0.0)
    b: float = setting(minimum=0.0)
    c: float = setting(minimum=0.0)

    def law(self, mass_kg: float) -> tuple[float, float, float, float]:
        """The arguments of ``bench.laws.davis_force`` for a car of ``mass_kg``."""
        return (mass_kg * GRAVITY * 1e-3, self.a, self.b, self.c)

    def force(self, mass_kg: float, v: float) -> float:
        """Resistance force (N) of a car of ``mass_kg`` at ``v`` m/s; none at standstill."""
        return davis_force(mass_kg * GRAVITY * 1e-3, self.a, self.b, self.c, v)


@dataclass(frozen=True)
class Contact:
    """Wheel-rail contact for the Polach model."""

    shear_modulus_pa: float = setting(positive=True)
    semi_axis_a_m: float = setting(positive=True)
    semi_axis_b_m: float = setting(positive=True)
    kalker_c11: float = setting(positive=True)
    contacts_per_wheelset: int = setting(minimum=1, maximum=2)

    @property
    def stiffness(self) -> float:
        """(1/4) G pi a b c11, N: the numerator of Polach's tangential stress gradient."""
        return (
            0.25
            * self.shear_modulus_pa
            * math.pi
            * self.semi_axis_a_m
            * (self.semi_axis_b_m * self.kalker_c11)
        )


@dataclass(frozen=True)
class SpeedSensor:
    teeth: int = setting(minimum=60, maximum=300)
    timer_resolution_s: float = setting(positive=True, maximum=1e-3)
    window_s: float = setting(positive=True, maximum=0.1)


@dataclass(frozen=True)
class Vehicle:
    name: str = setting("vehicle", kw_only=True)
    mass_full_kg: float = setting(key="mass.full_kg", positive=True)
    mass_empty_kg: float = setting(key="mass.empty_kg", positive=True)
    axles: int = setting(key="wheelset.count", minimum=1, maximum=8)
    wheel_radius_m: float = setting(key="wheelset.radius_m", rule=WHEEL_RADIUS_M)
    wheelset_inertia_kgm2: float = setting(key="wheelset.inertia_kgm2", positive=True)
    brake: BrakeRigging = setting()
    resistance: Resistance = setting()
    contact: Contact = setting()
    sensor: SpeedSensor = setting()

    def mass(self, load: str | float) -> float:
        """Car mass for ``"full"``, ``"empty"`` or a mass in kg."""
        if load == "full":
            return self.mass_full_kg
        if load == "empty":
            return self.mass_empty_kg
        if isinstance(load, str):
            raise ValueError(f"load must be 'full', 'empty' or a mass in kg, not {load!r}")
        return float(load)

    def axle_load(self, mass_kg: float) -> float:
        """Normal force per wheelset Q = m_axle g (seed eq. 1), N."""
        return mass_kg * GRAVITY / self.axles

    def conflict(self) -> tuple[str, str] | None:
        if self.mass_empty_kg > self.mass_full_kg:
            return "mass.empty_kg", "exceeds mass.full_kg"
        return None


def vehicle_path(name_or_path: str | Path | None) -> Path:
    """A vehicle name (a file in ``bench/vehicles``) or a path."""
    if name_or_path is None:
        name_or_path = DEFAULT_VEHICLE
    candidate = Path(name_or_path)
    if candidate.suffix == ".toml" or candidate.exists():
        return candidate
    return VEHICLES_DIR / f"{name_or_path}.toml"


def load_vehicle(name_or_path: str | Path | None = None) -> Vehicle:
    """Read and check a vehicle file; errors name the field."""
    return read(Vehicle, load_toml(vehicle_path(name_or_path), "vehicle"))
