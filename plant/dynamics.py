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

The step is compiled (:func:`train_step`, numba) over flat state: a row of scalars, a table
of per-axle rows, the parameters and the adhesion zones as arrays, so that the plant's
kernel runs it many steps per call without Python; :class:`Train` is the same car for
Python callers, its attributes read from those arrays.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from bench.jit import kernel
from bench.laws import davis_force, tread_force
from plant.adhesion import AdhesionProfile
from plant.polach import PeakTable, PolachParams, creep_law

#: Below this train speed the creep is referred to it instead of v (creep is w / v).
MIN_REFERENCE_SPEED = 0.1

# -- flat state -----------------------------------------------------------------------------
#: parameters: ``par[...]``
(MASS, INERTIA, NORMAL_FORCE, STIFFNESS, CONTACTS, THRESHOLD, CRUISE, DT,
 BRAKE_K, PAD_PHI_A, PAD_V_A, PAD_K_A, PAD_C0, PAD_V_R,
 RES_WEIGHT_KN, RES_A, RES_B, RES_C) = range(18)  # fmt: skip
PAR_SIZE = 18
#: scalars of the state: ``st[...]``
(T, V, X, V0, T_APPLIED, X_APPLIED, APPLIED, WORK_BRAKE, LOSS_CREEP, WORK_RESISTANCE,
 RESISTANCE_APPLIED, ZONE) = range(12)  # fmt: skip
ST_SIZE = 12
#: per-axle rows: ``ax[ROW, axle]``
OMEGA, THETA, CREEP_FORCE, BRAKE_APPLIED, LOCKED, RADIUS = range(6)
AX_ROWS = 6
#: an adhesion zone: its bounds (from the brake application) and its Polach parameters;
#: row 0 is the base condition, open on every side
Z_FROM, Z_TO, Z_AFTER, Z_UNTIL, Z_KA, Z_KS, Z_MU0, Z_A, Z_B = range(9)
ZONE_COLS = 9


def zone_table(profile: AdhesionProfile) -> np.ndarray:
    """The profile as rows of :data:`ZONE_COLS` numbers: the base, then the zones in order."""
    rows = [(-math.inf, math.inf, -math.inf, math.inf, *_numbers(profile.base))]
    for zone in profile.zones:
        b = zone.bounds
        rows.append((b.from_m, b.to_m, b.after_s, b.until_s, *_numbers(zone.params)))
    return np.array(rows, dtype=np.float64)


def _numbers(p: PolachParams) -> tuple[float, float, float, float, float]:
    return (p.kA, p.kS, p.mu0, p.A, p.B)


@kernel
def condition_row(zones: np.ndarray, distance: float, elapsed: float) -> int:
    """The zone that holds (the last that matches; row 0, the base, matches everywhere)."""
    for k in range(zones.shape[0] - 1, 0, -1):
        z = zones[k]
        if z[Z_FROM] <= distance < z[Z_TO] and z[Z_AFTER] <= elapsed < z[Z_UNTIL]:
            return k
    return 0


@kernel
def train_step(
    par: np.ndarray, zones: np.ndarray, st: np.ndarray, ax: np.ndarray, pressures: np.ndarray
) -> None:
    """Advance one step with the given brake cylinder pressures (kPa gauge, per axle)."""
    dt = par[DT]
    n = ax.shape[1]
    v = st[V]
    omega = ax[OMEGA]
    radii = ax[RADIUS]
    inertia_dt = par[INERTIA] / dt
    mass = par[MASS]
    if st[APPLIED] == 0.0 and pressures.max() > par[THRESHOLD]:
        st[APPLIED] = 1.0
        st[V0] = v
        st[T_APPLIED] = st[T]
        st[X_APPLIED] = st[X]
    if st[APPLIED] != 0.0:
        k = condition_row(zones, st[X] - st[X_APPLIED], st[T] - st[T_APPLIED])
    else:
        k = condition_row(zones, -math.inf, -math.inf)
    st[ZONE] = k
    z = zones[k]
    v_ref = v if v > MIN_REFERENCE_SPEED else MIN_REFERENCE_SPEED
    q = par[NORMAL_FORCE]
    stiffness = par[STIFFNESS]
    contacts = par[CONTACTS]
    v0 = st[V0]

    force = np.empty(n)
    slope = np.empty(n)
    alpha = np.empty(n)
    beta = np.empty(n)
    d_omega = np.empty(n)
    locked = np.zeros(n, dtype=np.bool_)
    sum_force = 0.0
    denominator = mass / dt
    numerator = 0.0
    for i in range(n):
        r = radii[i]
        w = v - omega[i] * r
        f, d = creep_law(
            z[Z_KA], z[Z_KS], z[Z_MU0], z[Z_A], z[Z_B], w / v_ref, w, q, stiffness, contacts, v_ref
        )
        if d < 0.0:
            d = 0.0
        fb = tread_force(
            pressures[i], omega[i] * r, v0,
            par[BRAKE_K], par[PAD_PHI_A], par[PAD_V_A], par[PAD_K_A], par[PAD_C0], par[PAD_V_R],
        )  # fmt: skip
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
    if par[CRUISE] != 0.0 and st[APPLIED] == 0.0:
        f_res = 0.0
    else:
        f_res = davis_force(par[RES_WEIGHT_KN], par[RES_A], par[RES_B], par[RES_C], v)
    dv = (numerator - sum_force - f_res) / denominator
    if v + dv < 0.0:
        dv = -v
    any_locked = False
    for i in range(n):
        d_omega[i] = alpha[i] + beta[i] * dv
        locked[i] = omega[i] + d_omega[i] < 0.0
        any_locked = any_locked or locked[i]
    if any_locked:
        # the brake holds these wheels at zero: solve the body again with them fixed
        denominator = mass / dt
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
        ax[CREEP_FORCE, i] = f_app
        ax[BRAKE_APPLIED, i] = fb_app
        st[WORK_BRAKE] += fb_app * r * w_mid * dt
        st[LOSS_CREEP] += f_app * (v_mid - r * w_mid) * dt
        applied_sum += f_app
        omega[i] += dw
        ax[THETA, i] += w_mid * dt
        ax[LOCKED, i] = 1.0 if locked[i] else 0.0
    st[RESISTANCE_APPLIED] = -mass * dv / dt - applied_sum
    st[WORK_RESISTANCE] += st[RESISTANCE_APPLIED] * v_mid * dt
    st[V] = v_new
    st[X] += v_mid * dt
    st[T] += dt


class Train:
    """State and integrator of one car. Pure: call :meth:`step` with the cylinder pressures.

    ``brake_law``: K per kPa and the pad friction law, the numbers ``bench.laws.tread_force``
    takes after the speeds (``Vehicle.brake.law``); ``resistance_law``: the car's weight in
    kN and its Davis coefficients (``Vehicle.resistance.law(mass)``)."""

    def __init__(
        self,
        *,
        mass: float,
        wheel_radii: Sequence[float],
        inertia: float,
        normal_force: float,
        contact_stiffness: float,
        contacts: int,
        brake_law: Sequence[float],
        resistance_law: Sequence[float],
        adhesion: AdhesionProfile,
        initial_speed: float,
        application_threshold: float,
        cruise_until_braking: bool = True,
        dt: float = 0.001,
    ) -> None:
        if len(brake_law) != 6 or len(resistance_law) != 4:
            raise ValueError("brake_law takes 6 numbers and resistance_law 4")
        self.radii = list(wheel_radii)
        self.n = len(self.radii)
        self.adhesion = adhesion
        self._peaks: dict[PolachParams, PeakTable] = {}
        self.par = np.array(
            [mass, inertia, normal_force, contact_stiffness, contacts, application_threshold,
             1.0 if cruise_until_braking else 0.0, dt, *brake_law, *resistance_law],
            dtype=np.float64,
        )  # fmt: skip
        self.st = np.zeros(ST_SIZE)
        self.st[V] = self.st[V0] = initial_speed
        self.st[T_APPLIED] = self.st[X_APPLIED] = math.nan
        self.ax = np.zeros((AX_ROWS, self.n))
        self.ax[RADIUS] = self.radii
        self.ax[OMEGA] = [initial_speed / r for r in self.radii]

    # -- what the state holds ---------------------------------------------------------------

    @property
    def adhesion(self) -> AdhesionProfile:
        return self._adhesion

    @adhesion.setter
    def adhesion(self, profile: AdhesionProfile) -> None:
        self._adhesion = profile
        self.conditions = (profile.base, *(zone.params for zone in profile.zones))
        self.zones = zone_table(profile)

    mass = property(lambda self: float(self.par[MASS]))
    inertia = property(lambda self: float(self.par[INERTIA]))
    normal_force = property(lambda self: float(self.par[NORMAL_FORCE]))
    stiffness = property(lambda self: float(self.par[STIFFNESS]))
    contacts = property(lambda self: int(self.par[CONTACTS]))
    threshold = property(lambda self: float(self.par[THRESHOLD]))
    dt = property(lambda self: float(self.par[DT]))
    t = property(lambda self: float(self.st[T]))
    v = property(lambda self: float(self.st[V]))
    x = property(lambda self: float(self.st[X]))
    #: the speed at the brake application (the pad friction law's v0)
    v0 = property(lambda self: float(self.st[V0]))
    t_applied = property(lambda self: float(self.st[T_APPLIED]))
    x_applied = property(lambda self: float(self.st[X_APPLIED]))
    applied = property(lambda self: bool(self.st[APPLIED]))
    work_brake = property(lambda self: float(self.st[WORK_BRAKE]))
    loss_creep = property(lambda self: float(self.st[LOSS_CREEP]))
    work_resistance = property(lambda self: float(self.st[WORK_RESISTANCE]))
    resistance_applied = property(lambda self: float(self.st[RESISTANCE_APPLIED]))
    #: per axle (views of the state: read, do not keep across steps)
    omega = property(lambda self: self.ax[OMEGA])
    theta = property(lambda self: self.ax[THETA])
    creep_force = property(lambda self: self.ax[CREEP_FORCE])
    brake_applied = property(lambda self: self.ax[BRAKE_APPLIED])
    locked = property(lambda self: [bool(x) for x in self.ax[LOCKED]])

    # -- derived quantities -----------------------------------------------------------------

    def creep(self, i: int) -> float:
        """Longitudinal creep (v - omega R) / v of wheelset ``i``, positive in braking."""
        v = self.v
        return (v - self.omega[i] * self.radii[i]) / (
            v if v > MIN_REFERENCE_SPEED else MIN_REFERENCE_SPEED
        )

    def adhesion_coefficient(self, i: int) -> float:
        """mu = F / Q of wheelset ``i`` over the last step (seed eq. 1)."""
        return float(self.creep_force[i]) / self.normal_force

    def condition(self) -> PolachParams:
        """The wheel-rail condition now (zones count from the brake application)."""
        if self.applied:
            distance, elapsed = self.x - self.x_applied, self.t - self.t_applied
        else:
            distance = elapsed = -math.inf
        return self.conditions[condition_row(self.zones, distance, elapsed)]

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
        rot = float(np.dot(self.omega, self.omega))
        return 0.5 * self.mass * self.v * self.v + 0.5 * self.inertia * rot

    @property
    def stopped(self) -> bool:
        return self.v == 0.0 and not self.omega.any()

    # -- integration ------------------------------------------------------------------------

    def step(self, pressures: Sequence[float]) -> None:
        """Advance one step with the given brake cylinder pressures (kPa gauge, per axle)."""
        train_step(self.par, self.zones, self.st, self.ax, np.asarray(pressures, np.float64))
