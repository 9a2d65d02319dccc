"""Longitudinal braking dynamics of one car: body plus wheelsets, at a fixed step.

    wheelset i:  I_w dw_i/dt = R_i (F_i - F_b,i)         (seed eq. 3)
    car body:    M dv/dt     = -sum F_i - F_res

Stiffness: the creep force reacts to the slip velocity w = v - omega R with a slope of about
(2 n K / pi)(kA + kS) / v, so the wheelset's eigenvalue grows like 1/v and explicit Euler at
1 ms goes unstable below a few m/s (about 4 m/s for the high-adhesion set). Each step here is
a linearised backward-Euler step of the coupled body + wheelset system: the creep force is
expanded to first order in the unknown speed changes, which gives one scalar equation for
the body (Sherman-Morrison on the arrow-shaped Jacobian), then each wheel in closed form.
Negative slopes (the falling branch) are not stiff and are treated explicitly.

A wheel cannot turn backwards: where the step would reverse it, the brake holds it at zero
(static friction up to F_b) and the body equation is solved again with that wheel fixed. At
standstill with the brake applied everything stays at rest.

The forces reported for a step are the ones the integrator applied: the linearised creep
force, and the brake and resistance forces that close each momentum balance exactly. Work
and losses are accumulated with the step's mean velocities, so kinetic energy lost equals
brake work + creep losses + resistance work to rounding.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from plant.adhesion import AdhesionProfile
from plant.polach import PeakTable, PolachParams, creep_force_and_slope

#: Below this train speed the creep is referred to it instead of v (creep is w / v).
MIN_REFERENCE_SPEED = 0.1


class Train:
    """State and integrator of one car. Pure: call :meth:`step` with the cylinder pressures."""

    def __init__(
        self,
        *,
        mass: float,
        wheel_radii: Sequence[float],
        inertia: float,
        normal_force: float,
        contact_stiffness: float,
        contacts: int,
        brake_force: Callable[[float, float, float], float],
        resistance: Callable[[float], float],
        adhesion: AdhesionProfile,
        initial_speed: float,
        application_threshold: float,
        cruise_until_braking: bool = True,
        dt: float = 0.001,
    ) -> None:
        self.mass = mass
        self.radii = list(wheel_radii)
        self.n = len(self.radii)
        self.inertia = inertia
        self.normal_force = normal_force
        self.stiffness = contact_stiffness
        self.contacts = contacts
        self.brake_force = brake_force
        self.resistance = resistance
        self.adhesion = adhesion
        self._peaks: dict[PolachParams, PeakTable] = {}
        self.threshold = application_threshold
        self.cruise = cruise_until_braking
        self.dt = dt
        # state
        self.t = 0.0
        self.v = initial_speed
        self.x = 0.0
        self.omega = [initial_speed / r for r in self.radii]
        self.theta = [0.0] * self.n
        # brake application: speed v0 (pad friction law) and origin of the adhesion zones
        self.applied = False
        self.v0 = initial_speed
        self.t_applied = math.nan
        self.x_applied = math.nan
        # what the last step applied
        self.creep_force = [0.0] * self.n
        self.brake_applied = [0.0] * self.n
        self.resistance_applied = 0.0
        self.locked = [False] * self.n
        # energy bookkeeping, J
        self.work_brake = 0.0
        self.loss_creep = 0.0
        self.work_resistance = 0.0

    # -- derived quantities -----------------------------------------------------------------

    def creep(self, i: int) -> float:
        """Longitudinal creep (v - omega R) / v of wheelset ``i``, positive in braking."""
        v = self.v
        return (v - self.omega[i] * self.radii[i]) / (
            v if v > MIN_REFERENCE_SPEED else MIN_REFERENCE_SPEED
        )

    def adhesion_coefficient(self, i: int) -> float:
        """mu = F / Q of wheelset ``i`` over the last step (seed eq. 1)."""
        return self.creep_force[i] / self.normal_force

    def condition(self) -> PolachParams:
        """The wheel-rail condition now (zones count from the brake application)."""
        if self.applied:
            return self.adhesion.at(self.x - self.x_applied, self.t - self.t_applied)
        return self.adhesion.at(-math.inf, -math.inf)

    def available_adhesion(self) -> float:
        """The peak of the force-creep curve at the present speed and condition: the most
        adhesion any wheelset could use now (they share the axle load and the rail)."""
        params = self.condition()
        table = self._peaks.get(params)
        if table is None:
            table = PeakTable(params, self.normal_force, self.stiffness, self.contacts)
            self._peaks[params] = table
        return table(self.v)

    def kinetic_energy(self) -> float:
        rot = sum(w * w for w in self.omega)
        return 0.5 * self.mass * self.v * self.v + 0.5 * self.inertia * rot

    @property
    def stopped(self) -> bool:
        return self.v == 0.0 and not any(self.omega)

    # -- integration ------------------------------------------------------------------------

    def step(self, pressures: Sequence[float]) -> None:
        """Advance one step with the given brake cylinder pressures (kPa gauge, per axle)."""
        dt = self.dt
        n = self.n
        v = self.v
        omega = self.omega
        radii = self.radii
        inertia_dt = self.inertia / dt
        if not self.applied and max(pressures) > self.threshold:
            self.applied = True
            self.v0 = v
            self.t_applied = self.t
            self.x_applied = self.x
        params = self.condition()
        v_ref = v if v > MIN_REFERENCE_SPEED else MIN_REFERENCE_SPEED
        q = self.normal_force
        stiffness = self.stiffness
        contacts = self.contacts
        brake_force = self.brake_force
        v0 = self.v0

        force = [0.0] * n
        slope = [0.0] * n
        alpha = [0.0] * n
        beta = [0.0] * n
        sum_force = 0.0
        denominator = self.mass / dt
        numerator = 0.0
        for i in range(n):
            r = radii[i]
            w = v - omega[i] * r
            f, d = creep_force_and_slope(params, w / v_ref, w, q, stiffness, contacts, v_ref)
            if d < 0.0:
                d = 0.0
            fb = brake_force(pressures[i], omega[i] * r, v0)
            den = inertia_dt + r * r * d
            a_i = r * (f - fb) / den
            b_i = r * d / den
            force[i] = f
            slope[i] = d
            alpha[i] = a_i
            beta[i] = b_i
            sum_force += f
            denominator += d * (1.0 - r * b_i)
            numerator += d * r * a_i
        f_res = 0.0 if (self.cruise and not self.applied) else self.resistance(v)
        dv = (numerator - sum_force - f_res) / denominator
        if v + dv < 0.0:
            dv = -v
        d_omega = [alpha[i] + beta[i] * dv for i in range(n)]
        locked = [omega[i] + d_omega[i] < 0.0 for i in range(n)]
        if any(locked):
            # the brake holds these wheels at zero: solve the body again with them fixed
            denominator = self.mass / dt
            numerator = 0.0
            for i in range(n):
                d, r = slope[i], radii[i]
                if locked[i]:
                    d_omega[i] = -omega[i]
                    denominator += d
                    numerator += d * r * d_omega[i]
                else:
                    denominator += d * (1.0 - r * beta[i])
                    numerator += d * r * alpha[i]
            dv = (numerator - sum_force - f_res) / denominator
            if v + dv < 0.0:
                dv = -v
            for i in range(n):
                if not locked[i]:
                    d_omega[i] = alpha[i] + beta[i] * dv
                    if omega[i] + d_omega[i] < 0.0:
                        d_omega[i] = -omega[i]
                        locked[i] = True

        # forces actually applied over the step, and the energy they exchanged
        v_new = v + dv
        v_mid = v + 0.5 * dv
        applied_sum = 0.0
        for i in range(n):
            r = radii[i]
            dw = d_omega[i]
            f_app = force[i] + slope[i] * (dv - r * dw)
            fb_app = f_app - inertia_dt * dw / r
            w_mid = omega[i] + 0.5 * dw
            self.creep_force[i] = f_app
            self.brake_applied[i] = fb_app
            self.work_brake += fb_app * r * w_mid * dt
            self.loss_creep += f_app * (v_mid - r * w_mid) * dt
            applied_sum += f_app
            omega[i] += dw
            self.theta[i] += w_mid * dt
        self.resistance_applied = -self.mass * dv / dt - applied_sum
        self.work_resistance += self.resistance_applied * v_mid * dt
        self.locked = locked
        self.v = v_new
        self.x += v_mid * dt
        self.t += dt
