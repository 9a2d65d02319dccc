"""Latency x noise sweep suites on the lock-step simulator: bounds from physics and from the
paper, not snapshots.

``pytest -m quick`` takes a quick subset of the grid (CI's sweep lane); ``pytest -m sweep`` runs the
whole 150-point grid of ``bench sweep`` with the bench's (adaptive) WSP, and the same grid
with the classic WSP to compare them (about 25 minutes on two cores). Only the points the
selected tests need are simulated, all of them at once in parallel processes.

Measured on the whole grid (README, "Sweeps"): the paper's bound holds at every point up to
100 ms and the nominal noise; the adaptive WSP's adhesion utilisation is at least 86.5 % on
C1, C4 and C5 everywhere (87.6 % at 200 ms and nominal noise), its longest lock 0.29 s, and
it is never more than 0.65 points below the classic WSP (C3, where neither slides much).
"""

from __future__ import annotations

import math
import os

import pytest

from bench.sweep import (
    DEFAULT_CONDITIONS,
    DEFAULT_LATENCIES_MS,
    DEFAULT_NOISE,
    QUICK_SUBSET,
    Point,
    grid,
    run_points,
)

GRID = grid(DEFAULT_CONDITIONS, DEFAULT_LATENCIES_MS, DEFAULT_NOISE)
CLASSIC = grid(DEFAULT_CONDITIONS, DEFAULT_LATENCIES_MS, DEFAULT_NOISE, wsps=("classic",))

#: The subset the sweep lane runs on every change (``pytest -m quick``).
QUICK = QUICK_SUBSET

#: Seed scatter of the error statistics, percentage points: three standard deviations over
#: 4-5 seeds at 100 ms and 1x noise (measured sd: median <= 0.02 on C1-C4, p95 0.02-0.03
#: on C1-C3 and 0.16 on C4). Error may fall with more noise by up to this much.
SEED_SCATTER_PP = {"median": 0.1, "p95": 0.5}

#: Below the nominal noise the sliding conditions' error is set by how the WSP's slides go,
#: not by the noise: at 150-200 ms the noise-free runs are the worst (measured C1 at 200 ms,
#: p95 14.2, 6.8, 6.6 % at 0, 0.5, 1x); from the nominal noise up the error is monotonic.
MONOTONIC_FROM = {"C1": 1.0, "C4": 1.0, "C5": 1.0}

#: The paper's figures (design.md section 5): about 1 % on C2, within 5 % on the others.
#: (measured on the sliding conditions up to 100 ms and 1x: p95 at most 4.49 %, C1 at 100 ms
#: without noise)
PAPER_BOUND = {"C2": ("median", 1.0)}
SLIDING = ("C1", "C4", "C5")
#: The WSP's adhesion utilisation at the nominal noise, % (issue 13): at least 85 % up to
#: the nominal 100 ms (measured 94.6-96.4 %), at least 75 % up to 200 ms (measured 87.6 %).
UTILISATION_BOUND = {0: 85.0, 20: 85.0, 50: 85.0, 100: 85.0, 150: 75.0, 200: 75.0}
#: No wheel locked longer than this anywhere on the grid, s (measured at most 0.29 s).
LONGEST_LOCK_S = 0.5
#: The adaptive WSP may trail the classic one by this much utilisation at a point, points
#: (measured at most 0.65, on C3).
BEHIND_CLASSIC_PP = 2.0


def _mark(point: Point) -> tuple:
    """Every grid point is ``sweep``; the quick subset is ``quick`` too (``-m quick``)."""
    return (pytest.mark.sweep, pytest.mark.quick) if point in QUICK else (pytest.mark.sweep,)


def _id(point: Point) -> str:
    return f"{point.condition}-{point.latency_ms:g}ms-x{point.noise_scale:g}"


@pytest.fixture(scope="module")
def rows(request: pytest.FixtureRequest) -> dict[Point, dict]:
    """Every point any selected test of this module asks for, simulated once."""
    wanted: set[Point] = set()
    for item in request.session.items:
        params = getattr(item, "callspec", None)
        if params is None or item.module is not request.module:
            continue
        if "point" in params.params:
            wanted.add(params.params["point"])
            if item.originalname == "test_wsp_keeps_the_stopping_distance_bounded":
                wanted.add(Point(params.params["point"].condition, 0, 0))
        if "series" in params.params:
            wanted.update(params.params["series"])
        if "pair" in params.params:
            wanted.update(params.params["pair"])
        if "points" in params.params:
            wanted.update(params.params["points"])
    points = sorted(wanted, key=lambda p: (p.wsp, p.condition, p.latency_ms, p.noise_scale))
    results = run_points(points, ("paper", "fixed-lag"), jobs=os.cpu_count(), lags=())
    return dict(zip(points, results, strict=True))


# -- the paper's bound at moderate latency and noise --------------------------------------


def _bound_params() -> list:
    return [
        pytest.param(p, id=_id(p), marks=_mark(p))
        for p in GRID
        if p.latency_ms <= 100 and p.noise_scale <= 1
    ]


@pytest.mark.timeout(1800)
@pytest.mark.parametrize("point", _bound_params())
def test_paper_bound_holds_up_to_100ms_and_nominal_noise(rows, point: Point) -> None:
    row = rows[point]
    assert row["stopped"], row
    statistic, bound = PAPER_BOUND.get(point.condition, ("p95", 5.0))
    assert row[f"paper_{statistic}"] <= bound, row


# -- beyond the paper: the fixed-lag method ------------------------------------------------


@pytest.mark.timeout(1800)
@pytest.mark.parametrize("point", _bound_params())
def test_fixed_lag_within_5_percent_up_to_100ms_and_nominal_noise(rows, point: Point) -> None:
    """At its published lag (100 ms), within the paper's 5 % wherever the paper's method
    has to be (and on C2 too)."""
    assert rows[point]["fixed-lag_p95"] <= 5.0, rows[point]


@pytest.mark.timeout(1800)
@pytest.mark.parametrize(
    "points",
    [
        pytest.param(
            tuple(sorted(QUICK, key=_id)), id="quick", marks=(pytest.mark.sweep, pytest.mark.quick)
        ),
        pytest.param(tuple(GRID), id="grid", marks=pytest.mark.sweep),
    ],
)
def test_fixed_lag_beats_the_paper_at_90_percent_of_the_points(rows, points) -> None:
    below = [p for p in points if rows[p]["fixed-lag_p95"] < rows[p]["paper_p95"]]
    not_below = {
        _id(p): (rows[p]["fixed-lag_p95"], rows[p]["paper_p95"]) for p in points if p not in below
    }
    assert len(below) >= 0.9 * len(points), not_below


# -- the wheel-slide protection -----------------------------------------------------------


def _utilisation_params() -> list:
    return [
        pytest.param(p, id=_id(p), marks=_mark(p))
        for p in GRID
        if p.condition in SLIDING and p.noise_scale == 1
    ]


@pytest.mark.timeout(1800)
@pytest.mark.parametrize("point", _utilisation_params())
def test_wsp_uses_the_available_adhesion(rows, point: Point) -> None:
    row = rows[point]
    assert row["stopped"], row
    assert row["utilisation"] >= UTILISATION_BOUND[point.latency_ms], row


@pytest.mark.timeout(1800)
@pytest.mark.parametrize("point", [pytest.param(p, id=_id(p), marks=_mark(p)) for p in GRID])
def test_no_wheel_locks_long(rows, point: Point) -> None:
    assert rows[point]["longest_lock_s"] <= LONGEST_LOCK_S, rows[point]


@pytest.mark.timeout(1800)
@pytest.mark.parametrize(
    "pair",
    [
        pytest.param((a, c), id=_id(a), marks=pytest.mark.sweep)
        for a, c in zip(GRID, CLASSIC, strict=True)
    ],
)
def test_never_far_behind_the_classic_wsp(rows, pair: tuple[Point, Point]) -> None:
    adaptive, classic = (rows[p] for p in pair)
    assert adaptive["utilisation"] >= classic["utilisation"] - BEHIND_CLASSIC_PP, (
        adaptive,
        classic,
    )


# -- error grows with noise ---------------------------------------------------------------


def _series_params() -> list:
    out = []
    for condition in DEFAULT_CONDITIONS:
        for latency in DEFAULT_LATENCIES_MS:
            start = MONOTONIC_FROM.get(condition, 0.0)
            series = tuple(Point(condition, latency, n) for n in DEFAULT_NOISE if n >= start)
            quick = tuple(p for p in series if p in QUICK)
            if len(quick) >= 3:
                out.append(
                    pytest.param(
                        quick,
                        id=f"{condition}-{latency:g}ms-quick",
                        marks=(pytest.mark.sweep, pytest.mark.quick),
                    )
                )
            out.append(
                pytest.param(series, id=f"{condition}-{latency:g}ms", marks=pytest.mark.sweep)
            )
    return out


@pytest.mark.timeout(1800)
@pytest.mark.parametrize("series", _series_params())
def test_error_grows_with_noise(rows, series: tuple[Point, ...]) -> None:
    for statistic, scatter in SEED_SCATTER_PP.items():
        values = [rows[p][f"paper_{statistic}"] for p in series]
        for (low, lower), (high, higher) in zip(
            zip(series, values, strict=True), zip(series[1:], values[1:], strict=True), strict=False
        ):
            assert higher >= lower - scatter, (
                statistic,
                f"x{low.noise_scale:g}: {lower:.2f}",
                f"x{high.noise_scale:g}: {higher:.2f}",
            )
    # and the noise does matter: the noisiest point is clearly worse than the quietest
    first, last = rows[series[0]]["paper_p95"], rows[series[-1]]["paper_p95"]
    assert last > first + SEED_SCATTER_PP["p95"], (first, last)


# -- stays bounded far beyond the nominal impairment ---------------------------------------


def _extreme_params() -> list:
    return [
        pytest.param(p, id=_id(p), marks=_mark(p))
        for p in GRID
        if p.latency_ms >= 150 or p.noise_scale >= 2
    ]


@pytest.mark.timeout(1800)
@pytest.mark.parametrize("point", _extreme_params())
def test_estimator_stays_bounded(rows, point: Point) -> None:
    """No NaN, no divergence: the estimate stays of the size of the true coefficient."""
    row = rows[point]
    assert row["paper_finite"], row
    for key in ("median", "p95", "max", "rmse"):
        assert math.isfinite(row[f"paper_{key}"]), (key, row)
    # measured at most 10.5 % median and 34 % p95 (C4, 200 ms, 4x noise)
    assert row["paper_median"] < 20.0, row
    assert row["paper_p95"] < 75.0, row
    assert row["stopped"], row


# -- the brakes still stop the train -----------------------------------------------------


def _stopping_params() -> list:
    return [
        pytest.param(p, id=_id(p), marks=_mark(p))
        for p in GRID
        if (p.latency_ms >= 100 and p.noise_scale >= 1) and Point(p.condition, 0, 0) in GRID
    ]


@pytest.mark.timeout(1800)
@pytest.mark.parametrize("point", _stopping_params())
def test_wsp_keeps_the_stopping_distance_bounded(rows, point: Point) -> None:
    """Latency and noise lengthen the stop (the WSP acts late, on noisy speeds) but the
    WSP must never lose the train (a WSP that locks all four axles slides three times as
    far). Measured: at most 1.03 x. The reference point (0 ms, no noise) is simulated too."""
    base = rows[Point(point.condition, 0, 0)]["stopping_distance_m"]
    distance = rows[point]["stopping_distance_m"]
    assert rows[point]["stopped"]
    assert distance < 1.2 * base, (distance, base)
