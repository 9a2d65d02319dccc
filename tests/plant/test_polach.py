"""The Polach curve against its closed form, and its shape."""

from __future__ import annotations

import itertools
import math

import pytest

from plant.polach import (
    CONDITIONS,
    PeakTable,
    creep_force,
    creep_force_and_slope,
    friction_coefficient,
    peak_adhesion,
)

G, A_AXIS, B_AXIS, C11 = 80e9, 6.5e-3, 5.2e-3, 4.47
K = 0.25 * G * math.pi * A_AXIS * B_AXIS * C11
Q = 64000 * 9.81 / 4  # wheelset normal force


def closed_form(p, s: float, v: float) -> float:
    """Seed eqs. 26-29 written out again here, per wheel contact, two contacts per wheelset."""
    qc = Q / 2
    w = s * v
    mu = p.mu0 * ((1 - p.A) * math.exp(-p.B * w) + p.A)
    eps = 0.25 * G * math.pi * A_AXIS * B_AXIS * C11 * s / (qc * mu)
    per_contact = (
        2 * qc * mu / math.pi * (p.kA * eps / (1 + (p.kA * eps) ** 2) + math.atan(p.kS * eps))
    )
    return 2 * per_contact


@pytest.mark.parametrize("name", list(CONDITIONS))
@pytest.mark.parametrize("v", [2.0, 20.0, 69.4])
def test_force_matches_closed_form(name: str, v: float) -> None:
    p = CONDITIONS[name]
    for s in (1e-5, 1e-4, 1e-3, 3e-3, 0.01, 0.03, 0.1, 0.5, 1.0):
        assert creep_force(p, s, s * v, Q, K, 2) == pytest.approx(closed_form(p, s, v), rel=1e-12)
        assert creep_force(p, -s, -s * v, Q, K, 2) == pytest.approx(
            -closed_form(p, s, v), rel=1e-12
        )


def test_one_minus_a_form() -> None:
    p = CONDITIONS["low"]
    assert friction_coefficient(p, 0.0) == pytest.approx(p.mu0)  # (1 - A) + A
    assert friction_coefficient(p, 1e6) == pytest.approx(p.mu0 * p.A)  # infinite slip velocity


def test_low_adhesion_curve_has_peak_then_falling_branch() -> None:
    p = CONDITIONS["low"]
    v = 69.4
    creeps = [10 ** (-4 + 4 * i / 400) for i in range(401)]
    forces = [creep_force(p, s, s * v, Q, K, 2) for s in creeps]
    peak = max(range(len(forces)), key=forces.__getitem__)
    assert 0 < peak < len(forces) - 1
    mu_peak = forces[peak] / Q
    assert 0.05 < mu_peak < p.mu0  # the slip-velocity fall keeps it under mu0
    assert 0.002 < creeps[peak] < 0.05
    # falling branch until mu(w) has reached its sliding floor mu0 A (w = 0.3 v = 21 m/s);
    # beyond, with kS < kA, Polach's form creeps up again by a few 1e-4 of mu
    end = max(i for i, s in enumerate(creeps) if s <= 0.3)
    rising, falling = forces[: peak + 1], forces[peak : end + 1]
    assert all(b >= a for a, b in itertools.pairwise(rising))
    assert all(b <= a for a, b in itertools.pairwise(falling))
    assert forces[-1] / Q < 0.5 * mu_peak  # sliding at full creep: far below the peak
    assert forces[-1] / Q == pytest.approx(p.mu0 * p.A, rel=0.01)


def test_lower_speed_raises_available_adhesion() -> None:
    p = CONDITIONS["low"]
    peak = [
        max(creep_force(p, s, s * v, Q, K, 2) for s in (i * 1e-3 for i in range(1, 400)))
        for v in (60.0, 30.0, 5.0)
    ]
    assert peak[0] < peak[1] < peak[2]


@pytest.mark.parametrize("name", list(CONDITIONS))
def test_slope_is_the_derivative(name: str) -> None:
    p = CONDITIONS[name]
    v = 30.0
    for w in (0.0, 0.01, 0.05, 0.3, 1.5, 5.0):
        _, slope = creep_force_and_slope(p, w / v, w, Q, K, 2, v)
        h = 1e-6
        numeric = (
            creep_force(p, (w + h) / v, w + h, Q, K, 2)
            - creep_force(p, (w - h) / v, w - h, Q, K, 2)
        ) / (2 * h)
        assert slope == pytest.approx(numeric, rel=1e-5, abs=1e-3)


@pytest.mark.parametrize("name", list(CONDITIONS))
@pytest.mark.parametrize("v", [0.5, 5.0, 30.0, 69.4])
def test_peak_adhesion_is_the_maximum_of_the_closed_form(name: str, v: float) -> None:
    """The available adhesion: no creep on a fine grid of the closed form gives more, and the
    reported creep gives it."""
    p = CONDITIONS[name]
    mu, creep = peak_adhesion(p, v, Q, K)
    grid = [10.0 ** (-5.0 + 5.0 * i / 20_000) for i in range(20_001)]
    best = max(closed_form(p, s, v) for s in grid) / Q
    assert mu == pytest.approx(best, rel=1e-6)
    assert closed_form(p, creep, v) / Q == pytest.approx(mu, rel=1e-9)


def test_peak_table_interpolates_the_peak_within_a_thousandth() -> None:
    table = PeakTable(CONDITIONS["low"], Q, K)
    for v in (0.3, 1.7, 12.34, 45.6, 69.4):
        assert table(v) == pytest.approx(peak_adhesion(CONDITIONS["low"], v, Q, K)[0], rel=1e-3)
