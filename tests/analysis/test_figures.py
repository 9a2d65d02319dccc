"""The run report's figures, drawn from a small in-memory run: what each one shows."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bench.analysis import figures
from bench.analysis.evaluate import Estimates, MethodEstimates, online_estimates
from bench.analysis.figures import (
    adhesion_figure,
    error_figure,
    lag_figure,
    pressures_figure,
    restart_figure,
    run_figures,
    speeds_figure,
)
from bench.analysis.logs import RunData, Segment, Series
from bench.analysis.plotting import plt
from bench.codec import Catalogue

T = np.arange(0.0, 10.0, 0.01)
LAG_S = 0.1
T0 = 1.0


CATALOGUE = Catalogue.load()
VALVE = CATALOGUE.choices("BrakeCylinderPressure", "ValveState")


def _segment(name: str, series: dict[str, Series]) -> Segment:
    return Segment(
        name=name, series=series, raw={}, frames=0, span_s=0.0, dlc_bits=0, catalogue=CATALOGUE
    )


def _run(*, truth: bool = True, train: bool = True) -> RunData:
    """Four axles braking from 20 m/s; the estimate 10 % low and LAG_S late; axle 1 vents
    from 2 s to 3 s and holds from 3 s to 4 s."""
    mu = 0.1 + 0.01 * T
    valve = np.where(
        (T >= 2) & (T < 3), VALVE.VENT, np.where((T >= 3) & (T < 4), VALVE.HOLD, VALVE.FILL)
    )
    plant: dict[str, Series] = {}
    vehicle: dict[str, Series] = {}
    for i in range(1, 5):
        if truth:
            plant[f"GroundTruthAxle{i}"] = Series(T, {"Mu": mu})
        vehicle[f"AdhesionEstimate{i}"] = Series(
            T + LAG_S, {"Mu": 0.9 * mu, "Valid": np.ones_like(T)}
        )
        vehicle[f"AxleSpeed{i}"] = Series(T, {"Omega": (20 - T) / 0.5})
        state = valve if i == 1 else np.full_like(valve, VALVE.FILL)
        vehicle[f"BrakeCylinderPressure{i}"] = Series(
            T, {"Pressure": np.full_like(T, 300.0), "ValveState": state}
        )
    if train:
        plant["GroundTruthTrain"] = Series(T, {"Speed": 20 - T, "Distance": 20 * T})
    manifest = {
        "scenario": {
            "name": "tiny",
            "description": "a made-up run: for figures",
            "estimator": {"wheel_radius_m": 0.5},
        }
    }
    return RunData(
        Path("unused"),
        manifest,
        {"plant": _segment("plant", plant), "vehicle": _segment("vehicle", vehicle)},
        {},
    )


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def _estimates(run: RunData) -> Estimates:
    return online_estimates(run)


def _methods(run: RunData) -> MethodEstimates:
    """The online estimate, and the same as if replayed by the two other methods (the
    figures draw what they are given; the replays themselves are tested elsewhere)."""
    online = _estimates(run)
    lagged = Estimates("fixed-lag", online.times, online.mu, online.valid, 0.1)
    kalman = Estimates("kalman", online.times, online.mu, online.valid, 0.0)
    return MethodEstimates("paper", {"paper": online, "kalman": kalman, "fixed-lag": lagged}, [])


def test_adhesion_has_an_axis_per_axle_with_truth_and_every_method() -> None:
    run = _run()
    gt = figures.truth(run)
    fig = adhesion_figure(gt, _methods(run).methods, "paper", "tiny (a made-up run)", T0)
    axes = fig.get_axes()
    assert [ax.get_ylabel() for ax in axes] == [f"axle {i}  μ" for i in range(1, 5)]
    legend = [t.get_text() for t in axes[0].get_legend().get_texts()]
    assert legend == [
        "theoretical (plant)",
        "paper (online)",
        "kalman (replayed)",
        "fixed-lag (replayed, 100 ms lag)",
    ]
    assert axes[0].get_lines()[0].get_xdata()[0] == pytest.approx(-T0)
    assert "tiny (a made-up run)" in fig.get_suptitle()


def test_error_is_the_percentage_error_with_the_lag_removed() -> None:
    run = _run()
    accuracy = {"lag_s": LAG_S, "window_s": [2.0, 8.0]}
    fig = error_figure(figures.truth(run), _estimates(run), accuracy, T0)
    axes = fig.get_axes()
    assert len(axes) == 4
    error = axes[0].get_lines()[0]
    assert np.nanmedian(error.get_ydata()) == pytest.approx(10.0, abs=0.01)  # 10 % low
    assert error.get_xdata()[0] == pytest.approx(2.0 - T0)
    assert "100 ms lag" in fig.get_suptitle()


def test_speeds_are_in_km_h_with_the_assumed_radius_and_need_the_train() -> None:
    run = _run()
    ax = speeds_figure(run, T0).get_axes()[0]
    train, axle1 = ax.get_lines()[:2]
    assert train.get_ydata()[0] == pytest.approx(72.0)
    assert axle1.get_ydata()[0] == pytest.approx(72.0)  # 40 rad/s x 0.5 m
    assert speeds_figure(_run(train=False), T0) is None


def test_pressures_shade_vent_and_hold_where_the_valve_is_in_them() -> None:
    ax = pressures_figure(_run(), T0).get_axes()[0]
    shades = {c.get_label(): c for c in ax.collections}
    assert set(shades) == {"vent", "hold"}

    def span(label: str) -> tuple[float, float]:
        x = np.concatenate([p.vertices[:, 0] for p in shades[label].get_paths()])
        return float(x.min()) + T0, float(x.max()) + T0

    assert span("vent") == pytest.approx((2.0, 3.0), abs=0.02)
    assert span("hold") == pytest.approx((3.0, 4.0), abs=0.02)


def test_restart_marks_the_kill_the_first_frame_and_each_axle_right_again() -> None:
    run = _run()
    event = {
        "detected_epoch": 5.0,
        "back_epoch": 5.5,
        "reconverged_per_axle_s": [0.25, 0.5, 0.5, 0.5],
        "reconverged_after_s": 0.5,
    }
    fig = restart_figure(figures.truth(run), _estimates(run), event, T0)
    ax = fig.get_axes()[0]
    vertical = [line.get_xdata()[0] for line in ax.get_lines()[2:]]
    assert vertical == pytest.approx([5.0 - T0, 5.5 - T0, 5.75 - T0])
    truth_line = ax.get_lines()[0]
    assert truth_line.get_xdata().min() > 2.0 - T0 and truth_line.get_xdata().max() < 10.5 - T0
    assert "right again 0.50 s" in fig.get_suptitle()


def test_lag_figure_draws_each_method_against_its_lag_behind_the_truth() -> None:
    points = [
        {"method": "paper", "published_lag_s": 0.0, "lag_behind_truth_s": 0.15},
        {"method": "fixed-lag", "published_lag_s": 0.05, "lag_behind_truth_s": 0.15},
        {"method": "fixed-lag", "published_lag_s": 0.1, "lag_behind_truth_s": 0.2},
    ]
    for k, p in enumerate(points):
        p.update(p95=3.0 - k, median=1.0 - 0.3 * k)
    ax = lag_figure(points, "tiny").get_axes()[0]
    lines = {line.get_label(): line for line in ax.get_lines()}
    assert list(lines["fixed-lag p95"].get_xdata()) == [150.0, 200.0]
    assert list(lines["fixed-lag p95"].get_ydata()) == [2.0, 1.0]
    assert list(lines["paper p95"].get_xdata()) == [150.0]
    assert sorted(t.get_text() for t in ax.texts) == ["100", "50"]  # published lags, ms


def test_run_figures_writes_what_the_data_allow(tmp_path: Path) -> None:
    result = {
        "accuracy": {"paper": {"lag_s": LAG_S, "window_s": [2.0, 8.0]}},
        "lag_tradeoff": [
            {
                "method": "paper",
                "published_lag_s": 0.0,
                "lag_behind_truth_s": LAG_S,
                "p95": 10.0,
                "median": 10.0,
            }
        ],
        "faults": {
            "events": [
                {"node": "estimator", "detected_epoch": 5.0, "back_epoch": 5.5},
                {"node": "estimator", "detected_epoch": 7.0},  # never came back: no figure
                {"node": "plant", "detected_epoch": 6.0, "back_epoch": 6.5},
            ]
        },
    }
    made = run_figures(_run(), result, None, tmp_path, T0, _methods(_run()))
    names = ["adhesion", "error", "lag", "speeds", "pressures", "estimator-restart-1"]
    assert made == [f"figures/{n}.png" for n in names]
    for name in names:
        assert (tmp_path / f"{name}.png").stat().st_size > 10_000


def test_without_ground_truth_only_speeds_and_pressures(tmp_path: Path) -> None:
    made = run_figures(_run(truth=False), {}, None, tmp_path, T0, _methods(_run()))
    assert made == ["figures/speeds.png", "figures/pressures.png"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pressures.png", "speeds.png"]
