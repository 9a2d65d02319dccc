"""The vehicle description shared by the plant, the brake unit and the estimator.

One file (``bench/vehicles/emu_car.toml`` by default) holds every vehicle fact: masses,
wheelsets, the brake-force chain of the seed paper's eq. (2) with its pad friction law,
running resistance, wheel-rail contact, and the speed sensor. The pure cores do not import
this module; their node adapters pass them the numbers and laws they need from here.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace
from pathlib import Path

from bench.config import ConfigError, Table, load_toml

GRAVITY = 9.81
VEHICLES_DIR = Path(__file__).resolve().parent / "vehicles"
DEFAULT_VEHICLE = "emu_car"


@dataclass(frozen=True)
class PadFriction:
    """phi_K(v, v0) = phi_a (v + v_a) / (k_a v + v_a) + c0 (v_r - v0), speeds in km/h."""

    phi_a: float
    v_a_kmh: float
    k_a: float
    c0_per_kmh: float
    v_r_kmh: float

    def __call__(self, v: float, v0: float) -> float:
        """Friction coefficient at speed ``v`` after a brake application at ``v0`` (m/s)."""
        vk = 3.6 * v
        return self.phi_a * (vk + self.v_a_kmh) / (self.k_a * vk + self.v_a_kmh) + (
            self.c0_per_kmh * (self.v_r_kmh - 3.6 * v0)
        )


@dataclass(frozen=True)
class BrakeRigging:
    """Brake cylinder to tread force: seed eq. (2)."""

    cylinder_bore_m: float
    multiplier: float
    efficiency: float
    max_pressure_kpa: float
    application_threshold_kpa: float
    nominal_pad_friction: float
    pad: PadFriction

    @property
    def piston_area_m2(self) -> float:
        return 0.25 * math.pi * self.cylinder_bore_m**2

    @functools.cached_property  # on the plant's 1 kHz path: computed once
    def newton_per_kpa(self) -> float:
        """Pad clamping force K per kPa of cylinder pressure."""
        return 1000.0 * self.piston_area_m2 * self.multiplier * self.efficiency

    def brake_force(self, pressure_kpa: float, v: float, v0: float) -> float:
        """Braking force at the wheel tread, N (eq. 2), for a gauge pressure in kPa."""
        if pressure_kpa <= 0.0:
            return 0.0
        return pressure_kpa * self.newton_per_kpa * self.pad(v, v0)

    def pressure_for_force(self, force_n: float) -> float:
        """Cylinder pressure (kPa) giving ``force_n`` at the nominal pad friction."""
        return force_n / (self.newton_per_kpa * self.nominal_pad_friction)


@dataclass(frozen=True)
class Resistance:
    """Davis running resistance, specific: a + b v + c v^2 N per kN of weight (v in km/h)."""

    a: float
    b: float
    c: float

    def force(self, mass_kg: float, v: float) -> float:
        """Resistance force (N) of a car of ``mass_kg`` at ``v`` m/s; none at standstill."""
        if v <= 0.0:
            return 0.0
        vk = 3.6 * v
        return mass_kg * GRAVITY * 1e-3 * (self.a + self.b * vk + self.c * vk * vk)


@dataclass(frozen=True)
class Contact:
    """Wheel-rail contact for the Polach model."""

    shear_modulus_pa: float
    semi_axis_a_m: float
    semi_axis_b_m: float
    kalker_c11: float
    contacts_per_wheelset: int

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
    teeth: int
    timer_resolution_s: float
    window_s: float


@dataclass(frozen=True)
class Vehicle:
    name: str
    mass_full_kg: float
    mass_empty_kg: float
    axles: int
    wheel_radius_m: float
    wheelset_inertia_kgm2: float
    brake: BrakeRigging
    resistance: Resistance
    contact: Contact
    sensor: SpeedSensor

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

    def with_changes(self, **changes: object) -> Vehicle:
        return replace(self, **changes)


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
    root = load_toml(vehicle_path(name_or_path), "vehicle")
    vehicle = _parse(root)
    root.finish()
    return vehicle


def _parse(root: Table) -> Vehicle:
    name = root.string("name", "vehicle")
    mass = root.table("mass", required=True)
    wheelset = root.table("wheelset", required=True)
    brake = root.table("brake", required=True)
    pad = brake.table("pad_friction", required=True)
    resistance = root.table("resistance", required=True)
    contact = root.table("contact", required=True)
    sensor = root.table("sensor", required=True)
    vehicle = Vehicle(
        name=name,
        mass_full_kg=mass.number("full_kg", positive=True),
        mass_empty_kg=mass.number("empty_kg", positive=True),
        axles=wheelset.integer("count", minimum=1, maximum=8),
        wheel_radius_m=wheelset.number("radius_m", minimum=0.2, maximum=0.7),
        wheelset_inertia_kgm2=wheelset.number("inertia_kgm2", positive=True),
        brake=BrakeRigging(
            cylinder_bore_m=brake.number("cylinder_bore_m", positive=True),
            multiplier=brake.number("multiplier", positive=True),
            efficiency=brake.number("efficiency", positive=True, maximum=1.0),
            max_pressure_kpa=brake.number("max_pressure_kpa", positive=True, maximum=1000.0),
            application_threshold_kpa=brake.number("application_threshold_kpa", positive=True),
            nominal_pad_friction=brake.number("nominal_pad_friction", positive=True, maximum=1.0),
            pad=PadFriction(
                phi_a=pad.number("phi_a", positive=True, maximum=1.0),
                v_a_kmh=pad.number("v_a_kmh", positive=True),
                k_a=pad.number("k_a", positive=True),
                c0_per_kmh=pad.number("c0_per_kmh", minimum=0.0),
                v_r_kmh=pad.number("v_r_kmh", minimum=0.0),
            ),
        ),
        resistance=Resistance(
            a=resistance.number("a", minimum=0.0),
            b=resistance.number("b", minimum=0.0),
            c=resistance.number("c", minimum=0.0),
        ),
        contact=Contact(
            shear_modulus_pa=contact.number("shear_modulus_pa", positive=True),
            semi_axis_a_m=contact.number("semi_axis_a_m", positive=True),
            semi_axis_b_m=contact.number("semi_axis_b_m", positive=True),
            kalker_c11=contact.number("kalker_c11", positive=True),
            contacts_per_wheelset=contact.integer("contacts_per_wheelset", minimum=1, maximum=2),
        ),
        sensor=SpeedSensor(
            teeth=sensor.integer("teeth", minimum=60, maximum=300),
            timer_resolution_s=sensor.number("timer_resolution_s", positive=True, maximum=1e-3),
            window_s=sensor.number("window_s", positive=True, maximum=0.1),
        ),
    )
    for table in (mass, wheelset, brake, pad, resistance, contact, sensor):
        table.finish()
    if vehicle.mass_empty_kg > vehicle.mass_full_kg:
        raise ConfigError(f"{root.label}: mass.empty_kg exceeds mass.full_kg")
    return vehicle
