"""Pneumatics of the air braking unit, built like a pneumatic component library.

Network (pressures absolute inside, gauge at the interface)::

    main reservoir pipe --feed--> supply reservoir --EP inlet--> pilot chamber --EP exhaust--> atm
    supply reservoir --relay supply seat--> relay output --relay exhaust seat--> atm
    relay output --anti-slip valve i (fill)--> brake cylinder i --anti-slip valve i (vent)--> atm

* **Orifices** follow ISO 6358: mass flow ``C rho0 p_up sqrt(T0 / T) psi(r)`` with sonic
  conductance C, critical ratio b, ``psi = 1`` for ``r <= b`` and
  ``sqrt(1 - ((r - b) / (1 - b))^2)`` above; close to ``r = 1`` the flow becomes linear in
  the pressure drop (the laminar end of ISO 6358-1:2013), which keeps the equations non-stiff.
* **Volumes** hold ideal gas at constant temperature (a 1 s fill has time to shed its
  heat). The integrator moves masses, so air is conserved to rounding; each orifice's
  transfer per sub-step is capped at what equalises its two ends. A brake cylinder's volume
  grows while its piston takes up the slack against the return spring, which is what makes
  the first ~10 % of pressure slow (the dead time of a real unit).
* **EP valve**: an inlet and an exhaust solenoid on the pilot chamber, switched by the brake
  control electronics with a small hysteresis around the target pressure, each with a
  switching delay.
* **Relay valve**: its supply and exhaust seats open in proportion to the difference between
  pilot and output pressure beyond a dead band, so the output follows the pilot with the flow
  capacity of the big seats.
* **Anti-slip valve** per axle: FILL (cylinder connected to the relay output), HOLD (closed),
  VENT (cylinder to atmosphere), with a switching delay.

Air consumption is the free air drawn from the supply reservoir, in normal litres (0 degC,
101.325 kPa), which is how EN 15595 judges a WSP's air use.

The seats' conductances are sized to the configured response times by
:mod:`brake_unit_emulator.calibration`.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from bench.jit import kernel

P_ATM = 101_325.0  # Pa
T0 = 293.15  # K, ISO 6358 reference temperature
RHO0 = 1.185  # kg/m^3, ISO 6358 reference density (ANR)
R_AIR = 287.05  # J/(kg K)
RHO_NORMAL = 1.2922  # kg/m^3 at 0 degC and 101.325 kPa (normal litre)
LAMINAR_RATIO = 0.995  # above this pressure ratio the flow is linear in the drop


class Valve(enum.Enum):
    """Anti-slip valve position (on the bus: the ValveState VAL_ entry of its name)."""

    FILL = enum.auto()
    HOLD = enum.auto()
    VENT = enum.auto()


FILL, HOLD, VENT = Valve.FILL, Valve.HOLD, Valve.VENT


@kernel
def _psi(r: float, b: float) -> float:
    if r <= b:
        return 1.0
    if r >= 1.0:
        return 0.0
    if r > LAMINAR_RATIO:
        edge = (LAMINAR_RATIO - b) / (1.0 - b)
        return math.sqrt(1.0 - edge * edge) * (1.0 - r) / (1.0 - LAMINAR_RATIO)
    x = (r - b) / (1.0 - b)
    return math.sqrt(1.0 - x * x)


@kernel
def orifice_flow(conductance: float, critical_ratio: float, p_up: float, p_down: float) -> float:
    """ISO 6358 mass flow (kg/s) from ``p_up`` to ``p_down`` (absolute Pa); negative if reversed."""
    if p_up >= p_down:
        return conductance * RHO0 * p_up * _psi(p_down / p_up, critical_ratio)
    return -conductance * RHO0 * p_down * _psi(p_up / p_down, critical_ratio)


@dataclass(frozen=True)
class PneumaticConfig:
    """Parameters of the unit; conductances in m^3/(s Pa) (1e-8 = 1 dm^3/(s bar))."""

    main_reservoir_kpa: float = 900.0
    supply_volume_l: float = 100.0
    feed_conductance: float = 0.5e-8
    pilot_volume_l: float = 0.3
    ep_inlet_conductance: float = 0.25e-8
    ep_exhaust_conductance: float = 0.3e-8
    ep_hysteresis_kpa: float = 2.0
    solenoid_delay_s: float = 0.008
    relay_output_volume_l: float = 1.5
    relay_supply_conductance: float = 3.0e-8
    relay_exhaust_conductance: float = 3.0e-8
    relay_dead_band_kpa: float = 3.0
    relay_full_open_kpa: float = 30.0
    cylinder_dead_volume_l: float = 0.6
    cylinder_slack_volume_l: float = 0.35  # piston area x slack stroke
    spring_preload_kpa: float = 20.0
    spring_travel_kpa: float = 25.0  # pressure rise over the slack stroke
    asv_fill_conductance: float = 2.0e-8
    asv_vent_conductance: float = 2.0e-8
    asv_delay_s: float = 0.010
    critical_ratio: float = 0.3
    # response-time requirements the calibration sizes the seats for
    fill_time_90_s: float = 1.0
    release_time_s: float = 2.5
    asv_vent_time_s: float = 0.25
    asv_refill_time_s: float = 0.5
    calibration_pressure_kpa: float = 380.0


#: the configuration as numbers (``cfg[...]``), these fields of :class:`PneumaticConfig`
CONFIG_FIELDS = (
    "main_reservoir_kpa", "supply_volume_l", "feed_conductance", "pilot_volume_l",
    "ep_inlet_conductance", "ep_exhaust_conductance", "ep_hysteresis_kpa", "solenoid_delay_s",
    "relay_output_volume_l", "relay_supply_conductance", "relay_exhaust_conductance",
    "relay_dead_band_kpa", "relay_full_open_kpa", "cylinder_dead_volume_l",
    "cylinder_slack_volume_l", "spring_preload_kpa", "spring_travel_kpa",
    "asv_fill_conductance", "asv_vent_conductance", "asv_delay_s", "critical_ratio",
)  # fmt: skip
# each index found by its field's name, so the two cannot drift apart
C_MAIN = CONFIG_FIELDS.index("main_reservoir_kpa")
C_SUPPLY_VOLUME = CONFIG_FIELDS.index("supply_volume_l")
C_FEED = CONFIG_FIELDS.index("feed_conductance")
C_PILOT_VOLUME = CONFIG_FIELDS.index("pilot_volume_l")
C_EP_INLET = CONFIG_FIELDS.index("ep_inlet_conductance")
C_EP_EXHAUST = CONFIG_FIELDS.index("ep_exhaust_conductance")
C_EP_HYSTERESIS = CONFIG_FIELDS.index("ep_hysteresis_kpa")
C_SOLENOID_DELAY = CONFIG_FIELDS.index("solenoid_delay_s")
C_RELAY_VOLUME = CONFIG_FIELDS.index("relay_output_volume_l")
C_RELAY_SUPPLY = CONFIG_FIELDS.index("relay_supply_conductance")
C_RELAY_EXHAUST = CONFIG_FIELDS.index("relay_exhaust_conductance")
C_RELAY_DEAD_BAND = CONFIG_FIELDS.index("relay_dead_band_kpa")
C_RELAY_FULL_OPEN = CONFIG_FIELDS.index("relay_full_open_kpa")
C_CYL_DEAD = CONFIG_FIELDS.index("cylinder_dead_volume_l")
C_CYL_SLACK = CONFIG_FIELDS.index("cylinder_slack_volume_l")
C_SPRING_PRELOAD = CONFIG_FIELDS.index("spring_preload_kpa")
C_SPRING_TRAVEL = CONFIG_FIELDS.index("spring_travel_kpa")
C_ASV_FILL = CONFIG_FIELDS.index("asv_fill_conductance")
C_ASV_VENT = CONFIG_FIELDS.index("asv_vent_conductance")
C_ASV_DELAY = CONFIG_FIELDS.index("asv_delay_s")
C_CRITICAL_RATIO = CONFIG_FIELDS.index("critical_ratio")
#: the unit's state: ``st[...]`` (absolute Pa, kg; solenoids 0 / 1)
(P_SUPPLY, P_PILOT, P_RELAY, M_SUPPLY, M_PILOT, M_RELAY, EP_INLET, EP_EXHAUST, AIR_DRAWN,
 AIR_VENTED) = range(10)  # fmt: skip
ST_SIZE = 10
#: per cylinder: ``cyl[ROW, axle]``
CYL_P, CYL_M = range(2)
_FILL_CODE, _HOLD_CODE, _VENT_CODE = 1, 2, 3  # Valve values (enum.auto from 1)
#: the valves' control, ``ctl[...]``: the pneumatics' own time, the EP solenoids as
#: commanded (0 / 1; they follow after their delay)
CTL_T, CTL_EP_INLET, CTL_EP_EXHAUST = range(3)
CTL_SIZE = 3
#: switchings on their way, per queue (each is (time, value, value), ``q[lo:hi]`` with its
#: ``(lo, hi)``): a delay of 8-10 ms holds a handful at the 2 ms tick
QUEUE = 64


@kernel
def cylinder_volume_l(cfg: np.ndarray, p_abs: float) -> float:
    """A brake cylinder's volume: its piston takes up slack against the return spring."""
    above = (p_abs - P_ATM) * 1e-3 - cfg[C_SPRING_PRELOAD]
    travel = min(1.0, max(0.0, above / cfg[C_SPRING_TRAVEL]))
    return cfg[C_CYL_DEAD] + cfg[C_CYL_SLACK] * travel


@kernel
def cylinder_pressure(cfg: np.ndarray, mass: float) -> float:
    """Invert m = p V(p) / (R T) for a cylinder whose piston takes up slack."""
    rt = R_AIR * T0
    v_dead = 1e-3 * cfg[C_CYL_DEAD]
    v_slack = 1e-3 * cfg[C_CYL_SLACK]
    p_start = P_ATM + 1e3 * cfg[C_SPRING_PRELOAD]
    span = 1e3 * cfg[C_SPRING_TRAVEL]
    mrt = mass * rt
    p = mrt / v_dead
    if p <= p_start:
        return p
    p = mrt / (v_dead + v_slack)
    if p >= p_start + span:
        return p
    # on the slack stroke: (v_slack/span) p^2 + (v_dead - v_slack p_start/span) p = mRT
    a = v_slack / span
    b = v_dead - v_slack * p_start / span
    return (-b + math.sqrt(b * b + 4.0 * a * mrt)) / (2.0 * a)


@kernel
def _capacity(volume_l: float) -> float:
    """dm/dp of a fixed volume, kg/Pa."""
    return 1e-3 * volume_l / (R_AIR * T0)


@kernel
def cylinder_capacity(cfg: np.ndarray, p_abs: float) -> float:
    """dm/dp of a brake cylinder, kg/Pa (its volume grows on the slack stroke)."""
    rt = R_AIR * T0
    volume = cylinder_volume_l(cfg, p_abs)
    above = (p_abs - P_ATM) * 1e-3 - cfg[C_SPRING_PRELOAD]
    if 0.0 < above < cfg[C_SPRING_TRAVEL]:
        volume += cfg[C_CYL_SLACK] * p_abs / (1e3 * cfg[C_SPRING_TRAVEL])
    return 1e-3 * volume / rt


@kernel
def _transfer(
    h: float,
    b: float,
    conductance: float,
    p_up: float,
    cap_up: float,
    p_down: float,
    cap_down: float,
    to_atmosphere: bool,
) -> float:
    """Mass moved in ``h`` through one orifice, capped at what equalises its two ends."""
    if conductance <= 0.0 or p_up <= p_down:
        return 0.0
    dm = h * orifice_flow(conductance, b, p_up, p_down)
    if to_atmosphere:
        limit = (p_up - p_down) * cap_up
    else:
        limit = (p_up - p_down) / (1.0 / cap_up + 1.0 / cap_down)
    return dm if dm < limit else limit


@kernel
def pneumatic_step(
    cfg: np.ndarray, st: np.ndarray, cyl: np.ndarray, asv: np.ndarray, h: float
) -> None:
    """Move mass through every open orifice, each transfer capped so that it cannot carry
    its two ends past equal pressure; then the pressures from the new masses."""
    b = cfg[C_CRITICAL_RATIO]
    ps, pp, pr = st[P_SUPPLY], st[P_PILOT], st[P_RELAY]
    cap_s = _capacity(cfg[C_SUPPLY_VOLUME])
    cap_p = _capacity(cfg[C_PILOT_VOLUME])
    cap_r = _capacity(cfg[C_RELAY_VOLUME])
    p_main = P_ATM + 1e3 * cfg[C_MAIN]
    feed = _transfer(h, b, cfg[C_FEED], p_main, math.inf, ps, cap_s, False)
    ep_in = 0.0
    if st[EP_INLET] != 0.0:
        ep_in = _transfer(h, b, cfg[C_EP_INLET], ps, cap_s, pp, cap_p, False)
    ep_ex = 0.0
    if st[EP_EXHAUST] != 0.0:
        ep_ex = _transfer(h, b, cfg[C_EP_EXHAUST], pp, cap_p, P_ATM, 0.0, True)
    diff_kpa = (pp - pr) * 1e-3
    span = cfg[C_RELAY_FULL_OPEN] - cfg[C_RELAY_DEAD_BAND]
    opening = min(1.0, max(0.0, (abs(diff_kpa) - cfg[C_RELAY_DEAD_BAND]) / span))
    relay_in = relay_ex = 0.0
    if diff_kpa > 0.0:
        relay_in = _transfer(h, b, opening * cfg[C_RELAY_SUPPLY], ps, cap_s, pr, cap_r, False)
    elif diff_kpa < 0.0:
        relay_ex = _transfer(h, b, opening * cfg[C_RELAY_EXHAUST], pr, cap_r, P_ATM, 0.0, True)
    to_cylinders = 0.0
    vented = ep_ex + relay_ex
    for i in range(cyl.shape[1]):
        state = asv[i]
        if state == _HOLD_CODE:
            continue
        p = cyl[CYL_P, i]
        cap = cylinder_capacity(cfg, p)
        if state == _FILL_CODE:
            if pr >= p:
                dm = _transfer(h, b, cfg[C_ASV_FILL], pr, cap_r, p, cap, False)
            else:  # air flows back while the relay output is lower (release)
                dm = -_transfer(h, b, cfg[C_ASV_FILL], p, cap, pr, cap_r, False)
            to_cylinders += dm
        else:
            dm = -_transfer(h, b, cfg[C_ASV_VENT], p, cap, P_ATM, 0.0, True)
            vented -= dm
        cyl[CYL_M, i] += dm
        cyl[CYL_P, i] = cylinder_pressure(cfg, cyl[CYL_M, i])
    st[M_SUPPLY] += feed - ep_in - relay_in
    st[M_PILOT] += ep_in - ep_ex
    st[M_RELAY] += relay_in - relay_ex - to_cylinders
    rt = R_AIR * T0
    st[P_SUPPLY] = st[M_SUPPLY] * rt / (1e-3 * cfg[C_SUPPLY_VOLUME])
    st[P_PILOT] = st[M_PILOT] * rt / (1e-3 * cfg[C_PILOT_VOLUME])
    st[P_RELAY] = st[M_RELAY] * rt / (1e-3 * cfg[C_RELAY_VOLUME])
    st[AIR_DRAWN] += ep_in + relay_in
    st[AIR_VENTED] += vented


@kernel
def _push(q: np.ndarray, bounds: np.ndarray, t: float, x: float, y: float) -> None:
    """A switching at the end of its queue (moved to the buffer's start when it ends)."""
    lo, hi = int(bounds[0]), int(bounds[1])
    if hi == q.shape[0]:
        if lo == 0:
            raise ValueError("more valve switchings on their way than the queue holds")
        for k in range(hi - lo):
            for j in range(3):
                q[k, j] = q[lo + k, j]
        hi -= lo
        lo = 0
    q[hi, 0] = t
    q[hi, 1] = x
    q[hi, 2] = y
    bounds[0] = lo
    bounds[1] = hi + 1


@kernel
def ep_command(
    cfg: np.ndarray,
    st: np.ndarray,
    ctl: np.ndarray,
    epq: np.ndarray,
    epb: np.ndarray,
    target_kpa: float,
) -> None:
    """EP electronics: drive the solenoids towards a pilot pressure (gauge kPa), with the
    hysteresis; a change reaches the solenoids after their delay."""
    p = (st[P_PILOT] - P_ATM) * 1e-3
    inlet, exhaust = ctl[CTL_EP_INLET] != 0.0, ctl[CTL_EP_EXHAUST] != 0.0
    h = cfg[C_EP_HYSTERESIS]
    if p < target_kpa - h:
        inlet, exhaust = True, False
    elif p > target_kpa + h:
        inlet, exhaust = False, True
    elif (inlet and p >= target_kpa) or (exhaust and p <= target_kpa):
        inlet = exhaust = False
    if target_kpa <= 0.0:
        inlet, exhaust = False, True
    if inlet != (ctl[CTL_EP_INLET] != 0.0) or exhaust != (ctl[CTL_EP_EXHAUST] != 0.0):
        ctl[CTL_EP_INLET] = 1.0 if inlet else 0.0
        ctl[CTL_EP_EXHAUST] = 1.0 if exhaust else 0.0
        _push(epq, epb, ctl[CTL_T] + cfg[C_SOLENOID_DELAY], ctl[CTL_EP_INLET], ctl[CTL_EP_EXHAUST])


@kernel
def asv_command(
    cfg: np.ndarray,
    ctl: np.ndarray,
    asv_cmd: np.ndarray,
    asvq: np.ndarray,
    asvb: np.ndarray,
    axle: int,
    code: int,
) -> None:
    """An anti-slip valve command (a Valve value); it takes effect after its delay."""
    if code != asv_cmd[axle]:
        asv_cmd[axle] = code
        _push(asvq[axle], asvb[axle], ctl[CTL_T] + cfg[C_ASV_DELAY], code, 0.0)


@kernel
def pneumatics_advance(
    cfg: np.ndarray,
    st: np.ndarray,
    cyl: np.ndarray,
    asv: np.ndarray,
    ctl: np.ndarray,
    epq: np.ndarray,
    epb: np.ndarray,
    asvq: np.ndarray,
    asvb: np.ndarray,
    substep: float,
    dt: float,
) -> None:
    """Integrate ``dt`` seconds in sub-steps no longer than ``substep``; before each, the
    switchings that have come due."""
    steps = max(1, math.ceil(dt / substep - 1e-9))
    h = dt / steps
    for _ in range(steps):
        t = ctl[CTL_T]
        lo, hi = int(epb[0]), int(epb[1])
        while lo < hi and epq[lo, 0] <= t:
            st[EP_INLET], st[EP_EXHAUST] = epq[lo, 1], epq[lo, 2]
            lo += 1
        epb[0] = lo
        for i in range(asv.shape[0]):
            lo, hi = int(asvb[i, 0]), int(asvb[i, 1])
            while lo < hi and asvq[i, lo, 0] <= t:
                asv[i] = int(asvq[i, lo, 1])
                lo += 1
            asvb[i, 0] = lo
        pneumatic_step(cfg, st, cyl, asv, h)
        ctl[CTL_T] += h


class Pneumatics:
    """State and integrator of the unit's air system (explicit, sub-stepped, flow-limited).

    The state is flat numbers (``st``, ``cyl``, the valves' control and queues) integrated
    by the compiled :func:`pneumatics_advance`; the commands are kernels too
    (:func:`ep_command`, :func:`asv_command`), which the unit's ticks call in one."""

    def __init__(self, config: PneumaticConfig, axles: int, substep: float = 0.002) -> None:
        """``substep``: the explicit step, 2 ms: the fastest pneumatic time constants here
        (relay output with every seat open) are ~5 ms, and transfers are capped anyway."""
        self.config = c = config
        self.cfg = np.array([getattr(config, name) for name in CONFIG_FIELDS], np.float64)
        self.axles = axles
        self.substep = substep
        self.st = np.zeros(ST_SIZE)
        self.cyl = np.zeros((2, axles))
        self.st[P_SUPPLY] = P_ATM + 1e3 * c.main_reservoir_kpa
        self.st[P_PILOT] = self.st[P_RELAY] = P_ATM
        self.cyl[CYL_P] = P_ATM
        self._sync_masses()
        self.ctl = np.zeros(CTL_SIZE)
        self.epq, self.epb = np.zeros((QUEUE, 3)), np.zeros(2)
        self.asv_code = np.full(axles, FILL.value, dtype=np.int64)  # valve positions
        self.asv_cmd = np.full(axles, FILL.value, dtype=np.int64)  # as commanded
        self.asvq, self.asvb = np.zeros((axles, QUEUE, 3)), np.zeros((axles, 2))

    @property
    def t(self) -> float:
        """The pneumatics' own time, s (from 0 at construction)."""
        return float(self.ctl[CTL_T])

    @property
    def asv(self) -> list[Valve]:
        """The anti-slip valves' positions."""
        return [Valve(int(code)) for code in self.asv_code]

    p_supply = property(lambda self: float(self.st[P_SUPPLY]))
    p_pilot = property(lambda self: float(self.st[P_PILOT]))
    p_relay = property(lambda self: float(self.st[P_RELAY]))
    ep_inlet = property(lambda self: bool(self.st[EP_INLET]))
    ep_exhaust = property(lambda self: bool(self.st[EP_EXHAUST]))
    air_drawn_kg = property(lambda self: float(self.st[AIR_DRAWN]))
    air_vented_kg = property(lambda self: float(self.st[AIR_VENTED]))
    #: absolute cylinder pressures, Pa (a view of the state)
    p_cyl = property(lambda self: self.cyl[CYL_P])

    def _sync_masses(self) -> None:
        """Gas masses from the pressures (after construction or a direct state change)."""
        c, st = self.config, self.st
        rt = R_AIR * T0
        st[M_SUPPLY] = st[P_SUPPLY] * 1e-3 * c.supply_volume_l / rt
        st[M_PILOT] = st[P_PILOT] * 1e-3 * c.pilot_volume_l / rt
        st[M_RELAY] = st[P_RELAY] * 1e-3 * c.relay_output_volume_l / rt
        for i in range(self.axles):
            p = self.cyl[CYL_P, i]
            self.cyl[CYL_M, i] = p * 1e-3 * cylinder_volume_l(self.cfg, p) / rt

    # -- commands -----------------------------------------------------------------------

    def set_pilot_target(self, target_kpa: float) -> None:
        """EP electronics: drive the solenoids towards a pilot pressure (gauge kPa)."""
        ep_command(self.cfg, self.st, self.ctl, self.epq, self.epb, target_kpa)

    def set_valve(self, axle: int, state: Valve) -> None:
        """Anti-slip valve command (FILL, HOLD, VENT); takes effect after its delay."""
        asv_command(self.cfg, self.ctl, self.asv_cmd, self.asvq, self.asvb, axle, state.value)

    # -- starting states ------------------------------------------------------------------

    def settle(self, kpa: float) -> None:
        """Pilot, relay output and every cylinder at ``kpa`` (gauge), as after a long
        application; the supply reservoir keeps its pressure."""
        p = P_ATM + 1e3 * kpa
        self.st[P_PILOT] = self.st[P_RELAY] = p
        self.cyl[CYL_P] = p
        self._sync_masses()

    def set_cylinder_kpa(self, axle: int, kpa: float) -> None:
        """Put one cylinder at ``kpa`` (gauge), its air with it."""
        self.cyl[CYL_P, axle] = P_ATM + 1e3 * kpa
        self._sync_masses()

    # -- outputs --------------------------------------------------------------------------

    def cylinder_kpa(self, axle: int) -> float:
        return (float(self.cyl[CYL_P, axle]) - P_ATM) * 1e-3

    @property
    def supply_kpa(self) -> float:
        return (self.p_supply - P_ATM) * 1e-3

    @property
    def air_consumed_nl(self) -> float:
        """Free air drawn from the supply reservoir, normal litres."""
        return 1e3 * self.air_drawn_kg / RHO_NORMAL

    def stored_air_kg(self) -> float:
        """Air above atmospheric held in the pilot, relay output and cylinders."""
        c = self.config
        rt = R_AIR * T0
        total = (self.p_pilot - P_ATM) * 1e-3 * c.pilot_volume_l / rt
        total += (self.p_relay - P_ATM) * 1e-3 * c.relay_output_volume_l / rt
        for p in self.p_cyl:
            total += (p * cylinder_volume_l(self.cfg, p) - P_ATM * c.cylinder_dead_volume_l) * (
                1e-3 / rt
            )
        return float(total)

    # -- integration ----------------------------------------------------------------------

    def advance(self, dt: float) -> None:
        """Integrate ``dt`` seconds in sub-steps no longer than ``substep``."""
        pneumatics_advance(
            self.cfg, self.st, self.cyl, self.asv_code, self.ctl, self.epq, self.epb, self.asvq,
            self.asvb, self.substep, dt,
        )  # fmt: skip

    def warm(self) -> None:
        """Load the compiled kernels now (on copies of the state: nothing changes)."""
        copies = [a.copy() for a in (self.st, self.cyl, self.asv_code, self.ctl, self.epq)]
        queues = [a.copy() for a in (self.epb, self.asvq, self.asvb)]
        st, cyl, asv, ctl, epq = copies
        epb, asvq, asvb = queues
        ep_command(self.cfg, st, ctl, epq, epb, 0.0)
        asv_command(self.cfg, ctl, self.asv_cmd.copy(), asvq, asvb, 0, FILL.value)
        pneumatics_advance(self.cfg, st, cyl, asv, ctl, epq, epb, asvq, asvb, self.substep, 0.0)
