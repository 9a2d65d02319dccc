"""A braking model that is not the bench's, to test the estimator on data it was not tuned on.

Nothing here comes from ``plant`` or ``brake_unit_emulator``: its own four-axle car
(``tests/support/other_vehicle.toml``: other radius, inertia, mass and brake rigging), its
own adhesion law (Burckhardt's ``c1 (1 - exp(-c2 s)) - c3 s``, scaled down with speed,
per axle, and along the track), its own threshold wheel-slide protection that dumps and
refills each cylinder (first-order fill and vent), its own integrator (implicit Euler
for the wheels, 1 ms). Speeds and pressures are sampled together every 10 ms, the speed
instantaneous (no sensor window) with the bench's nominal noise (0.05 rad/s, 3 kPa), so
the pressure that acted on a wheel is the one sampled with its speed: the true pressure
delay is 0. There is no bus delay.

Its logs are written with :mod:`tests.support.dbc_text_encoder` (built from the DBC's
text, not our codec): per sample each ``BrakeCylinderPressure`` frame follows its
``AxleSpeed`` frame by 0.1 ms.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np

from bench.analysis.metrics import Accuracy, accuracy, braking_window
from bench.vehicle import Vehicle, load_vehicle

from .dbc_text_encoder import TextEncoder

VEHICLE_FILE = Path(__file__).resolve().parent / "other_vehicle.toml"
SAMPLE = 0.010
DT = 0.001
GRAVITY = 9.81
SPEED_NOISE = 0.05  # rad/s
PRESSURE_NOISE = 3.0  # kPa
#: the pressure frame of an axle follows its speed frame by this much
PRESSURE_AFTER_SPEED = 0.0001
#: axle positions behind the leading one, m: the axles meet the track's patches in turn
AXLE_OFFSET_M = (0.0, 2.5, 17.5, 20.0)
#: the leading axle runs on a dirtier rail than the ones behind it (they clean it)
AXLE_CONDITIONING = (0.85, 0.95, 1.0, 1.05)


@dataclass(frozen=True)
class Case:
    """One braking: the rail (Burckhardt coefficients, a patch), the demand, the start."""

    name: str
    c1: float  # adhesion level
    c2: float  # initial slope, 1/creep
    c3: float  # fall beyond the peak
    emergency: bool
    pressure_kpa: float  # what the brake control asks of every cylinder
    initial_kmh: float
    load: str  # "full" or "empty"
    patch: tuple[float, float, float] | None = None  # (from m, to m, adhesion factor)
    sliding: bool = False  # the WSP is expected to act (the case is meant to slide)


CASES = {
    c.name: c
    for c in (
        Case("low_emergency", 0.075, 220.0, 0.05, True, 380.0, 100.0, "full", sliding=True),
        Case("wet_emergency", 0.055, 160.0, 0.04, True, 380.0, 80.0, "empty", sliding=True),
        Case("low_service", 0.075, 220.0, 0.05, False, 90.0, 90.0, "full"),
        Case("high_emergency", 0.30, 400.0, 0.10, True, 380.0, 120.0, "full"),
        Case(
            "high_with_patch",
            0.30,
            400.0,
            0.10,
            True,
            380.0,
            110.0,
            "full",
            patch=(120.0, 320.0, 0.27),
            sliding=True,
        ),
    )
}


@dataclass
class Run:
    """Per 10 ms sample (rows) and axle (columns); ``omega`` / ``pressure`` as measured."""

    case: Case
    vehicle: Vehicle
    mass: float
    brake_at: float
    t: np.ndarray
    v: np.ndarray  # train speed, m/s
    mu: np.ndarray  # true adhesion coefficient F_mu / Q
    omega_true: np.ndarray
    omega: np.ndarray
    pressure_true: np.ndarray
    pressure: np.ndarray
    valve: np.ndarray  # the WSP's valve: ThresholdWsp.APPLY, LAP or DUMP
    wsp_active: np.ndarray

    @property
    def axles(self) -> int:
        return self.mu.shape[1]


class ThresholdWsp:
    """Per axle: vent when the wheel is slower than the reference by ``slip_on`` of it (at
    least ``floor_on`` m/s: the noise of a slow wheel is a large slip), hold once it has
    recovered to within ``slip_off`` (at least ``floor_off``), fill again ``hold_s`` later."""

    APPLY, LAP, DUMP = range(3)  # the model's own valve states (not bus codes)

    def __init__(
        self,
        axles: int,
        slip_on: float = 0.08,
        slip_off: float = 0.03,
        hold_s: float = 0.2,
        floor_on: float = 0.15,
        floor_off: float = 0.06,
    ) -> None:
        self.slip_on, self.slip_off, self.hold_s = slip_on, slip_off, hold_s
        self.floor_on, self.floor_off = floor_on, floor_off
        self.state = [self.APPLY] * axles
        self.since = [0.0] * axles
        self.v_ref: float | None = None

    def update(self, t: float, wheel_speeds: list[float]) -> list[int]:
        fastest = max(wheel_speeds)
        # reference: the fastest wheel, but never falling faster than 1.6 m/s^2
        self.v_ref = fastest if self.v_ref is None else max(fastest, self.v_ref - 1.6 * SAMPLE)
        ref = self.v_ref
        on = max(self.slip_on * ref, self.floor_on)
        off = max(self.slip_off * ref, self.floor_off)
        for i, speed in enumerate(wheel_speeds):
            behind = ref - speed
            state = self.state[i]
            if behind > on:
                new = self.DUMP
            elif state == self.DUMP and behind < off:
                new = self.LAP
            elif state == self.LAP and t - self.since[i] >= self.hold_s:
                new = self.APPLY
            else:
                new = state
            if new != state:
                self.state[i], self.since[i] = new, t
        return list(self.state)


def _pad_friction(vehicle: Vehicle, v: float, v0: float) -> float:
    """The block friction law of the vehicle file, written out here (speeds m/s)."""
    pad = vehicle.brake.pad
    vk, v0k = 3.6 * v, 3.6 * v0
    return pad.phi_a * (vk + pad.v_a_kmh) / (pad.k_a * vk + pad.v_a_kmh) + pad.c0_per_kmh * (
        pad.v_r_kmh - v0k
    )


def simulate(
    case: Case | str,
    seed: int = 1,
    brake_at: float = 1.0,
    limit_s: float = 90.0,
    stop_below: float = 1.0,
) -> Run:
    """Brake from the case's speed until the train is below ``stop_below`` m/s."""
    case = CASES[case] if isinstance(case, str) else case
    vehicle = load_vehicle(VEHICLE_FILE)
    rng = np.random.default_rng(seed)
    # the rail's adhesion varies along the track: two waves with random phases
    phases = rng.uniform(0.0, 2.0 * math.pi, 2)
    n = vehicle.axles
    r, inertia = vehicle.wheel_radius_m, vehicle.wheelset_inertia_kgm2
    mass = vehicle.mass(case.load)
    q = mass * GRAVITY / n
    b = vehicle.brake
    newton_per_kpa = 1000.0 * 0.25 * math.pi * b.cylinder_bore_m**2 * b.multiplier * b.efficiency
    v = case.initial_kmh / 3.6
    omega = [v / r] * n
    pressure = [0.0] * n
    x = 0.0
    v0: float | None = None
    wsp = ThresholdWsp(n)
    valves = [ThresholdWsp.APPLY] * n
    force_mu = [0.0] * n
    tau_fill, tau_vent = 0.35, 0.12
    steps = round(SAMPLE / DT)
    rows: dict[str, list] = {k: [] for k in ("t", "v", "mu", "om", "p", "valve")}
    k = 0
    while k * DT < limit_s:
        t = k * DT
        applied = t >= brake_at
        demand = case.pressure_kpa if applied else 0.0
        if v0 is None and max(pressure) > b.application_threshold_kpa:
            v0 = v
        # cylinders: first order towards the valve's target (hold keeps the pressure)
        for i in range(n):
            if valves[i] == ThresholdWsp.DUMP or not applied:
                pressure[i] *= math.exp(-DT / tau_vent)
            elif valves[i] == ThresholdWsp.APPLY:
                pressure[i] = demand + (pressure[i] - demand) * math.exp(-DT / tau_fill)
        # wheels: implicit Euler with Newton's method on the creep force
        v_ref = max(v, 0.3)
        for i in range(n):
            level = _adhesion_level(case, x - AXLE_OFFSET_M[i], phases) * AXLE_CONDITIONING[i]
            level /= 1.0 + 0.012 * v
            f_b = pressure[i] * newton_per_kpa * _pad_friction(vehicle, omega[i] * r, v0 or v)
            w = omega[i]
            for _ in range(4):
                s = (v - w * r) / v_ref
                e = math.exp(-case.c2 * abs(s))
                mu = level * (case.c1 * (1.0 - e) - case.c3 * abs(s)) * math.copysign(1.0, s)
                dmu = level * (case.c1 * case.c2 * e - case.c3)
                g = w - omega[i] - DT * r / inertia * (mu * q - f_b)
                dg = 1.0 + DT * r / inertia * q * dmu * r / v_ref
                w -= g / dg
            if w < 0.0:
                w = 0.0  # the brake holds a locked wheel
            s = (v - w * r) / v_ref
            mu = level * (case.c1 * (1.0 - math.exp(-case.c2 * abs(s))) - case.c3 * abs(s))
            force_mu[i] = math.copysign(mu, s) * q
            omega[i] = w
        resistance = vehicle.resistance.force(mass, v)
        v = max(0.0, v - DT * (sum(force_mu) + resistance) / mass)
        x += v * DT
        k += 1
        if k % steps == 0:
            rows["t"].append(k * DT)
            rows["v"].append(v)
            rows["mu"].append([f / q for f in force_mu])
            rows["om"].append(list(omega))
            rows["p"].append(list(pressure))
            measured = [max(0.0, w + rng.normal(0.0, SPEED_NOISE)) for w in omega]
            rows.setdefault("om_m", []).append(measured)
            rows.setdefault("p_m", []).append(
                [max(0.0, p + rng.normal(0.0, PRESSURE_NOISE)) for p in pressure]
            )
            if applied:
                valves = wsp.update(k * DT, [m * r for m in measured])
            rows["valve"].append(list(valves))
            if applied and v < stop_below:
                break
    valve = np.asarray(rows["valve"])
    return Run(
        case=case,
        vehicle=vehicle,
        mass=mass,
        brake_at=brake_at,
        t=np.asarray(rows["t"]),
        v=np.asarray(rows["v"]),
        mu=np.asarray(rows["mu"]),
        omega_true=np.asarray(rows["om"]),
        omega=np.asarray(rows["om_m"]),
        pressure_true=np.asarray(rows["p"]),
        pressure=np.asarray(rows["p_m"]),
        valve=valve,
        wsp_active=valve != ThresholdWsp.APPLY,
    )


def _adhesion_level(case: Case, x: float, phases: np.ndarray) -> float:
    wave = 1.0 + 0.08 * math.sin(2 * math.pi * x / 180.0 + phases[0])
    wave += 0.05 * math.sin(2 * math.pi * x / 70.0 + phases[1])
    if case.patch is not None and case.patch[0] <= x < case.patch[1]:
        wave *= case.patch[2]
    return wave


# -- what the model puts on a bus, and its files -----------------------------------------


def frames(run: Run, encoder: TextEncoder | None = None) -> list[tuple[float, int, bytes]]:
    """(time, frame id, payload), time-ordered: per sample each axle's speed frame, its
    pressure frame 0.1 ms later, and every 20 ms a BrakeCommand with the car's mass."""
    encoder = encoder or TextEncoder()
    case = run.case
    # the bus codes, by the names of the DBC's VAL_ tables
    mode = encoder.code("BrakeCommand", "Mode", "Emergency" if case.emergency else "Service")
    release = encoder.code("BrakeCommand", "Mode", "Release")
    valve_code = {
        state: encoder.code("BrakeCylinderPressure1", "ValveState", name)
        for state, name in (
            (ThresholdWsp.APPLY, "Fill"),
            (ThresholdWsp.LAP, "Hold"),
            (ThresholdWsp.DUMP, "Vent"),
        )
    }
    demand = 100.0 if case.emergency else round(100.0 * case.pressure_kpa / 380.0, 1)
    out: list[tuple[float, int, bytes]] = []
    for k, t in enumerate(run.t):
        t = float(t)
        for i in range(run.axles):
            ts = t + 0.0004 * i
            omega = min(300.0, float(run.omega[k, i]))
            out.append((ts, *encoder.encode(f"AxleSpeed{i + 1}", {"Omega": omega})))
            values = {
                "Pressure": min(1000.0, float(run.pressure[k, i])),
                "ValveState": valve_code[int(run.valve[k, i])],
                "WspActive": int(run.wsp_active[k, i]),
            }
            out.append(
                (
                    ts + PRESSURE_AFTER_SPEED,
                    *encoder.encode(f"BrakeCylinderPressure{i + 1}", values),
                )
            )
        if k % 2 == 0:
            applied = t >= run.brake_at
            command = {
                "Mode": mode if applied else release,
                "Demand": demand if applied else 0.0,
                "CarMass": run.mass,
            }
            out.append((t + 0.002, *encoder.encode("BrakeCommand", command)))
    return out


def write_candump(path: str | Path, run: Run, channel: str = "vehicle") -> int:
    """A candump -L log, written as text here (not with python-can); returns the count."""
    lines = [
        f"({ts:.6f}) {channel} {frame_id:03X}#{data.hex().upper()}\n"
        for ts, frame_id, data in frames(run)
    ]
    Path(path).write_text("".join(lines))
    return len(lines)


def write_blf(path: str | Path, run: Run) -> int:
    """A BLF log (python-can's writer for the container format, our text encoder's bytes).
    The run's times are not Unix times, so the file keeps them relative to its first frame."""
    count = 0
    with can.BLFWriter(str(path)) as writer:
        for ts, frame_id, data in frames(run):
            writer.on_message_received(
                can.Message(timestamp=ts, arbitration_id=frame_id, data=data, is_extended_id=False)
            )
            count += 1
    return count


def write_measurements(path: str | Path, run: Run) -> int:
    """The measurement CSV of ``estimator-node offline``: time, axle, omega, pressure, load."""
    count = 0
    with Path(path).open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["time", "axle", "omega", "pressure", "load"])
        for k, t in enumerate(run.t):
            for i in range(run.axles):
                writer.writerow(
                    [
                        f"{t:.4f}",
                        i + 1,
                        f"{run.omega[k, i]:.4f}",
                        f"{run.pressure[k, i]:.2f}",
                        run.mass,
                    ]
                )
                count += 1
    return count


def score(run: Run, rows) -> Accuracy:
    """design.md section 5's metric of estimate rows (time, axle, mu_hat, valid) against the
    run's true adhesion; the lag found by cross-correlation (0 when it finds no peak)."""
    n = run.axles
    times = [np.asarray([r.time for r in rows if r.axle == i + 1]) for i in range(n)]
    mu = [
        np.asarray([r.mu_hat if r.valid else np.nan for r in rows if r.axle == i + 1])
        for i in range(n)
    ]
    window = braking_window(run.t, run.v, run.brake_at)
    truth = [run.mu[:, i] for i in range(n)]
    return accuracy(run.t, truth, times, mu, window, configured_lag_s=0.0)
