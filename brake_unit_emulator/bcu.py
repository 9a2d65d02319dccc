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
import math
from dataclasses import dataclass, fields

import numpy as np

from bench.jit import kernel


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
    """A valid brake command (numbers as floats: the kernels are compiled for floats, and
    a decoded integer signal, such as the DBC's CarMass, would compile another version
    on the first call of a run)."""

    mode: Mode
    demand_percent: float
    mass_kg: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "demand_percent", float(self.demand_percent))
        object.__setattr__(self, "mass_kg", float(self.mass_kg))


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


#: the configuration as numbers, ``cfg[...]``: these fields of :class:`BcuConfig` (every one)
CONFIG_FIELDS = (
    "axles", "newton_per_kpa", "nominal_pad_friction", "max_pressure_kpa", "full_mass_kg",
    "emergency_decel", "service_decel_max", "service_jerk", "command_timeout_s",
    "startup_timeout_s",
)  # fmt: skip
# each index found by its field's name, so the two cannot drift apart
K_AXLES = CONFIG_FIELDS.index("axles")
K_NEWTON_PER_KPA = CONFIG_FIELDS.index("newton_per_kpa")
K_PAD_FRICTION = CONFIG_FIELDS.index("nominal_pad_friction")
K_MAX_PRESSURE = CONFIG_FIELDS.index("max_pressure_kpa")
K_FULL_MASS = CONFIG_FIELDS.index("full_mass_kg")
K_EMERGENCY_DECEL = CONFIG_FIELDS.index("emergency_decel")
K_SERVICE_DECEL_MAX = CONFIG_FIELDS.index("service_decel_max")
K_SERVICE_JERK = CONFIG_FIELDS.index("service_jerk")
K_COMMAND_TIMEOUT = CONFIG_FIELDS.index("command_timeout_s")
K_STARTUP_TIMEOUT = CONFIG_FIELDS.index("startup_timeout_s")
# the state, ``b[...]`` (NaN times: none yet); the state machine's state is a BcuState value
(B_STATE, B_TARGET, B_DEMAND, B_MASS, B_T_START, B_LAST_VALID, B_T_PREV, B_FAILSAFE_EVENTS,
 B_UNLIMITED, B_TRANSITIONS) = range(10)  # fmt: skip
B_SIZE = 10
#: transitions a kernel call may record (``trans[k] = (time, from, to)``) before the caller
#: collects them: a tick makes one at most
TRANSITION_ROWS = 64
_RELEASE, _SERVICE, _EMERGENCY, _FAILSAFE, _INIT = (s.value for s in BcuState)
#: a tick without a valid command, for the kernels' ``mode``
NO_COMMAND = 0
_MODE_SERVICE, _MODE_EMERGENCY = Mode.SERVICE.value, Mode.EMERGENCY.value


@kernel
def pressure_for(cfg: np.ndarray, decel: float, mass_kg: float) -> float:
    """The cylinder pressure (kPa) that brakes ``mass_kg`` at ``decel`` m/s^2 (load
    weighing), capped at the maximum."""
    force_per_axle = decel * mass_kg / cfg[K_AXLES]
    pressure = force_per_axle / (cfg[K_NEWTON_PER_KPA] * cfg[K_PAD_FRICTION])
    return cfg[K_MAX_PRESSURE] if cfg[K_MAX_PRESSURE] < pressure else pressure


@kernel
def _next_state(state: int, mode: int, demand_percent: float, lost: bool, standstill: bool) -> int:
    if mode == _MODE_EMERGENCY:
        return _EMERGENCY
    if mode == NO_COMMAND:
        if lost and (state in (_INIT, _RELEASE, _SERVICE)):
            return _FAILSAFE
        return state
    wanted = _SERVICE if mode == _MODE_SERVICE and demand_percent > 0.0 else _RELEASE
    if state in (_EMERGENCY, _FAILSAFE):
        return wanted if standstill else state
    return wanted


@kernel
def bcu_update(
    cfg: np.ndarray,
    b: np.ndarray,
    trans: np.ndarray,
    now: float,
    mode: int,
    demand_percent: float,
    command_mass_kg: float,
    standstill: bool,
) -> float:
    """Advance the FSM with the latest valid command (``mode`` a Mode value, or
    :data:`NO_COMMAND`); return the rate-limited target cylinder pressure (kPa). A
    transition is recorded in ``trans`` (``b[B_TRANSITIONS]`` of them wait there)."""
    if math.isnan(b[B_T_START]):
        b[B_T_START] = now
    if mode != NO_COMMAND:
        b[B_LAST_VALID] = now
        b[B_MASS] = command_mass_kg
    last = b[B_LAST_VALID]
    if math.isnan(last):
        lost = now - b[B_T_START] > cfg[K_STARTUP_TIMEOUT]
    else:
        lost = now - last > cfg[K_COMMAND_TIMEOUT]
    state = int(b[B_STATE])
    new = _next_state(state, mode, demand_percent, lost, standstill)
    if new != state:
        if new == _FAILSAFE:
            b[B_FAILSAFE_EVENTS] += 1.0
        if state in (_EMERGENCY, _FAILSAFE):
            b[B_UNLIMITED] = 1.0
        k = int(b[B_TRANSITIONS])
        if k == trans.shape[0]:
            raise ValueError("more BCU transitions than a call may record")
        trans[k, 0], trans[k, 1], trans[k, 2] = now, state, new
        b[B_TRANSITIONS] = k + 1
        b[B_STATE] = new
        state = new
    mass = b[B_MASS]
    if state in (_EMERGENCY, _FAILSAFE):
        demand = pressure_for(cfg, cfg[K_EMERGENCY_DECEL], mass)
    elif state == _SERVICE and mode != NO_COMMAND:
        share = demand_percent if demand_percent > 0.0 else 0.0
        share = share if share < 100.0 else 100.0
        demand = pressure_for(cfg, cfg[K_SERVICE_DECEL_MAX] * share / 100.0, mass)
    elif state == _SERVICE:
        demand = b[B_DEMAND]  # command briefly missing: keep the service level
    else:
        demand = 0.0
    b[B_DEMAND] = demand
    dt = 0.0 if math.isnan(b[B_T_PREV]) else now - b[B_T_PREV]
    b[B_T_PREV] = now
    if state in (_EMERGENCY, _FAILSAFE) or b[B_UNLIMITED] != 0.0:
        b[B_TARGET] = demand  # a safety braking, or its release at standstill
        b[B_UNLIMITED] = 0.0
    else:
        rate = cfg[K_SERVICE_JERK] * pressure_for(cfg, 1.0, mass)  # kPa/s
        step = rate * dt
        change = demand - b[B_TARGET]
        change = change if change < step else step
        b[B_TARGET] += change if change > -step else -step
    return b[B_TARGET]


def config_vector(config: BcuConfig) -> np.ndarray:
    """``config`` as the kernels read it (``cfg[K_...]``); a field of BcuConfig that
    :data:`CONFIG_FIELDS` leaves out is a programming error, said at once."""
    missing = {f.name for f in fields(config)} - set(CONFIG_FIELDS)
    if missing:
        raise TypeError(f"BcuConfig fields the kernels do not read: {sorted(missing)}")
    return np.array([getattr(config, name) for name in CONFIG_FIELDS], np.float64)


class BrakeControlUnit:
    """Pure: feed it the time, the latest valid command (or None) and standstill. The state
    is flat numbers (``b``) moved by the compiled :func:`bcu_update`, which the unit's
    ticks call too."""

    def __init__(self, config: BcuConfig) -> None:
        self.config = config
        self.cfg = config_vector(config)
        self.b = np.zeros(B_SIZE)
        self.b[B_STATE] = _INIT
        self.b[B_MASS] = config.full_mass_kg
        self.b[B_T_START] = self.b[B_LAST_VALID] = self.b[B_T_PREV] = math.nan
        self.trans = np.zeros((TRANSITION_ROWS, 3))
        self.transitions: list[tuple[float, BcuState, BcuState]] = []

    state = property(lambda self: BcuState(int(self.b[B_STATE])))
    target_kpa = property(lambda self: float(self.b[B_TARGET]))
    demand_kpa = property(lambda self: float(self.b[B_DEMAND]))
    mass_kg = property(lambda self: float(self.b[B_MASS]))
    failsafe_events = property(lambda self: int(self.b[B_FAILSAFE_EVENTS]))

    def pressure_for(self, decel: float, mass_kg: float) -> float:
        return float(pressure_for(self.cfg, decel, mass_kg))

    def update(self, now: float, command: Command | None, standstill: bool) -> float:
        """Advance the FSM; return the rate-limited target cylinder pressure (kPa)."""
        if command is None:
            target = bcu_update(self.cfg, self.b, self.trans, now, NO_COMMAND, 0.0, 0.0, standstill)
        else:
            target = bcu_update(
                self.cfg, self.b, self.trans, now, command.mode.value, command.demand_percent,
                command.mass_kg, standstill,
            )  # fmt: skip
        if self.b[B_TRANSITIONS]:
            self.collect_transitions()
        return float(target)

    def collect_transitions(self) -> None:
        """Into :attr:`transitions`, the ones the kernels recorded since the last call."""
        for k in range(int(self.b[B_TRANSITIONS])):
            t, old, new = self.trans[k]
            self.transitions.append((float(t), BcuState(int(old)), BcuState(int(new))))
        self.b[B_TRANSITIONS] = 0.0

    @property
    def published_state(self) -> BcuState:
        """The state for the record: INIT keeps the brakes released, so it reads RELEASE."""
        return BcuState.RELEASE if self.state == BcuState.INIT else self.state
