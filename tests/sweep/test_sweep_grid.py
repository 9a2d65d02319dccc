"""Latency x noise sweep suites on the lock-step simulator: bounds from physics and from the
paper, not snapshots.

The default ``pytest`` run takes a quick subset of the grid; ``pytest -m sweep`` runs the
whole 150-point grid of ``bench sweep`` (about ten minutes on two cores). Only the points the
selected tests need are simulated, all of them at once in parallel processes.
"""

from __future__ import annotations

import math
import os

import pytest

from bench.sweep import (
    DEFAULT_CONDITIONS,
    DEFAULT_LATENCIES_MS,
    DEFAULT_NOISE,
    Point,
    grid,
    run_points,
)

GRID = grid(DEFAULT_CONDITIONS, DEFAULT_LATENCIES_MS, DEFAULT_NOISE)

#: The subset CI runs on every change.
QUICK = {
    *grid(("C2", "C3"), (0, 100), (0, 1)),
    *grid(("C2", "C3"), (100,), (4,)),
    *grid(("C1", "C4", "C5"), (0, 100), (1,)),
    *grid(("C1", "C4", "C5"), (0,), (0,)),
    *grid(DEFAULT_CONDITIONS, (200,), (4,)),
}

#: Seed scatter of the error statistics, percentage points: three standard deviations over
#: 4-5 seeds at 100 ms and 1x noise (measured sd: median <= 0.02 on C1-C4, p95 0.02-0.03
#: on C1-C3 and 0.16 on C4). Error may fall with more noise by up to this much.
SEED_SCATTER_PP = {"median": 0.1, "p95": 0.5}

#: Below the nominal noise the sliding conditions' error is set by the WSP's limit cycle,
#: which a little noise reshapes (measured: C4 median at 50 ms 4.5 %, 4.0 %, 3.0 % at
#: 0, 0.5, 1x); there the error is monotonic from the nominal noise up.
MONOTONIC_FROM = {"C1": 1.0, "C4": 1.0, "C5": 1.0}

#: The paper's figures (design.md section 5): about 1 % on C2, within 5 % on the others.
PAPER_BOUND = {"C2": ("median", 1.0), "C3": ("p95", 5.0)}
SLIDING = ("C1", "C4", "C5")
SLIDING_REASON = (
    "C1/C4/C5 slide under the WSP: p95 5.8-8.7 % at 0-20 ms (slide transients, and locked "
    "wheels whose creep force is unobservable), 9.7-14.9 % at 50-100 ms as the delayed WSP "
    "loop lets slides run deeper (README, estimator accuracy)"
)
#: What the sliding conditions do hold up to 100 ms and nominal noise: p95 by latency
#: (measured on all 36 points: at most 8.72 % at 0-20 ms, 11.98 at 50, 14.88 at 100) and
#: the median (at most 4.52 %), with room for seed scatter.
SLIDING_P95_BOUND = {0: 10.0, 20: 10.0, 50: 14.0, 100: 17.0}
SLIDING_MEDIAN_BOUND = 5.5


def _mark(point: Point) -> tuple:
    """Every grid point is ``sweep``; the quick subset is ``quick`` too (selected by the
    default ``-m "not sweep or quick"``)."""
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
    points = sorted(wanted, key=lambda p: (p.condition, p.latency_ms, p.noise_scale))
    results = run_points(points, ("paper",), jobs=os.cpu_count())
    return dict(zip(points, results, strict=True))


# -- the paper's bound at moderate latency and noise --------------------------------------


def _bound_params() -> list:
    out = []
    for p in GRID:
        if p.latency_ms > 100 or p.noise_scale > 1:
            continue
        marks = list(_mark(p))
        if p.condition in SLIDING:
            # measured p95 5.8-14.9 % on every one of these points: certain failures
            marks.append(pytest.mark.xfail(reason=SLIDING_REASON, strict=True))
        out.append(pytest.param(p, id=_id(p), marks=marks))
    return out


@pytest.mark.timeout(1800)
@pytest.mark.parametrize("point", _bound_params())
def test_paper_bound_holds_up_to_100ms_and_nominal_noise(rows, point: Point) -> None:
    row = rows[point]
    assert row["stopped"], row
    statistic, bound = PAPER_BOUND.get(point.condition, ("p95", 5.0))
    assert row[f"paper_{statistic}"] <= bound, row


def _sliding_params() -> list:
    return [
        pytest.param(p, id=_id(p), marks=_mark(p))
        for p in GRID
        if p.condition in SLIDING and p.latency_ms <= 100 and p.noise_scale <= 1
    ]


@pytest.mark.timeout(1800)
@pytest.mark.parametrize("point", _sliding_params())
def test_sliding_conditions_keep_their_measured_bound(rows, point: Point) -> None:
    """Where the paper's 5 % is out of reach (above), the error the sliding conditions
    reach is still bounded, and grows with the latency as measured."""
    row = rows[point]
    assert row["stopped"], row
    assert row["paper_p95"] <= SLIDING_P95_BOUND[point.latency_ms], row
    assert row["paper_median"] <= SLIDING_MEDIAN_BOUND, row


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
    # measured at most 12 % median and 47 % p95 (C4, 4x noise)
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
    WSP must never lose the train: an earlier version locked all four axles at 150 ms
    and slid 10 km instead of 4.5 (3.2 x its undelayed stop). Measured now: at most 1.44 x.
    The reference point (0 ms, no noise) is simulated too."""
    base = rows[Point(point.condition, 0, 0)]["stopping_distance_m"]
    distance = rows[point]["stopping_distance_m"]
    assert rows[point]["stopped"]
    assert distance < 1.6 * base, (distance, base)
