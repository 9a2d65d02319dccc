"""The estimator on the bench: the bank of per-axle estimators fed from decoded frames."""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from bench.runtime import Health, Inputs, Node, NodeState
from bench.runtime.rows import alike_signals, published, signal_columns, slot_columns
from bench.vehicle import Vehicle
from estimator_node.bank import Assumptions, Estimate, EstimatorBank
from estimator_node.fixed_lag import FixedLagConfig, FixedLagEstimator
from estimator_node.kalman import KalmanConfig, KalmanEstimator
from estimator_node.paper import PaperConfig, ParameterEstimator

if TYPE_CHECKING:
    from bench.codec import Catalogue, Frame
    from bench.runtime.transmit import Transmitter

METHODS = ("paper", "kalman", "fixed-lag")
#: the top of AdhesionAvailableEstimate.MuAvailable's range (12 bits of 0.0002)
AVAILABLE_MAX = 0.819
#: what an AdhesionEstimate carries, each signal written by the node
ESTIMATE_SIGNALS = (
    "Mu",
    "Force",
    "Valid",
    "Converged",
    "InputStale",
    "Observable",
    "Lag",
    "Method",
)


def assumptions_from_vehicle(
    vehicle: Vehicle,
    wheel_radius_m: float | None = None,
    inertia_kgm2: float | None = None,
    mass_kg: float | None = None,
    *,
    sample_s: float,
) -> Assumptions:
    """What the estimator assumes: the vehicle file, with optional overrides. ``sample_s``:
    the axle speeds' period, the DBC's AxleSpeed cycle time."""
    return Assumptions(
        wheel_radius_m=wheel_radius_m or vehicle.wheel_radius_m,
        inertia_kgm2=inertia_kgm2 or vehicle.wheelset_inertia_kgm2,
        axles=vehicle.axles,
        mass_kg=mass_kg or vehicle.mass_full_kg,
        application_threshold_kpa=vehicle.brake.application_threshold_kpa,
        brake_law=vehicle.brake.law,
        sensor_window_s=vehicle.sensor.window_s,
        min_observable_omega=0.5 * (2.0 * math.pi / vehicle.sensor.teeth) / vehicle.sensor.window_s,
        resistance_law=(vehicle.resistance.a, vehicle.resistance.b, vehicle.resistance.c),
        sample_s=sample_s,
    )


def make_estimator_factory(
    method: str, assumptions: Assumptions, **overrides: float
) -> Callable[[], object]:
    """A zero-argument constructor of one axle's estimator of ``method``."""
    r, i = assumptions.wheel_radius_m, assumptions.inertia_kgm2
    if method == "paper":
        config = PaperConfig(**{"nominal_interval_s": assumptions.sample_s, **overrides})
        return lambda: ParameterEstimator(config, r, i)
    if method == "kalman":
        kconfig = KalmanConfig(**overrides)
        return lambda: KalmanEstimator(kconfig, r, i)
    if method == "fixed-lag":
        fconfig = FixedLagConfig(**overrides)
        return lambda: FixedLagEstimator(fconfig, r, i)
    raise ValueError(f"unknown method {method!r} (known: {', '.join(METHODS)})")


def make_bank(
    vehicle: Vehicle,
    method: str | None,
    pressure_delay_s: float | None,
    wheel_radius_m: float | None = None,
    *,
    inertia_kgm2: float | None = None,
    mass_kg: float | None = None,
    available: bool = True,
    sample_s: float,
    **overrides: float,
) -> EstimatorBank:
    """The estimators of every axle as ``vehicle`` and the overrides describe them
    (``pressure_delay_s`` None: found from the data; ``available`` False: no
    available-adhesion estimate; ``sample_s``: the DBC's AxleSpeed cycle time; ``method``
    None: the pairing alone, for followers)."""
    assumptions = assumptions_from_vehicle(
        vehicle, wheel_radius_m, inertia_kgm2, mass_kg, sample_s=sample_s
    )
    factory = make_estimator_factory(method, assumptions, **overrides) if method else None
    return EstimatorBank(
        factory, assumptions, pressure_delay_s=pressure_delay_s, available=available
    )


def method_code(catalogue: Catalogue, method: str) -> int:
    """The AdhesionEstimate.Method code of ``method`` (VAL_ labels: ``fixed-lag`` is
    ``FixedLag``)."""
    return catalogue.code("AdhesionEstimate", "Method", method.upper().replace("-", "_"))


class SensorCodes(NamedTuple):
    """The AxleSpeed SensorStatus codes the estimator acts on (from the DBC)."""

    ok: int  # anything else but a fault: no pulse in the window, the force not observable
    fault: int  # the sample is not used at all


def sensor_codes(catalogue: Catalogue) -> SensorCodes:
    return SensorCodes(
        catalogue.code("AxleSpeed", "SensorStatus", "OK"),
        catalogue.code("AxleSpeed", "SensorStatus", "FAULT"),
    )


#: what a frame the estimator takes is to its bank (:func:`bank_input`)
SPEED, PRESSURE, LOAD = 0, 1, 2

_FAMILIES = {"AxleSpeed": (SPEED, "Omega"), "BrakeCylinderPressure": (PRESSURE, "Pressure")}


@functools.cache
def bank_input(name: str) -> tuple[int, int, str] | None:
    """(kind, 0-based axle, signal) of a message the bank takes, None for any other:
    ``AxleSpeed<n>`` and ``BrakeCylinderPressure<n>`` of any axle, and ``BrakeCommand``
    (the load)."""
    if name == "BrakeCommand":
        return LOAD, 0, "CarMass"
    for family, (kind, signal) in _FAMILIES.items():
        number = name.removeprefix(family)
        if number != name and number.isdigit() and int(number) >= 1:
            return kind, int(number) - 1, signal
    return None


def feed(
    bank: EstimatorBank,
    kind: int,
    axle: int,
    t: float,
    value: float,
    status: int,
    sensor: SensorCodes,
) -> Estimate | None:
    """One input to the bank (``status``: a speed's SensorStatus); returns the estimate it
    made, if any: for speeds (but those of a faulty sensor), and for a pressure a speed
    sample was waiting for."""
    if kind == SPEED:
        if status == sensor.fault:
            return None
        return bank.speed(axle, t, value, status == sensor.ok)
    if kind == PRESSURE:
        return bank.pressure(axle, t, value)
    bank.set_mass(value)
    return None


def apply_frame(bank: EstimatorBank, frame: Frame, sensor: SensorCodes) -> Estimate | None:
    """Feed one accepted frame to the bank (:func:`feed`); frames of other messages are
    left alone."""
    entry = bank_input(frame.name)
    if entry is None:
        return None
    kind, axle, signal = entry
    signals = frame.signals
    status = int(signals["SensorStatus"]) if kind == SPEED else 0
    return feed(bank, kind, axle, frame.timestamp, signals[signal], status, sensor)


class EstimatorNode(Node):
    """The adhesion estimator as a bench node (DBC node ``Estimator``).

    Consumes ``AxleSpeed1..4``, ``BrakeCylinderPressure1..4`` and ``BrakeCommand`` (load);
    publishes ``AdhesionEstimate1..4``, ``AdhesionAvailableEstimate`` (each axle's available
    adhesion, valid once a slide has shown the peak of its curve) and ``EstimatorStatus``.
    Each speed frame, with its own time stamp, updates that axle's estimator. An axle whose
    speed or pressure is missing or invalid keeps its last estimate, flagged ``InputStale``
    and not ``Valid``; an estimate that rests on a sample where the force is not observable
    is flagged by ``Observable`` = 0 and not ``Valid``. ``Lag`` (ms) says which time the
    estimate is of (the method's fixed lag; 0 for the causal ones).

    ``EstimatorStatus.Flags``: bits 0-3 inputs of axle 1-4 stale, bit 4 automatic alignment.
    """

    name = "Estimator"

    def __init__(self, bank: EstimatorBank, method: str = "paper") -> None:
        self.bank = bank
        self.method = method
        #: it steps at the axle speeds' period (the DBC's), which its estimates keep: each
        #: step takes the frames that came since the last, with their own stamps
        self.tick_period = bank.assumptions.sample_s
        n = bank.assumptions.axles
        self.speed_names = [f"AxleSpeed{i + 1}" for i in range(n)]
        self.pressure_names = [f"BrakeCylinderPressure{i + 1}" for i in range(n)]
        self.subscribe = (*self.speed_names, *self.pressure_names, "BrakeCommand")
        self._out_names = [f"AdhesionEstimate{i + 1}" for i in range(n)]
        self.stale = [True] * n
        self._ever = [False] * n
        self.updates = [0] * n
        self.held = [0] * n
        # bus codes, from the DBC (bind)
        self._method_code: int | None = None
        self._sensor: SensorCodes | None = None
        # the published rows, from the DBC too (bind)
        self._available_cols: list[tuple[int, int]] = []
        self._estimate_cols: list[int] = []

    def bind(self, catalogue: Catalogue) -> None:
        self._method_code = method_code(catalogue, self.method)
        # a slot per axle; the slots of axles a smaller car lacks are sent 0, not valid
        slots = catalogue["AdhesionAvailableEstimate"].codec.signal_names
        n = self.bank.assumptions.axles
        wanted = [name for i in range(n) for name in (f"MuAvailable{i + 1}", f"Valid{i + 1}")]
        columns = slot_columns(slots, wanted, "AdhesionAvailableEstimate", n)
        self._available_cols = [tuple(pair) for pair in columns.reshape(n, 2).tolist()]
        estimate = alike_signals(catalogue, self._out_names)
        self._estimate_cols = signal_columns(
            estimate, ESTIMATE_SIGNALS, "AdhesionEstimate"
        ).tolist()
        self._rows_in(np.zeros((n, len(estimate))), np.zeros(len(slots)))
        self._sensor = sensor_codes(catalogue)
        # the bank's kernels are compiled: loaded now, not on the first sample
        self.bank.warm()
        for estimator in self.bank.estimators:
            warm = getattr(estimator, "warm", None)
            if warm is not None:  # a compiled method
                warm()
                break

    def use_rows(self, transmitter: Transmitter) -> None:
        """Write the published rows in place, in the host's transmitter."""
        self._rows_in(
            transmitter.block(self._out_names), transmitter.rows["AdhesionAvailableEstimate"]
        )

    def _rows_in(self, estimates: np.ndarray, available: np.ndarray) -> None:
        self._estimate_rows, self._available_row = estimates, available
        self._published = published(
            [(self._out_names, estimates)], {"AdhesionAvailableEstimate": available}
        )

    def step(self, now: float, inputs: Inputs) -> dict[str, np.ndarray]:
        bank = self.bank
        for frame in inputs.frames:
            estimate = apply_frame(bank, frame, self._sensor)
            if estimate is not None and not estimate.stale:
                self.updates[estimate.axle] += 1
        for i in range(bank.assumptions.axles):
            ok = inputs.valid(self.speed_names[i]) and inputs.valid(self.pressure_names[i])
            latest = bank.latest[i]
            if latest is not None and latest.stale:
                ok = False
            if not ok and not self.stale[i]:
                self.held[i] += 1
            if not ok:
                bank.hold(i, now)
            else:
                self._ever[i] = True
            self.stale[i] = not ok
        rows = self._estimate_rows
        mu, force, valid, converged, input_stale, observable, lag, method = self._estimate_cols
        code = self._method_code
        for i, est in enumerate(bank.latest):
            if est is None:
                rows[i, mu] = rows[i, force] = 0.0
                rows[i, valid] = rows[i, converged] = rows[i, observable] = 0
                rows[i, input_stale] = 1
                rows[i, lag] = round(1e3 * bank.estimators[i].lag_s)
                rows[i, method] = code
                continue
            stale = self.stale[i] or est.stale
            rows[i, mu] = est.mu
            rows[i, force] = est.force
            rows[i, valid] = int(est.converged and est.observable and not stale)
            rows[i, converged] = int(est.converged)
            rows[i, input_stale] = int(stale)
            rows[i, observable] = int(est.observable)
            rows[i, lag] = round(1e3 * est.lag_s)
            rows[i, method] = code
        self._available()
        return self._published

    def _available(self) -> None:
        """Each axle's available adhesion (0 while not valid: before the first slide; the
        slots of axles a smaller car lacks stay 0)."""
        row = self._available_row
        for (mu, valid), est in zip(self._available_cols, self.bank.latest, strict=True):
            ok = est is not None and est.available_valid and math.isfinite(est.available)
            row[mu] = min(max(est.available, 0.0), AVAILABLE_MAX) if ok else 0.0
            row[valid] = int(ok)

    def health(self) -> Health:
        flags = 0
        for i, stale in enumerate(self.stale):
            if stale:
                flags |= 1 << i
        if self.bank.delay_estimator is not None:
            flags |= 1 << 4
        lost = any(s and e for s, e in zip(self.stale, self._ever, strict=True))
        return Health(NodeState.DEGRADED if lost else NodeState.RUNNING, flags)

    def stats(self) -> dict[str, object]:
        return {
            "method": self.method,
            **self.bank.stats(),  # the pressure delay, how it was chosen, paired samples
            "lag_s": self.bank.estimators[0].lag_s,
            "automatic_alignment": self.bank.delay_estimator is not None,
            "updates": self.updates,
            "held_events": self.held,
            "mass_kg": self.bank.mass_kg,
        }
