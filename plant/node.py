"""The plant on the bench: physics core in, DBC signals out.

Consumes ``BrakeCylinderPressure1..4``; publishes ``AxleSpeed1..4`` (measured),
``GroundTruthAxle1..4``, ``GroundTruthTrain`` and ``GroundTruthAvailable`` (the peak
adhesion at the present speed; plant segment only) and ``PlantStatus``.
Integrates at a fixed 1 ms step up to the time it is given, however often it is called.

Lost pressure: a cylinder keeps its air, so if an axle's pressure frames stop or go invalid
the plant keeps the last valid pressure, raises that axle's flag and counts the event.

``PlantStatus.Flags``: bits 0-3 pressure of axle 1-4 held (invalid or never received),
bit 4 brakes applied, bit 5 train at standstill.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from bench.config import ConfigError
from bench.runtime import Health, Inputs, Node, NodeState
from bench.runtime.rows import alike_signals, published, signal_columns, slot_columns
from bench.runtime.schedule import CheckGrid
from bench.scenario import Condition, Scenario
from bench.vehicle import Vehicle
from plant import kernel
from plant.adhesion import AdhesionProfile, AdhesionZone
from plant.dynamics import Train
from plant.polach import CONDITIONS, PolachParams
from plant.sensor import SensorStatus, ToothedWheelSensor

if TYPE_CHECKING:
    from bench.codec import Catalogue
    from bench.runtime.transmit import Transmitter

STEP = 0.001


def resolve_condition(condition: Condition, where: str = "adhesion.condition") -> PolachParams:
    """A scenario condition as Polach parameters; unknown names are a ConfigError."""
    if condition.params is not None:
        return PolachParams(*condition.params)
    try:
        return CONDITIONS[condition.name]
    except KeyError:
        known = ", ".join(CONDITIONS)
        raise ConfigError(
            f"{where}: unknown adhesion condition {condition.name!r} "
            f"(known: {known}, or a table of kA, kS, mu0, A, B)"
        ) from None


def build_profile(scenario: Scenario) -> AdhesionProfile:
    where = f"{scenario.label}: adhesion"
    zones = tuple(
        AdhesionZone(resolve_condition(z.condition, f"{where}.zone[{i}].condition"), z)
        for i, z in enumerate(scenario.zones)
    )
    return AdhesionProfile(resolve_condition(scenario.adhesion, f"{where}.condition"), zones)


def build_train(scenario: Scenario, vehicle: Vehicle, dt: float = STEP) -> Train:
    """The car of ``vehicle`` set up as ``scenario`` says (load, true radii, adhesion)."""
    mass = vehicle.mass(scenario.train.load)
    radii = scenario.train.wheel_radius_m or (vehicle.wheel_radius_m,)
    if len(radii) == 1:
        radii = radii * vehicle.axles
    if len(radii) != vehicle.axles:
        raise ConfigError(
            f"{scenario.label}: train.wheel_radius_m: {len(radii)} radii for a vehicle "
            f"with {vehicle.axles} axles"
        )
    return Train(
        mass=mass,
        wheel_radii=radii,
        inertia=vehicle.wheelset_inertia_kgm2,
        normal_force=vehicle.axle_load(mass),
        contact_stiffness=vehicle.contact.stiffness,
        contacts=vehicle.contact.contacts_per_wheelset,
        brake_law=vehicle.brake.law,
        resistance_law=vehicle.resistance.law(mass),
        adhesion=build_profile(scenario),
        initial_speed=scenario.train.initial_speed_kmh / 3.6,
        application_threshold=vehicle.brake.application_threshold_kpa,
        cruise_until_braking=scenario.train.cruise_until_braking,
        dt=dt,
    )


class PlantNode(Node):
    """The train as a bench node (DBC node ``Plant``)."""

    name = "Plant"
    tick_period = STEP
    #: a step integrates up to the time it is given (see ``NodeHost.integrates``)
    integrates = True

    def __init__(
        self,
        train: Train,
        sensors: Sequence[ToothedWheelSensor],
        window: float = 0.010,
    ) -> None:
        self.train = train
        self.sensors = list(sensors)
        n = train.n
        self.pressure_names = [f"BrakeCylinderPressure{i + 1}" for i in range(n)]
        self.subscribe = tuple(self.pressure_names)
        self._axle_of = {name: i for i, name in enumerate(self.pressure_names)}
        self._speed_names = [f"AxleSpeed{i + 1}" for i in range(n)]
        self._truth_names = [f"GroundTruthAxle{i + 1}" for i in range(n)]
        self._available_names = [f"MuAvailable{i + 1}" for i in range(n)]
        self.window_steps = max(1, round(window / train.dt))
        self.pressures = np.zeros(n)
        self.held = [True] * n  # no valid pressure yet
        self._ever_valid = [False] * n
        self.hold_events = 0
        self._t: float | None = None
        # validity changes with time too: looked at once a sensor window, frames or not, on
        # the ticks of its transmissions (a process woken for it wakes there anyway)
        self._validity_checks = CheckGrid(self.window_steps * train.dt)

        self._step_in_window = 0
        self.sums = np.zeros((kernel.SUM_ROWS, n))
        pitches = {(s.pitch, s.resolution, s.standstill_timeout) for s in self.sensors}
        if len(pitches) != 1:
            raise ValueError("the axles' speed sensors must be alike")
        (self._pitch, self._resolution, self._timeout) = pitches.pop()
        for s, omega in zip(self.sensors, train.omega, strict=True):
            s.prime(float(omega))
        self.sens = np.stack([s.state for s in self.sensors])
        # the published rows and the status codes, from the DBC (bind)
        self._status_codes = np.zeros(2)
        self._outputs: dict[str, np.ndarray] = {}

    @classmethod
    def from_scenario(cls, scenario: Scenario, vehicle: Vehicle) -> PlantNode:
        train = build_train(scenario, vehicle)
        sensors = [
            ToothedWheelSensor(
                vehicle.sensor.teeth,
                vehicle.sensor.timer_resolution_s,
                noise_sigma=scenario.train.sensor_noise_rad_s,
                seed=scenario.seed * 100 + i,
            )
            for i in range(vehicle.axles)
        ]
        return cls(train, sensors, window=vehicle.sensor.window_s)

    # -- node contract ----------------------------------------------------------------------

    def bind(self, catalogue: Catalogue) -> None:
        codes = catalogue.encode_map("AxleSpeed", "SensorStatus", SensorStatus)
        self._status_codes = np.array(
            [codes[SensorStatus.OK], codes[SensorStatus.NO_PULSE]], np.float64
        )
        self._bind_rows(catalogue)
        self.warm()

    def _bind_rows(self, catalogue: Catalogue) -> None:
        """The rows the plant publishes (each message's application signals in the
        catalogue's order, which the encoder packs as they are) and where each value goes."""
        n = self.train.n
        speed = alike_signals(catalogue, self._speed_names)
        truth = alike_signals(catalogue, self._truth_names)
        self._speed_rows = np.zeros((n, len(speed)))
        self._speed_cols = signal_columns(speed, ("Omega", "SensorStatus"), "AxleSpeed")
        self._truth_rows = np.zeros((n, len(truth)))
        self._truth_cols = signal_columns(truth, ("Mu", "Creep", "Omega"), "GroundTruthAxle")
        train = catalogue["GroundTruthTrain"].codec.signal_names
        self._train_row = np.zeros(len(train))
        self._train_cols = signal_columns(train, ("Speed", "Distance"), "GroundTruthTrain")
        # a slot per axle; the slots of axles a smaller car lacks stay 0
        available = catalogue["GroundTruthAvailable"].codec.signal_names
        self._available_row = np.zeros(len(available))
        self._available_cols = slot_columns(
            available, self._available_names, "GroundTruthAvailable", n
        )
        self._outputs = self._output_rows()

    def use_rows(self, transmitter: Transmitter) -> None:
        """Write the published rows in place, in the host's transmitter (bench.runtime.
        transmit): nothing is copied between a window's kernel and the bus."""
        self._speed_rows = transmitter.block(self._speed_names)
        self._truth_rows = transmitter.block(self._truth_names)
        self._train_row = transmitter.rows["GroundTruthTrain"]
        self._available_row = transmitter.rows["GroundTruthAvailable"]
        self._outputs = self._output_rows()

    def _output_rows(self) -> dict[str, np.ndarray]:
        return published(
            [(self._speed_names, self._speed_rows), (self._truth_names, self._truth_rows)],
            {"GroundTruthTrain": self._train_row, "GroundTruthAvailable": self._available_row},
        )

    def warm(self) -> None:
        """Load the compiled kernels now, not on the first tick of a run (0.5-1 s; a
        process would miss that many deadlines): each is called once on state it leaves as
        it was."""
        train = self.train
        kernel.advance(
            train.par, train.zones, train.st, train.ax, self.sens, self.sums, self.pressures,
            self._pitch, self._resolution, 0,
        )  # fmt: skip
        kernel.close_window(
            self.sens.copy(), self.sums.copy(), self._pitch, self._timeout, train.t, 1,
            train.normal_force, self._status_codes, self._speed_rows.copy(), self._speed_cols,
            self._truth_rows.copy(), self._truth_cols,
        )  # fmt: skip
        train.available_adhesion()

    def step(self, now: float, inputs: Inputs) -> dict[str, np.ndarray]:
        for frame in inputs.frames:
            axle = self._axle_of[frame.name]
            self.pressures[axle] = frame.signals["Pressure"]
        if self._validity_checks.due(now) or inputs.frames:  # and with frames
            self._check_pressures(inputs)
        if self._t is None:
            self._t = now
        steps = round((now - self._t) / self.train.dt)
        self._t += steps * self.train.dt
        outputs: dict[str, np.ndarray] = {}
        train = self.train
        while steps > 0:
            batch = min(steps, self.window_steps - self._step_in_window)
            kernel.advance(
                train.par, train.zones, train.st, train.ax, self.sens, self.sums,
                self.pressures, self._pitch, self._resolution, batch,
            )  # fmt: skip
            steps -= batch
            self._step_in_window += batch
            if self._step_in_window >= self.window_steps:
                outputs = self._publish()
        return outputs

    @property
    def timeout_check_s(self) -> float:
        """Its receiver counts timeouts once a sensor window, at its transmissions (the
        pressures' timeout is 30 ms)."""
        return self.window_steps * self.train.dt

    @property
    def next_check(self) -> float:
        """When the pressures' validity is looked at next, frames or not."""
        return self._validity_checks.next

    def _check_pressures(self, inputs: Inputs) -> None:
        for i, name in enumerate(self.pressure_names):
            valid = inputs.valid(name)
            if valid:
                self._ever_valid[i] = True
            elif not self.held[i] and self._ever_valid[i]:
                self.hold_events += 1
            self.held[i] = not valid

    def _publish(self) -> dict[str, np.ndarray]:
        """Close a sensor window: the measured speeds and the window's ground truth, as
        the messages' rows (buffers of the node's, written afresh at each window)."""
        train = self.train
        kernel.close_window(
            self.sens, self.sums, self._pitch, self._timeout, train.t, self._step_in_window,
            train.normal_force, self._status_codes, self._speed_rows, self._speed_cols,
            self._truth_rows, self._truth_cols,
        )  # fmt: skip
        omega = self._speed_cols[0]
        for i, s in enumerate(self.sensors):
            self._speed_rows[i, omega] = s.noisy(float(self._speed_rows[i, omega]))
        self._train_row[self._train_cols[0]] = train.v
        self._train_row[self._train_cols[1]] = train.x
        self._available_row[self._available_cols] = train.available_adhesion()
        self._step_in_window = 0
        return self._outputs

    def health(self) -> Health:
        flags = 0
        for i, held in enumerate(self.held):
            if held:
                flags |= 1 << i
        if self.train.applied:
            flags |= 1 << 4
        if self.train.stopped:
            flags |= 1 << 5
        lost = any(h and e for h, e in zip(self.held, self._ever_valid, strict=True))
        return Health(NodeState.DEGRADED if lost else NodeState.RUNNING, flags)

    def stats(self) -> dict[str, object]:
        train = self.train
        return {
            "time_s": train.t,
            "speed_m_s": train.v,
            "distance_m": train.x,
            "brake_applied_at_s": None if not train.applied else train.t_applied,
            "distance_at_application_m": None if not train.applied else train.x_applied,
            "pressure_hold_events": self.hold_events,
            "work_brake_j": train.work_brake,
            "loss_creep_j": train.loss_creep,
            "work_resistance_j": train.work_resistance,
        }
