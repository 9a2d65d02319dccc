"""Plant and brake-unit cores wired directly in one process, no bus.

The crossing signals are impaired the way the bench's gateway impairs them: axle speeds
reach the brake unit (and an estimator) ``latency`` late with Gaussian noise
``speed_noise``; cylinder pressures reach the plant ``latency`` late with noise
``pressure_noise``. Everything is sampled at the DBC's ``AxleSpeed`` cycle time, as on the
bus, and the plant steps at its node's tick.
"""

from __future__ import annotations

import random
from collections import deque
from dataclasses import dataclass, field

from bench.codec import Catalogue
from bench.scenario import load_scenario
from bench.vehicle import load_vehicle
from brake_unit_emulator.bcu import Command, Mode
from brake_unit_emulator.node import BrakeUnitNode
from brake_unit_emulator.pneumatics import Valve
from plant.node import STEP as PLANT_TICK
from plant.node import build_train, resolve_condition
from plant.polach import peak_adhesion
from plant.sensor import ToothedWheelSensor

DT = PLANT_TICK


@dataclass
class Trace:
    """One sample per sample period. Per-axle fields are lists of one value per axle."""

    t: list[float] = field(default_factory=list)
    v: list[float] = field(default_factory=list)
    x: list[float] = field(default_factory=list)
    omega: list[list[float]] = field(default_factory=list)  # true, window mean
    mu: list[list[float]] = field(default_factory=list)  # true, window mean
    creep: list[list[float]] = field(default_factory=list)
    available: list[float] = field(default_factory=list)  # the peak of the curve, now
    pressure: list[list[float]] = field(default_factory=list)  # at the brake unit
    valve: list[list[Valve]] = field(default_factory=list)
    wsp_active: list[list[bool]] = field(default_factory=list)
    # what a vehicle-segment node receives at each sample time (delayed, noisy)
    omega_rx: list[list[float | None]] = field(default_factory=list)
    pressure_rx: list[list[float]] = field(default_factory=list)
    mass_rx: list[float] = field(default_factory=list)
    t_apply: float | None = None
    x_apply: float | None = None


class ClosedLoop:
    def __init__(
        self,
        scenario: str = "C1",
        *,
        latency: float = 0.0,
        speed_noise: float = 0.0,
        pressure_noise: float = 0.0,
        wsp: str = "classic",
        mode: Mode = Mode.EMERGENCY,
        demand: float = 100.0,
        brake_at: float = 1.0,
        seed: int = 1,
        loop_latency: float | None = None,
        wsp_delay_compensation: bool = False,
        catalogue: Catalogue | None = None,
    ) -> None:
        """``wsp``: the brake unit's WSP, a name of ``brake_unit_emulator.node.WSP_KINDS``;
        True is "classic" here (what the loop's callers and the estimator's pinned numbers
        were measured with), False "off". ``loop_latency``: delay of the WSP's loop (speeds
        to the brake unit and pressures to the plant) when it should differ from ``latency``
        (what an estimator sees). ``catalogue``: the DBC whose ``AxleSpeed`` period is the
        sample period (default the bench's)."""
        self.sample_s = (catalogue or Catalogue.load()).period("AxleSpeed")
        self.scenario = load_scenario(scenario)
        self.vehicle = vehicle = load_vehicle(self.scenario.vehicle)
        self.train = build_train(self.scenario, vehicle)
        self.sensors = [
            ToothedWheelSensor(vehicle.sensor.teeth, vehicle.sensor.timer_resolution_s)
            for _ in range(vehicle.axles)
        ]
        for sensor, omega in zip(self.sensors, self.train.omega, strict=True):
            sensor.prime(omega)
        loop = latency if loop_latency is None else loop_latency
        # as the rig plan: both paths of the loop plus the sensor window (what a sample's
        # mean lags the wheel by)
        window = vehicle.sensor.window_s
        compensate = 2 * loop + window if wsp_delay_compensation and loop > 0 else 0.0
        self.unit = BrakeUnitNode.from_vehicle(
            vehicle, wsp=wsp, loop_delay_s=compensate, sample_s=self.sample_s
        )
        self.mass = vehicle.mass(self.scenario.train.load)
        self.latency = latency
        self.loop_latency = latency if loop_latency is None else loop_latency
        self.speed_noise = speed_noise
        self.pressure_noise = pressure_noise
        self.command = Command(mode, demand, self.mass)
        self.brake_at = brake_at
        self.rng = random.Random(seed)

    @property
    def air_consumed_nl(self) -> float:
        """Free air the brake unit has drawn from its supply reservoir, normal litres."""
        return self.unit.pneumatics.air_consumed_nl

    def ideal_stopping_distance(self) -> float:
        """Adhesion-limited stop: every axle at the peak of its curve all the way down."""
        vehicle, scenario = self.vehicle, self.scenario
        params = resolve_condition(scenario.adhesion)
        q = vehicle.axle_load(self.mass)
        grid = [0.25 * i for i in range(0, 400)]
        peaks = [
            peak_adhesion(params, max(v, 0.3), q, vehicle.contact.stiffness, 2, 400)[0]
            for v in grid
        ]
        v = scenario.train.initial_speed_kmh / 3.6
        x, dt = 0.0, 0.001
        while v > 0.0:
            mu = peaks[min(int(v / 0.25), len(peaks) - 1)]
            a = mu * 9.81 + vehicle.resistance.force(self.mass, v) / self.mass
            x += v * dt
            v -= a * dt
        return x

    def run(self, limit: float = 400.0, stop_below: float = 0.0) -> Trace:
        train, unit, pn = self.train, self.unit, self.unit.pneumatics
        bcu, wsp = unit.bcu, unit.wsp
        n = train.n
        trace = Trace()
        to_plant: deque = deque()  # (due, pressures)
        to_vehicle: deque = deque()  # (due, speeds) for the estimator
        to_unit: deque = deque()  # (due, speeds) for the brake unit
        plant_pressure = [0.0] * n
        rx_speeds: list[float | None] = list(train.omega)
        sums = {"mu": [0.0] * n, "creep": [0.0] * n, "omega": [0.0] * n}
        steps_per_sample = round(self.sample_s / DT)
        k = 0
        t = 0.0
        while t < limit and not train.stopped and not (train.applied and train.v < stop_below):
            t0, theta0 = train.t, list(train.theta)
            train.step(plant_pressure)
            for i in range(n):
                self.sensors[i].advance(t0, theta0[i], train.t, train.theta[i])
                sums["mu"][i] += train.creep_force[i] / train.normal_force
                sums["creep"][i] += train.creep(i)
                sums["omega"][i] += train.omega[i]
            k += 1
            t = k * DT
            command = self.command if t >= self.brake_at else Command(Mode.RELEASE, 0, self.mass)
            target = bcu.update(t, command, wsp.standstill if wsp else False)
            if k % steps_per_sample == 0:
                measured = [s.sample(train.t)[0] for s in self.sensors]
                noisy = [
                    max(0.0, m + self.rng.gauss(0, self.speed_noise)) if self.speed_noise else m
                    for m in measured
                ]
                to_vehicle.append((t + self.latency, noisy))
                to_unit.append((t + self.loop_latency, noisy))
                pressures = [max(0.0, pn.cylinder_kpa(i)) for i in range(n)]
                to_plant.append(
                    (
                        t + self.loop_latency,
                        [
                            max(0.0, p + self.rng.gauss(0, self.pressure_noise))
                            if self.pressure_noise
                            else p
                            for p in pressures
                        ],
                    )
                )
            while to_plant and to_plant[0][0] <= t + 1e-9:
                plant_pressure = to_plant.popleft()[1]
            while to_vehicle and to_vehicle[0][0] <= t + 1e-9:
                rx_speeds = to_vehicle.popleft()[1]
            unit_speeds = None
            while to_unit and to_unit[0][0] <= t + 1e-9:
                unit_speeds = to_unit.popleft()[1]
            if unit_speeds is not None and wsp is not None:
                valves = wsp.update(
                    t,
                    list(unit_speeds),
                    braking=target > 20.0,
                    pressures=[pn.cylinder_kpa(i) for i in range(n)],
                    mass_kg=bcu.mass_kg,
                )
                for i, valve in enumerate(valves):
                    pn.set_valve(i, valve)
            pn.set_pilot_target(target)
            pn.advance(DT)
            if trace.t_apply is None and train.applied:
                trace.t_apply, trace.x_apply = train.t_applied, train.x_applied
            if k % steps_per_sample == 0:
                trace.t.append(t)
                trace.v.append(train.v)
                trace.x.append(train.x)
                trace.omega.append([s / steps_per_sample for s in sums["omega"]])
                trace.mu.append([s / steps_per_sample for s in sums["mu"]])
                trace.creep.append([s / steps_per_sample for s in sums["creep"]])
                trace.available.append(train.available_adhesion())
                for key in sums:
                    sums[key] = [0.0] * n
                trace.pressure.append([pn.cylinder_kpa(i) for i in range(n)])
                trace.valve.append(list(pn.asv))
                trace.wsp_active.append([bool(wsp and wsp.active(i)) for i in range(n)])
                trace.omega_rx.append(list(rx_speeds))
                trace.pressure_rx.append([max(0.0, pn.cylinder_kpa(i)) for i in range(n)])
                trace.mass_rx.append(self.mass)
        return trace
