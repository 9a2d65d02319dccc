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


class Pneumatics:
    """State and integrator of the unit's air system (explicit, sub-stepped, flow-limited)."""

    def __init__(self, config: PneumaticConfig, axles: int = 4, substep: float = 0.002) -> None:
        """``substep``: the explicit step, 2 ms: the fastest pneumatic time constants here
        (relay output with every seat open) are ~5 ms, and transfers are capped anyway."""
        self.config = c = config
        self.axles = axles
        self.substep = substep
        self.p_supply = P_ATM + 1e3 * c.main_reservoir_kpa
        self.p_pilot = P_ATM
        self.p_relay = P_ATM
        self.p_cyl = [P_ATM] * axles
        self._sync_masses()
        self.ep_inlet = self.ep_exhaust = False  # solenoid positions
        self._ep_cmd = (False, False)
        self._ep_pending: list[tuple[float, tuple[bool, bool]]] = []
        self.asv = [FILL] * axles  # valve positions
        self._asv_pending: list[list[tuple[float, int]]] = [[] for _ in range(axles)]
        self._asv_cmd = [FILL] * axles
        self.t = 0.0
        self.air_drawn_kg = 0.0
        self.air_vented_kg = 0.0

    def _sync_masses(self) -> None:
        """Gas masses from the pressures (after construction or a direct state change)."""
        c = self.config
        rt = R_AIR * T0
        self.m_supply = self.p_supply * 1e-3 * c.supply_volume_l / rt
        self.m_pilot = self.p_pilot * 1e-3 * c.pilot_volume_l / rt
        self.m_relay = self.p_relay * 1e-3 * c.relay_output_volume_l / rt
        self.m_cyl = [p * 1e-3 * self._cylinder_volume_l(p) / rt for p in self.p_cyl]

    # -- commands -----------------------------------------------------------------------

    def set_pilot_target(self, target_kpa: float) -> None:
        """EP electronics: drive the solenoids towards a pilot pressure (gauge kPa)."""
        c = self.config
        p = (self.p_pilot - P_ATM) * 1e-3
        inlet, exhaust = self._ep_cmd
        h = c.ep_hysteresis_kpa
        if p < target_kpa - h:
            inlet, exhaust = True, False
        elif p > target_kpa + h:
            inlet, exhaust = False, True
        elif (inlet and p >= target_kpa) or (exhaust and p <= target_kpa):
            inlet = exhaust = False
        if target_kpa <= 0.0:
            inlet, exhaust = False, True
        if (inlet, exhaust) != self._ep_cmd:
            self._ep_cmd = (inlet, exhaust)
            self._ep_pending.append((self.t + c.solenoid_delay_s, (inlet, exhaust)))

    def set_valve(self, axle: int, state: int) -> None:
        """Anti-slip valve command (FILL, HOLD, VENT); takes effect after its delay."""
        if state != self._asv_cmd[axle]:
            self._asv_cmd[axle] = state
            self._asv_pending[axle].append((self.t + self.config.asv_delay_s, state))

    # -- starting states ------------------------------------------------------------------

    def settle(self, kpa: float) -> None:
        """Pilot, relay output and every cylinder at ``kpa`` (gauge), as after a long
        application; the supply reservoir keeps its pressure."""
        p = P_ATM + 1e3 * kpa
        self.p_pilot = self.p_relay = p
        self.p_cyl = [p] * self.axles
        self._sync_masses()

    def set_cylinder_kpa(self, axle: int, kpa: float) -> None:
        """Put one cylinder at ``kpa`` (gauge), its air with it."""
        self.p_cyl[axle] = P_ATM + 1e3 * kpa
        self._sync_masses()

    # -- outputs --------------------------------------------------------------------------

    def cylinder_kpa(self, axle: int) -> float:
        return (self.p_cyl[axle] - P_ATM) * 1e-3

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
            total += (p * self._cylinder_volume_l(p) - P_ATM * c.cylinder_dead_volume_l) * (
                1e-3 / rt
            )
        return total

    # -- integration ----------------------------------------------------------------------

    def advance(self, dt: float) -> None:
        """Integrate ``dt`` seconds in sub-steps no longer than ``substep``."""
        steps = max(1, math.ceil(dt / self.substep - 1e-9))
        h = dt / steps
        for _ in range(steps):
            self._actuate()
            self._step(h)
            self.t += h

    def _actuate(self) -> None:
        t = self.t
        pending = self._ep_pending
        while pending and pending[0][0] <= t:
            self.ep_inlet, self.ep_exhaust = pending.pop(0)[1]
        for i, queue in enumerate(self._asv_pending):
            while queue and queue[0][0] <= t:
                self.asv[i] = queue.pop(0)[1]

    def _cylinder_volume_l(self, p_abs: float) -> float:
        c = self.config
        above = (p_abs - P_ATM) * 1e-3 - c.spring_preload_kpa
        travel = min(1.0, max(0.0, above / c.spring_travel_kpa))
        return c.cylinder_dead_volume_l + c.cylinder_slack_volume_l * travel

    def _cylinder_pressure(self, mass: float) -> float:
        """Invert m = p V(p) / (R T) for a cylinder whose piston takes up slack."""
        c = self.config
        rt = R_AIR * T0
        v_dead = 1e-3 * c.cylinder_dead_volume_l
        v_slack = 1e-3 * c.cylinder_slack_volume_l
        p_start = P_ATM + 1e3 * c.spring_preload_kpa
        span = 1e3 * c.spring_travel_kpa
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

    def _capacity(self, p_abs: float, volume_l: float | None) -> float:
        """dm/dp of a node, kg/Pa (``volume_l`` None: a cylinder)."""
        rt = R_AIR * T0
        if volume_l is not None:
            return 1e-3 * volume_l / rt
        c = self.config
        volume = self._cylinder_volume_l(p_abs)
        above = (p_abs - P_ATM) * 1e-3 - c.spring_preload_kpa
        if 0.0 < above < c.spring_travel_kpa:
            volume += c.cylinder_slack_volume_l * p_abs / (1e3 * c.spring_travel_kpa)
        return 1e-3 * volume / rt

    def _step(self, h: float) -> None:
        """Move mass through every open orifice, each transfer capped so that it cannot
        carry its two ends past equal pressure; then the pressures from the new masses."""
        c = self.config
        b = c.critical_ratio
        ps, pp, pr = self.p_supply, self.p_pilot, self.p_relay
        cap_s = self._capacity(ps, c.supply_volume_l)
        cap_p = self._capacity(pp, c.pilot_volume_l)
        cap_r = self._capacity(pr, c.relay_output_volume_l)

        def transfer(
            conductance: float, p_up: float, cap_up: float, p_down: float, cap_down: float | None
        ) -> float:
            if conductance <= 0.0 or p_up <= p_down:
                return 0.0
            dm = h * orifice_flow(conductance, b, p_up, p_down)
            if cap_down is None:  # to atmosphere
                limit = (p_up - p_down) * cap_up
            else:
                limit = (p_up - p_down) / (1.0 / cap_up + 1.0 / cap_down)
            return dm if dm < limit else limit

        p_main = P_ATM + 1e3 * c.main_reservoir_kpa
        feed = transfer(c.feed_conductance, p_main, math.inf, ps, cap_s)
        ep_in = transfer(c.ep_inlet_conductance, ps, cap_s, pp, cap_p) if self.ep_inlet else 0.0
        ep_ex = (
            transfer(c.ep_exhaust_conductance, pp, cap_p, P_ATM, None) if self.ep_exhaust else 0.0
        )
        diff_kpa = (pp - pr) * 1e-3
        span = c.relay_full_open_kpa - c.relay_dead_band_kpa
        opening = min(1.0, max(0.0, (abs(diff_kpa) - c.relay_dead_band_kpa) / span))
        relay_in = relay_ex = 0.0
        if diff_kpa > 0.0:
            relay_in = transfer(opening * c.relay_supply_conductance, ps, cap_s, pr, cap_r)
        elif diff_kpa < 0.0:
            relay_ex = transfer(opening * c.relay_exhaust_conductance, pr, cap_r, P_ATM, None)
        to_cylinders = 0.0
        vented = ep_ex + relay_ex
        for i in range(self.axles):
            state = self.asv[i]
            if state == HOLD:
                continue
            p = self.p_cyl[i]
            cap = self._capacity(p, None)
            if state == FILL:
                if pr >= p:
                    dm = transfer(c.asv_fill_conductance, pr, cap_r, p, cap)
                else:  # air flows back while the relay output is lower (release)
                    dm = -transfer(c.asv_fill_conductance, p, cap, pr, cap_r)
                to_cylinders += dm
            else:
                dm = -transfer(c.asv_vent_conductance, p, cap, P_ATM, None)
                vented -= dm
            self.m_cyl[i] += dm
            self.p_cyl[i] = self._cylinder_pressure(self.m_cyl[i])
        self.m_supply += feed - ep_in - relay_in
        self.m_pilot += ep_in - ep_ex
        self.m_relay += relay_in - relay_ex - to_cylinders
        rt = R_AIR * T0
        self.p_supply = self.m_supply * rt / (1e-3 * c.supply_volume_l)
        self.p_pilot = self.m_pilot * rt / (1e-3 * c.pilot_volume_l)
        self.p_relay = self.m_relay * rt / (1e-3 * c.relay_output_volume_l)
        self.air_drawn_kg += ep_in + relay_in
        self.air_vented_kg += vented
