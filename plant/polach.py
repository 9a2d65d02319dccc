"""Polach's creep-force law (seed paper eqs. 26-29; Polach 2005, Wear 258:992-1000).

Longitudinal creep only, so eq. (28) reduces to C = c11. Per contact of wheel load Q_c:

    F   = (2 Q_c mu / pi) [ kA eps / (1 + (kA eps)^2) + atan(kS eps) ]
    eps = (1/4) G pi a b c11 s / (Q_c mu)
    mu  = mu0 [ (1 - A) exp(-B w) + A ]          w: slip velocity, m/s

The seed paper prints (1 + A) in eq. (29); Polach's model and every implementation use
(1 - A), which makes A the ratio of the friction at infinite slip velocity to mu0.
A wheelset with n contacts carries n times the force of one contact with Q_c = Q / n.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from bench.jit import kernel

_TWO_OVER_PI = 2.0 / math.pi


@dataclass(frozen=True)
class PolachParams:
    """The five parameters of one wheel-rail condition."""

    kA: float  # reduction factor in the area of adhesion
    kS: float  # reduction factor in the area of slip
    mu0: float  # friction coefficient at zero slip velocity
    A: float  # friction at infinite slip velocity / mu0
    B: float  # exponential decrease of friction with slip velocity, s/m


#: Seed paper Table 1 and Polach's own typical sets (2005).
CONDITIONS: dict[str, PolachParams] = {
    "low": PolachParams(kA=0.1, kS=0.085, mu0=0.11, A=0.17, B=0.47),
    "high": PolachParams(kA=0.6, kS=0.5, mu0=0.25, A=0.3, B=0.6),
    "dry": PolachParams(kA=1.0, kS=0.4, mu0=0.55, A=0.4, B=0.6),
    "wet": PolachParams(kA=0.3, kS=0.1, mu0=0.3, A=0.4, B=0.2),
}


def friction_coefficient(p: PolachParams, slip_velocity: float) -> float:
    """mu(w) of eq. (29), with Polach's (1 - A)."""
    return p.mu0 * ((1.0 - p.A) * math.exp(-p.B * abs(slip_velocity)) + p.A)


def creep_force(
    p: PolachParams,
    creep: float,
    slip_velocity: float,
    normal_force: float,
    stiffness: float,
    contacts: int = 2,
) -> float:
    """Longitudinal creep force of one wheelset, N, signed like ``creep``.

    ``normal_force``: Q of the wheelset; ``stiffness``: (1/4) G pi a b c11 of one contact.
    """
    return creep_force_and_slope(p, creep, slip_velocity, normal_force, stiffness, contacts, 1.0)[0]


def creep_force_and_slope(
    p: PolachParams,
    creep: float,
    slip_velocity: float,
    normal_force: float,
    stiffness: float,
    contacts: int,
    reference_speed: float,
) -> tuple[float, float]:
    """(F, dF/dw): the force and its derivative with respect to the slip velocity w.

    ``creep = w / reference_speed``; the derivative holds the reference speed fixed and
    includes the fall of mu with w (negative on the falling branch of the curve).
    """
    return creep_law(
        p.kA, p.kS, p.mu0, p.A, p.B,
        creep, slip_velocity, normal_force, stiffness, contacts, reference_speed,
    )  # fmt: skip


@kernel
def creep_law(
    kA: float,
    kS: float,
    mu0: float,
    A: float,
    B: float,
    creep: float,
    slip_velocity: float,
    normal_force: float,
    stiffness: float,
    contacts: int,
    reference_speed: float,
) -> tuple[float, float]:
    """:func:`creep_force_and_slope` on plain numbers, for compiled callers (the plant's step)."""
    q_contact = normal_force / contacts
    decay = (1.0 - A) * math.exp(-B * abs(slip_velocity))
    mu = mu0 * (decay + A)
    s = abs(creep)
    eps = stiffness * s / (q_contact * mu)
    ka = kA * eps
    ks = kS * eps
    one_ka2 = 1.0 + ka * ka
    f = ka / one_ka2 + math.atan(ks)
    df = kA * (1.0 - ka * ka) / (one_ka2 * one_ka2) + kS / (1.0 + ks * ks)
    force = _TWO_OVER_PI * normal_force * mu * f
    # dF/ds at constant mu, and dF/dmu at constant s (eps ~ 1/mu)
    dforce_ds = _TWO_OVER_PI * stiffness * contacts * df
    dforce_dmu = _TWO_OVER_PI * normal_force * (f - eps * df)
    dmu_dw = -mu0 * B * decay
    slope = dforce_ds / reference_speed + dforce_dmu * dmu_dw
    return (force if creep >= 0.0 else -force), slope


_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0
#: creep searched for the peak: from 1e-5 (deep in adhesion) to 1 (a locked wheel)
_LOG_CREEP = (-5.0, 0.0)


def peak_adhesion(
    p: PolachParams,
    speed: float,
    normal_force: float,
    stiffness: float,
    contacts: int = 2,
    samples: int = 60,
) -> tuple[float, float]:
    """(mu_peak, creep at the peak) of the force-creep curve at train speed ``speed``: the
    available adhesion, what a perfect wheel-slide protection would use.

    A logarithmic creep grid of ``samples`` points finds the peak's neighbourhood, golden-
    section search refines it (the curve has one maximum: it rises through the adhesion
    area, then falls as mu drops with the slip velocity, or flattens when B = 0)."""
    v = max(speed, 1e-3)
    lo, hi = _LOG_CREEP

    def mu_at(log_creep: float) -> float:
        s = 10.0**log_creep
        return creep_force(p, s, s * v, normal_force, stiffness, contacts) / normal_force

    step = (hi - lo) / (samples - 1)
    grid = [mu_at(lo + k * step) for k in range(samples)]
    best = max(range(samples), key=grid.__getitem__)
    a, b = lo + max(0, best - 1) * step, lo + min(samples - 1, best + 1) * step
    c, d = b - _GOLDEN * (b - a), a + _GOLDEN * (b - a)
    fc, fd = mu_at(c), mu_at(d)
    for _ in range(40):  # the bracket shrinks to ~1e-8 of a decade
        if fc >= fd:
            b, d, fd = d, c, fc
            c = b - _GOLDEN * (b - a)
            fc = mu_at(c)
        else:
            a, c, fc = c, d, fd
            d = a + _GOLDEN * (b - a)
            fd = mu_at(d)
    candidates = [(grid[best], lo + best * step), (fc, c), (fd, d)]
    mu, log_creep = max(candidates)
    return mu, 10.0**log_creep


class PeakTable:
    """The available adhesion of one condition and wheelset against train speed, tabulated
    on demand every ``step`` m/s and interpolated linearly: a per-window look-up instead of
    a search (the peak changes slowly and smoothly with speed)."""

    def __init__(
        self,
        p: PolachParams,
        normal_force: float,
        stiffness: float,
        contacts: int = 2,
        step: float = 0.1,
    ) -> None:
        self.params = p
        self.normal_force = normal_force
        self.stiffness = stiffness
        self.contacts = contacts
        self.step = step
        self._table: dict[int, float] = {}

    def _node(self, k: int) -> float:
        mu = self._table.get(k)
        if mu is None:
            speed = k * self.step
            p, q, stiffness = self.params, self.normal_force, self.stiffness
            mu = peak_adhesion(p, speed, q, stiffness, self.contacts)[0]
            self._table[k] = mu
        return mu

    def __call__(self, speed: float) -> float:
        x = max(0.0, speed) / self.step
        k = int(x)
        lower = self._node(k)
        return lower + (x - k) * (self._node(k + 1) - lower)
