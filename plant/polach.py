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
    q_contact = normal_force / contacts
    decay = (1.0 - p.A) * math.exp(-p.B * abs(slip_velocity))
    mu = p.mu0 * (decay + p.A)
    s = abs(creep)
    eps = stiffness * s / (q_contact * mu)
    ka = p.kA * eps
    ks = p.kS * eps
    one_ka2 = 1.0 + ka * ka
    f = ka / one_ka2 + math.atan(ks)
    df = p.kA * (1.0 - ka * ka) / (one_ka2 * one_ka2) + p.kS / (1.0 + ks * ks)
    force = _TWO_OVER_PI * normal_force * mu * f
    # dF/ds at constant mu, and dF/dmu at constant s (eps ~ 1/mu)
    dforce_ds = _TWO_OVER_PI * stiffness * contacts * df
    dforce_dmu = _TWO_OVER_PI * normal_force * (f - eps * df)
    dmu_dw = -p.mu0 * p.B * decay
    slope = dforce_ds / reference_speed + dforce_dmu * dmu_dw
    return (force if creep >= 0.0 else -force), slope


def peak_adhesion(
    p: PolachParams,
    speed: float,
    normal_force: float,
    stiffness: float,
    contacts: int = 2,
    samples: int = 2000,
) -> tuple[float, float]:
    """(mu_peak, creep at the peak) of the force-creep curve at train speed ``speed``.

    Coarse search on a logarithmic creep grid: accurate to a fraction of a percent, enough
    for ideal stopping distances and for choosing WSP thresholds.
    """
    best = (0.0, 0.0)
    v = max(speed, 1e-3)
    for i in range(samples):
        s = 10.0 ** (-5.0 + 5.0 * i / (samples - 1))
        force = creep_force(p, s, s * v, normal_force, stiffness, contacts)
        if force > best[0]:
            best = (force, s)
    return best[0] / normal_force, best[1]
