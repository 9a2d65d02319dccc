"""Brake control unit: a finite state machine from brake command to target cylinder pressure.

States and transitions (``cmd`` is the latest valid BrakeCommand; "lost" means no valid
command for ``command_timeout_s``; "standstill" comes from the WSP reference speed):

===========  ==========================================  ===========
from         event                                        to
===========  ==========================================  ===========
INIT         valid cmd                                    cmd's state
INIT         no valid cmd for ``startup_timeout_s``       FAILSAFE
RELEASE      cmd Service with demand > 0                  SERVICE
SERVICE      cmd Release, or Service with demand 0        RELEASE
RELEASE,     cmd Emergency                                EMERGENCY
SERVICE
RELEASE,     command lost                                 FAILSAFE
SERVICE
EMERGENCY    cmd Release / Service and standstill         RELEASE / SERVICE
EMERGENCY    cmd Release / Service while moving           EMERGENCY (latched)
FAILSAFE     valid cmd and standstill                     cmd's state
FAILSAFE     valid cmd while moving                       FAILSAFE (latched)
FAILSAFE     cmd Emergency                                EMERGENCY
===========  ==========================================  ===========

Emergency and fail-safe braking latch until the train stands still: a braking that was
started for safety is never released at speed. INIT keeps the brakes released while the
bench starts up (the driver's controller comes up with the other nodes).

Load weighing: target pressure = a M / (n K_kPa phi_nom), with a the demanded deceleration
(emergency 1.2 m/s^2, service demand % of 0.8 m/s^2), M the car mass of the command (last
valid value, or the full mass if none: braking for the heaviest case), n axles, K_kPa the
clamping force per kPa of eq. (2) and phi_nom the nominal pad friction; capped at the maximum
cylinder pressure. Service changes are jerk limited (a pressure rate equivalent to
``service_jerk`` m/s^3); emergency and fail-safe steps are not (the pneumatics limit them).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


class Mode(enum.Enum):
    """What a brake command asks for (on the bus: the BrakeCommand Mode of its name)."""

    RELEASE = enum.auto()
    SERVICE = enum.auto()
    EMERGENCY = enum.auto()


class BcuState(enum.Enum):
    """The FSM's state (on the bus: the BrakeControlState FsmState of its name; INIT is
    published as RELEASE, see :attr:`BrakeControlUnit.published_state`)."""

    RELEASE = enum.auto()
    SERVICE = enum.auto()
    EMERGENCY = enum.auto()
    FAILSAFE = enum.auto()
    INIT = enum.auto()


@dataclass(frozen=True)
class Command:
    mode: Mode
    demand_percent: float
    mass_kg: float


@dataclass(frozen=True)
class BcuConfig:
    axles: int
    newton_per_kpa: float  # pad clamping force per kPa, eq. (2) without phi
    nominal_pad_friction: float
    max_pressure_kpa: float
    full_mass_kg: float
    emergency_decel: float = 1.2
    service_decel_max: float = 0.8
    service_jerk: float = 0.75  # m/s^3
    command_timeout_s: float = 0.1
    startup_timeout_s: float = 5.0


class BrakeControlUnit:
    """Pure: feed it the time, the latest valid command (or None) and standstill."""

    def __init__(self, config: BcuConfig) -> None:
        self.config = config
        self.state = BcuState.INIT
        self.target_kpa = 0.0
        self.demand_kpa = 0.0
        self.mass_kg = config.full_mass_kg
        self._t_start: float | None = None
        self._last_valid: float | None = None
        self._t_prev: float | None = None
        self.failsafe_events = 0
        self._unlimited = False
        self.transitions: list[tuple[float, BcuState, BcuState]] = []

    def pressure_for(self, decel: float, mass_kg: float) -> float:
        c = self.config
        force_per_axle = decel * mass_kg / c.axles
        pressure = force_per_axle / (c.newton_per_kpa * c.nominal_pad_friction)
        return min(pressure, c.max_pressure_kpa)

    def update(self, now: float, command: Command | None, standstill: bool) -> float:
        """Advance the FSM; return the rate-limited target cylinder pressure (kPa)."""
        c = self.config
        if self._t_start is None:
            self._t_start = now
        if command is not None:
            self._last_valid = now
            self.mass_kg = command.mass_kg
        lost = (self._last_valid is None and now - self._t_start > c.startup_timeout_s) or (
            self._last_valid is not None and now - self._last_valid > c.command_timeout_s
        )
        self._transition(now, self._next_state(command, lost, standstill))
        # demanded pressure of the state
        if self.state in (BcuState.EMERGENCY, BcuState.FAILSAFE):
            demand = self.pressure_for(c.emergency_decel, self.mass_kg)
        elif self.state == BcuState.SERVICE and command is not None:
            decel = c.service_decel_max * min(100.0, max(0.0, command.demand_percent)) / 100.0
            demand = self.pressure_for(decel, self.mass_kg)
        elif self.state == BcuState.SERVICE:
            demand = self.demand_kpa  # command briefly missing: keep the service level
        else:
            demand = 0.0
        self.demand_kpa = demand
        dt = 0.0 if self._t_prev is None else now - self._t_prev
        self._t_prev = now
        if self.state in (BcuState.EMERGENCY, BcuState.FAILSAFE) or self._unlimited:
            self.target_kpa = demand  # a safety braking, or its release at standstill
            self._unlimited = False
        else:
            rate = c.service_jerk * self.pressure_for(1.0, self.mass_kg)  # kPa/s
            step = rate * dt
            self.target_kpa += max(-step, min(step, demand - self.target_kpa))
        return self.target_kpa

    def _next_state(self, command: Command | None, lost: bool, standstill: bool) -> BcuState:
        state = self.state
        if command is not None and command.mode == Mode.EMERGENCY:
            return BcuState.EMERGENCY
        if command is None:
            if lost and state in (BcuState.INIT, BcuState.RELEASE, BcuState.SERVICE):
                return BcuState.FAILSAFE
            return state
        wanted = _state_for(command)
        if state in (BcuState.EMERGENCY, BcuState.FAILSAFE):
            return wanted if standstill else state
        return wanted

    def _transition(self, now: float, new: BcuState) -> None:
        if new != self.state:
            if new == BcuState.FAILSAFE:
                self.failsafe_events += 1
            if self.state in (BcuState.EMERGENCY, BcuState.FAILSAFE):
                self._unlimited = True
            self.transitions.append((now, self.state, new))
            self.state = new

    @property
    def published_state(self) -> BcuState:
        """The state for the record: INIT keeps the brakes released, so it reads RELEASE."""
        return BcuState.RELEASE if self.state == BcuState.INIT else self.state


def _state_for(command: Command) -> BcuState:
    if command.mode == Mode.SERVICE and command.demand_percent > 0.0:
        return BcuState.SERVICE
    if command.mode == Mode.EMERGENCY:
        return BcuState.EMERGENCY
    return BcuState.RELEASE
