"""The brake unit on the bench.

Consumes ``BrakeCommand`` (mode, demand, load) and ``AxleSpeed1..4``; publishes
``BrakeCylinderPressure1..4`` (pressure, anti-slip valve state, WSP flag), ``BrakeControlState``
and ``BrakeUnitStatus``. Ticks at 500 Hz (``TICK``): the brake control unit and the EP
electronics every tick, the WSP on every new set of axle speeds, the pneumatics in between.

Fail-safe: a brake command missing or invalid for longer than the BCU's timeout brakes as in
an emergency (latched to standstill); an axle whose speed is missing or invalid is never
vented, and is flagged.

``BrakeUnitStatus.Flags``: bit 0 brake command invalid, bits 1-4 axle speed 1-4 invalid,
bit 5 WSP acting on some axle, bit 6 WSP safety timer tripped (ever), bit 7 emergency or
fail-safe braking latched.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from bench.runtime import Health, Inputs, Node, NodeState
from bench.runtime.rows import alike_signals, published, signal_columns
from bench.vehicle import Vehicle
from brake_unit_emulator.bcu import (
    NO_COMMAND,
    BcuConfig,
    BcuState,
    BrakeControlUnit,
    Command,
    Mode,
    bcu_update,
)
from brake_unit_emulator.calibration import calibrate
from brake_unit_emulator.pneumatics import FILL, PneumaticConfig, Pneumatics, Valve
from brake_unit_emulator.slide import SlideProtection
from brake_unit_emulator.ticks import unit_actuate, unit_ticks
from brake_unit_emulator.wsp import WheelSlideProtection, WspConfig
from brake_unit_emulator.wsp_adaptive import AdaptiveConfig, AdaptiveSlideProtection

if TYPE_CHECKING:
    from bench.codec import Catalogue
    from bench.runtime.transmit import Transmitter

TICK = 0.002  # 500 Hz: the pneumatics step at 2 ms, valves switch in 8-10 ms
#: a set of axle speeds with one missing is complete this long after its first frame
SAMPLE_WAIT_S = 0.005
#: how much before it a deadline of :attr:`BrakeUnitNode.next_check` is given (the runner's
#: tick times and the unit's own may differ by rounding)
EARLY_S = 1e-6

#: The selectable wheel-slide protections (``from_vehicle(wsp=...)``, ``--wsp``).
WSP_KINDS = ("adaptive", "classic", "off")


class BrakeUnitNode(Node):
    """The air braking unit as a bench node (DBC node ``BrakeUnit``).

    It keeps its own tick clock (its n-th tick at the first step's time plus n ``TICK``) and
    integrates: a step after ticks where nothing happened (no frame, no publication, no set
    of axle speeds completing) first runs each of them as the tick it would have been (the
    brake control unit, its timeouts included, and the EP electronics, then the
    pneumatics), so a runner may step it only where :attr:`next_check` or a frame says,
    with the same result as every tick."""

    name = "BrakeUnit"
    tick_period = TICK
    integrates = True

    def __init__(
        self,
        bcu: BrakeControlUnit,
        pneumatics: Pneumatics,
        wsp: SlideProtection | None,
        axles: int,
    ) -> None:
        self.bcu = bcu
        self.pneumatics = pneumatics
        self.wsp = wsp
        self.axles = axles
        self.speed_names = [f"AxleSpeed{i + 1}" for i in range(axles)]
        self.subscribe = ("BrakeCommand", *self.speed_names)
        self._pressure_names = [f"BrakeCylinderPressure{i + 1}" for i in range(axles)]
        self._axle_of = {name: i for i, name in enumerate(self.speed_names)}
        #: ticks per output update: the DBC's BrakeCylinderPressure cycle (bind)
        self.publish_every = 1
        self._clock = np.array([math.nan])  # the pneumatics brought up to (ticks.unit_actuate)
        self._origin: float | None = None  # the time of its tick 0 (its first step)
        self._ticks = 0  # ticks run; the next is tick ``_ticks``
        self._fresh: list[float | None] = [None] * axles  # new speed frames since the last set
        self._command: Command | None = None
        self._speeds: list[float | None] = [None] * axles
        self.command_valid = False

        self.speed_valid = [False] * axles
        self._ever_valid = [False] * axles
        self.command_invalid_events = 0
        self.speed_invalid_events = 0
        # bus codes, from the DBC (bind)
        self._mode_of: dict[int, Mode] = {}
        self._sensor_fault: int | None = None
        self._valve_code: dict[Valve, int] = {}
        self._state_code: dict[BcuState, int] = {}

    @classmethod
    def from_vehicle(
        cls,
        vehicle: Vehicle,
        *,
        wsp: str = "adaptive",
        pneumatics: PneumaticConfig | None = None,
        loop_delay_s: float = 0.0,
        startup_timeout_s: float = 5.0,
        sample_s: float,
    ) -> BrakeUnitNode:
        """``wsp``: one of :data:`WSP_KINDS`. ``loop_delay_s``: the delay of the WSP's loop
        (speed in, pressure out) to compensate; on the bench the gateway latencies of the speed
        and the pressure path plus the sensor window. ``sample_s``: the axle speeds' period,
        the DBC's ``AxleSpeed`` cycle time."""
        if wsp not in WSP_KINDS:
            raise ValueError(f"wsp must be one of {', '.join(WSP_KINDS)}, got {wsp!r}")
        brake = vehicle.brake
        bcu = BrakeControlUnit(
            BcuConfig(
                axles=vehicle.axles,
                newton_per_kpa=brake.newton_per_kpa,
                nominal_pad_friction=brake.nominal_pad_friction,
                max_pressure_kpa=brake.max_pressure_kpa,
                full_mass_kg=vehicle.mass_full_kg,
                startup_timeout_s=startup_timeout_s,
            )
        )

        axles = vehicle.axles
        pn = Pneumatics(calibrate(pneumatics or PneumaticConfig(), axles), axles)
        protection: SlideProtection | None = None
        if wsp == "classic":
            protection = WheelSlideProtection(
                WspConfig(
                    wheel_radius_m=vehicle.wheel_radius_m,
                    axles=vehicle.axles,
                    loop_delay_s=loop_delay_s,
                    inertia_kgm2=vehicle.wheelset_inertia_kgm2,
                    newton_per_kpa=brake.newton_per_kpa,
                    pad_friction=brake.nominal_pad_friction,
                    sample_s=sample_s,
                )
            )
        elif wsp == "adaptive":
            protection = AdaptiveSlideProtection(
                AdaptiveConfig(
                    wheel_radius_m=vehicle.wheel_radius_m,
                    axles=vehicle.axles,
                    loop_delay_s=loop_delay_s,
                    inertia_kgm2=vehicle.wheelset_inertia_kgm2,
                    newton_per_kpa=brake.newton_per_kpa,
                    pad_friction=brake.nominal_pad_friction,
                    sample_s=sample_s,
                )
            )

        return cls(bcu, pn, protection, axles=vehicle.axles)

    def warm(self) -> None:
        """Load the compiled BCU, pneumatics and WSP now, not on the first tick of a run
        (the ticks' kernels on copies of the state: nothing changes)."""
        self.pneumatics.warm()
        bcu, pn = self.bcu, self.pneumatics
        b, trans = bcu.b.copy(), bcu.trans.copy()
        bcu_update(bcu.cfg, b, trans, 0.0, NO_COMMAND, 0.0, 0.0, False)
        state = [a.copy() for a in (pn.st, pn.cyl, pn.asv_code, pn.ctl, pn.epq, pn.epb)]
        queues = [pn.asvq.copy(), pn.asvb.copy()]
        clock = self._clock.copy()
        unit_actuate(pn.cfg, *state, *queues, pn.substep, clock, 0.0, 0.0)
        unit_ticks(
            bcu.cfg, b, trans, pn.cfg, *state, *queues, pn.substep, clock, 0.0, TICK, 0, 0,
            NO_COMMAND, 0.0, 0.0, False,
        )  # fmt: skip
        warm = getattr(self.wsp, "warm", None)
        if warm is not None:
            warm()

    def bind(self, catalogue: Catalogue) -> None:
        self.warm()
        self.publish_every = max(1, round(catalogue.period("BrakeCylinderPressure") / TICK))
        self._mode_of = catalogue.decode_map("BrakeCommand", "Mode", Mode)
        self._sensor_fault = catalogue.code("AxleSpeed", "SensorStatus", "FAULT")
        self._valve_code = catalogue.encode_map("BrakeCylinderPressure", "ValveState", Valve)
        self._state_code = catalogue.encode_map(
            "BrakeControlState", "FsmState", BcuState, unpublished=(BcuState.INIT,)
        )
        # the published rows (each message's signals in the catalogue's order)
        pressure = alike_signals(catalogue, self._pressure_names)
        self._pressure_cols = signal_columns(
            pressure, ("Pressure", "ValveState", "WspActive"), "BrakeCylinderPressure"
        ).tolist()
        state = catalogue["BrakeControlState"].codec.signal_names
        self._state_cols = signal_columns(
            state, ("FsmState", "TargetPressure", "SupplyPressure", "AirConsumed"),
            "BrakeControlState",
        ).tolist()  # fmt: skip
        self._rows_in(np.zeros((self.axles, len(pressure))), np.zeros(len(state)))

    def use_rows(self, transmitter: Transmitter) -> None:
        """Write the published rows in place, in the host's transmitter."""
        self._rows_in(
            transmitter.block(self._pressure_names), transmitter.rows["BrakeControlState"]
        )

    def _rows_in(self, pressures: np.ndarray, state: np.ndarray) -> None:
        self._pressure_rows, self._state_row = pressures, state
        self._published = published(
            [(self._pressure_names, pressures)], {"BrakeControlState": state}
        )

    @property
    def timeout_check_s(self) -> float:
        """Its receiver counts timeouts at its publication period (the DBC's), the ticks it
        steps at anyway; validity itself is a question of time, answered at every step."""
        return self.publish_every * TICK

    @property
    def next_check(self) -> float:
        """The earliest a step must run though no frame comes: the next publication tick
        (the outputs, and the validity of what it receives, are looked at there) or the end
        of a set of axle speeds' wait for a missing axle (a little early: the step itself
        decides, on its own clock). The brake control unit's timeouts need no step: each
        tick run in between runs its state machine."""
        if self._origin is None:
            return -math.inf
        every = self.publish_every
        due = self._origin + -(-self._ticks // every) * every * TICK
        fresh = [t for t in self._fresh if t is not None]
        if fresh:
            due = min(due, min(fresh) + SAMPLE_WAIT_S)
        return due - EARLY_S

    def step(self, now: float, inputs: Inputs) -> dict[str, dict[str, float]]:
        if self._origin is None:
            self._origin = now
        # on its own clock: its last tick at or before ``now`` (to rounding), after each tick
        # skipped since the last. Not the nearest: a runner whose grid lies more than half a
        # tick after the unit's own (a unit resumed from a checkpoint by a new process) would
        # then step it just past each publication tick, which would run as a skipped one
        n = math.floor((now - self._origin) / TICK + 1e-6)
        if self._ticks < n:
            self._idle_ticks(n - self._ticks)
        return self._tick(self._origin + n * TICK, inputs)

    def _idle_ticks(self, count: int) -> None:
        """Ticks where nothing happens, in one call (``ticks.unit_ticks``): what
        :meth:`_tick` does there, with nothing to look at."""
        bcu, pn, command = self.bcu, self.pneumatics, self._command
        standstill = self.wsp.standstill if self.wsp is not None else False
        unit_ticks(
            bcu.cfg, bcu.b, bcu.trans, pn.cfg, pn.st, pn.cyl, pn.asv_code, pn.ctl, pn.epq,
            pn.epb, pn.asvq, pn.asvb, pn.substep, self._clock, self._origin, TICK, self._ticks,
            count, NO_COMMAND if command is None else command.mode.value,
            0.0 if command is None else command.demand_percent,
            0.0 if command is None else command.mass_kg, standstill,
        )  # fmt: skip
        bcu.collect_transitions()
        self._ticks += count

    def _tick(self, now: float, inputs: Inputs) -> dict[str, np.ndarray]:
        new_command = False
        for frame in inputs.frames:
            axle = self._axle_of.get(frame.name)
            if axle is not None:
                self._fresh[axle] = frame.timestamp
            elif frame.name == "BrakeCommand":
                new_command = True
        publish = self._ticks % self.publish_every == 0
        self._ticks += 1
        # validity changes with new frames or with time: looked at on either, at least
        # every publication period (far inside every timeout)
        if new_command or publish:
            self._refresh_command(inputs)
        sample_time = self._complete_sample(now)
        if sample_time is not None or publish:
            self._refresh_speeds(inputs)
        target = self._control(now)
        if sample_time is not None and self.wsp is not None:
            pn = self.pneumatics
            pressures = [pn.cylinder_kpa(i) for i in range(self.axles)]
            valves = self.wsp.update(
                sample_time,
                self._speeds,
                braking=target > 20.0,
                pressures=pressures,
                mass_kg=self.bcu.mass_kg,
            )
            for i, valve in enumerate(valves):
                pn.set_valve(i, valve)
        self._actuate(now, target)
        return self._outputs() if publish else {}

    def _control(self, now: float) -> float:
        """The brake control unit's step: the target cylinder pressure (kPa)."""
        standstill = self.wsp.standstill if self.wsp is not None else False
        return self.bcu.update(now, self._command, standstill)

    def _actuate(self, now: float, target: float) -> None:
        """The EP electronics towards ``target``, then the pneumatics up to ``now``."""
        pn = self.pneumatics
        unit_actuate(
            pn.cfg, pn.st, pn.cyl, pn.asv_code, pn.ctl, pn.epq, pn.epb, pn.asvq, pn.asvb,
            pn.substep, self._clock, now, target,
        )  # fmt: skip

    def _refresh_command(self, inputs: Inputs) -> None:
        valid = inputs.valid("BrakeCommand")
        if valid:
            s = inputs.latest("BrakeCommand").signals
            self._command = Command(self._mode_of[int(s["Mode"])], s["Demand"], s["CarMass"])
        else:
            if self.command_valid:
                self.command_invalid_events += 1
            self._command = None
        self.command_valid = valid

    def _refresh_speeds(self, inputs: Inputs) -> None:
        for i, name in enumerate(self.speed_names):
            ok = inputs.valid(name)
            signals = inputs.latest(name).signals if ok else None
            if ok:
                ok = int(signals["SensorStatus"]) != self._sensor_fault
            if ok:
                self._ever_valid[i] = True
            elif self.speed_valid[i]:
                self.speed_invalid_events += 1
            self.speed_valid[i] = ok
            self._speeds[i] = signals["Omega"] if ok else None

    def _complete_sample(self, now: float) -> float | None:
        """The WSP works on whole sets of axle speeds (the frames of one sample may straddle
        a tick): a set is complete when every axle with a valid speed has a new frame, or
        5 ms after its first frame if one is missing. Returns the set's time (the mean of
        the frames' own time stamps), or None while the set is not complete."""
        fresh = [t for t in self._fresh if t is not None]
        if not fresh:
            return None
        waiting = any(self._fresh[i] is None and self.speed_valid[i] for i in range(self.axles))
        if waiting and now - min(fresh) < SAMPLE_WAIT_S:
            return None
        self._fresh = [None] * self.axles
        return sum(fresh) / len(fresh)

    def _outputs(self) -> dict[str, np.ndarray]:
        pn = self.pneumatics
        valve_code = self._valve_code
        positions = pn.asv
        rows = self._pressure_rows
        pressure, valve, active = self._pressure_cols
        for i in range(self.axles):
            rows[i, pressure] = max(0.0, pn.cylinder_kpa(i))
            rows[i, valve] = valve_code[positions[i]]
            rows[i, active] = int(self.wsp is not None and self.wsp.active(i))
        state, target, supply, air = self._state_cols
        row = self._state_row
        row[state] = self._state_code[self.bcu.published_state]
        row[target] = max(0.0, self.bcu.target_kpa)
        row[supply] = max(0.0, pn.supply_kpa)
        row[air] = pn.air_consumed_nl
        return self._published

    def health(self) -> Health:
        flags = 0 if self.command_valid else 1
        for i, ok in enumerate(self.speed_valid):
            if not ok:
                flags |= 1 << (i + 1)
        if self.wsp is not None:
            if any(self.wsp.active(i) for i in range(self.axles)):
                flags |= 1 << 5
            if self.wsp.safety_trips:
                flags |= 1 << 6
        if self.bcu.state in (BcuState.EMERGENCY, BcuState.FAILSAFE):
            flags |= 1 << 7
        lost_axle = any(
            not ok and ever for ok, ever in zip(self.speed_valid, self._ever_valid, strict=True)
        )
        degraded = self.bcu.state == BcuState.FAILSAFE or lost_axle
        return Health(NodeState.DEGRADED if degraded else NodeState.RUNNING, flags)

    def stats(self) -> dict[str, object]:
        wsp = self.wsp
        return {
            "bcu_state": self.bcu.state.name,
            "failsafe_events": self.bcu.failsafe_events,
            "command_invalid_events": self.command_invalid_events,
            "speed_invalid_events": self.speed_invalid_events,
            "wsp_cycles": wsp.cycles if wsp else [],
            "wsp_vent_time_s": [a.vent_time for a in wsp.axles] if wsp else [],
            "wsp_safety_trips": wsp.safety_trips if wsp else 0,
            "air_consumed_nl": self.pneumatics.air_consumed_nl,
            "valves_filling": sum(1 for v in self.pneumatics.asv if v == FILL),
        }
