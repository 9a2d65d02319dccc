"""The run report's figures, in the style of the seed paper (PNG, in ``figures/``).

* ``adhesion.png``: true and estimated adhesion coefficient per axle (paper Figs. 3, 6, 7),
  every method (the node's online, the others replayed), each aligned by its published lag;
* ``error.png``: percentage error of the node's estimate after the lag is removed (paper
  Figs. 8, 9);
* ``lag.png``: the accuracy against lag: p95 and median of each method against its lag
  behind the truth, the fixed-lag method at several lags;
* ``speeds.png``: axle speeds (as measured, times the assumed radius) against train speed;
* ``pressures.png``: brake cylinder pressures with the anti-slip valve states;
* ``estimator-restart-N.png``: the estimate around each estimator restart.

Times are seconds after the brake command (``t0``).
"""

from __future__ import annotations

from collections.abc import Iterator
from functools import partial
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from bench.analysis.evaluate import Estimates, MethodEstimates, estimate_methods, truth
from bench.analysis.formatting import fmt
from bench.analysis.logs import RunData
from bench.analysis.metrics import GRID_S, MIN_MU
from bench.analysis.plotting import Drawing, FigureJob, plt, save_figures
from bench.codec import Catalogue

#: The plant's true adhesion: one time base, values per axle.
Truth = tuple[np.ndarray, list[np.ndarray]]

TIME_LABEL = "time after the brake command (s)"
DEFAULT_WHEEL_RADIUS_M = 0.42


#: Line colours and styles of the methods, the same in every figure
METHOD_STYLE = {
    "paper": {"color": "tab:red", "lw": 0.9},
    "kalman": {"color": "tab:blue", "lw": 0.7, "ls": "--"},
    "fixed-lag": {"color": "tab:green", "lw": 0.8},
}


def run_figures(
    run: RunData,
    result: dict,
    catalogue: Catalogue,
    out: Path,
    t0: float,
    estimates: MethodEstimates | None = None,
    drawing: Drawing | None = None,
) -> list[str]:
    """Draw into ``out`` every figure the run has the data for; their paths for report.md
    (``estimates``: those the metrics were computed from, else made here; ``drawing``:
    :func:`draw_data_figures`, started before the metrics)."""
    if estimates is None:
        estimates = estimate_methods(run, catalogue, tradeoff_lags_s=())
    return save_figures(list(figure_jobs(run, result, out, t0, estimates)), drawing)


def draw_data_figures(run: RunData, out: Path, t0: float) -> Drawing:
    """The figures of the run's data alone (speeds, pressures), drawn by another process
    while this one computes the metrics the others need."""
    return Drawing(list(data_figure_jobs(run, out, t0)))


def data_figure_jobs(run: RunData, out: Path, t0: float) -> Iterator[FigureJob]:
    yield out / "speeds.png", partial(speeds_figure, run, t0)
    yield out / "pressures.png", partial(pressures_figure, run, t0)


def figure_jobs(
    run: RunData, result: dict, out: Path, t0: float, estimates: MethodEstimates
) -> Iterator[FigureJob]:
    """The report's figures, each where it goes and what draws it."""
    gt = truth(run)
    online = estimates.methods.get(estimates.online) if estimates.online else None
    title = _title(run)
    if gt is not None and estimates.methods:
        methods = estimates.methods
        yield (
            out / "adhesion.png",
            partial(adhesion_figure, gt, methods, estimates.online, title, t0),
        )
        accuracy = (result.get("accuracy") or {}).get(estimates.online)
        if accuracy is not None and online is not None:
            yield out / "error.png", partial(error_figure, gt, online, accuracy, t0)
    if result.get("lag_tradeoff"):
        yield out / "lag.png", partial(lag_figure, result["lag_tradeoff"], title)
    yield from data_figure_jobs(run, out, t0)
    yield out / "utilisation.png", partial(utilisation_figure, run, result, t0)
    if gt is not None and online is not None:
        for k, event in enumerate(_estimator_restarts(result)):
            yield (
                out / f"estimator-restart-{k + 1}.png",
                partial(restart_figure, gt, online, event, t0),
            )


def adhesion_figure(
    gt: Truth, methods: dict[str, Estimates], online: str | None, title: str, t0: float
) -> Figure:
    """Truth and each method's estimate per axle (each on the time it is of): do they
    track? ``online``: the method the node ran (the others were replayed)."""
    t_truth, mu_truth = gt
    fig, axes = _axle_rows(len(mu_truth), 9)
    for i, ax in enumerate(axes):
        ax.plot(t_truth - t0, mu_truth[i], color="black", lw=1.0, label="theoretical (plant)")
        for method, est in methods.items():
            how = "online" if method == online else "replayed"
            lag = f", {est.lag_s * 1e3:.0f} ms lag" if est.lag_s else ""
            ax.plot(
                est.times[i] - t0,
                est.mu[i],
                **METHOD_STYLE.get(method, {}),
                label=f"{method} ({how}{lag})",
            )
        ax.set_ylabel(f"axle {i + 1}  μ")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel(TIME_LABEL)
    fig.suptitle(f"Adhesion coefficient, theoretical and estimated: {title}")
    return fig


def error_figure(gt: Truth, estimates: Estimates, accuracy: dict, t0: float) -> Figure:
    """Percentage error per axle over the accuracy window, the lag the metric found removed,
    against the paper's ±5 %."""
    t_truth, mu_truth = gt
    t_est, mu_est = estimates.times, estimates.mu
    lag = accuracy["lag_s"]
    start, end = accuracy["window_s"]
    grid = np.arange(start, end, GRID_S)
    fig, axes = _axle_rows(len(mu_truth), 8)
    for i, ax in enumerate(axes):
        true = np.interp(grid, t_truth, mu_truth[i])
        est = np.interp(grid + lag, t_est[i], mu_est[i])
        keep = true >= MIN_MU
        pct = np.where(keep, (true - est) / np.where(keep, true, 1.0) * 100, np.nan)
        ax.plot(grid - t0, pct, color="tab:red", lw=0.7)
        ax.axhline(5, color="grey", ls=":")
        ax.axhline(-5, color="grey", ls=":")
        ax.set_ylim(-30, 30)
        ax.set_ylabel(f"axle {i + 1}  %")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel(TIME_LABEL)
    fig.suptitle(
        f"Percentage error of {estimates.method} after removing the {lag * 1e3:.0f} ms lag "
        "(±5 % dotted)"
    )
    return fig


def lag_figure(points: list[dict], title: str) -> Figure:
    """The accuracy against lag: p95 (solid) and median (dashed) of each method against its
    lag behind the truth (the published lag plus the one the metric removed, which holds the
    rig's own delay): what each millisecond of lag buys."""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    draw_lag(ax, points)
    ax.legend(fontsize=7, ncol=3)
    ax.set_title(
        f"Accuracy against lag (fixed-lag labelled by its published lag, ms): {title}",
        fontsize=9,
    )
    return fig


def draw_lag(ax: Axes, points: list[dict]) -> None:
    """Each method's p95 (solid) and median (dashed) against its lag behind the truth."""
    for method in dict.fromkeys(p["method"] for p in points):
        mine = sorted((p for p in points if p["method"] == method), key=_lag_ms)
        x = [_lag_ms(p) for p in mine]
        style = {k: v for k, v in METHOD_STYLE.get(method, {}).items() if k == "color"}
        ax.plot(x, [p["p95"] for p in mine], marker="o", **style, label=f"{method} p95")
        ax.plot(x, [p["median"] for p in mine], marker="s", ls="--", **style, label="median")
        if method == "fixed-lag":
            for p, xi in zip(mine, x, strict=True):
                ax.annotate(
                    f"{p['published_lag_s'] * 1e3:.0f}",
                    (xi, p["p95"]),
                    textcoords="offset points",
                    xytext=(0, 6),
                    ha="center",
                    fontsize=7,
                )
    ax.axhline(5.0, color="grey", ls=":", lw=0.8)
    ax.set_xlabel("lag behind the truth (ms): published + found by the metric")
    ax.set_ylabel("percentage error of μ (%)")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)


def _lag_ms(point: dict) -> float:
    return 1e3 * point["lag_behind_truth_s"]


def speeds_figure(run: RunData, t0: float) -> Figure | None:
    """Axle speeds as the vehicle segment received them against the train: where the
    wheels slide. None without the plant's train speed."""
    train = run.series("plant", "GroundTruthTrain")
    if train is None:
        return None
    estimator = run.manifest.get("scenario", {}).get("estimator", {})
    radius = estimator.get("wheel_radius_m") or DEFAULT_WHEEL_RADIUS_M
    fig, ax = plt.subplots(figsize=(10, 4.5))
    ax.plot(train.t - t0, 3.6 * train["Speed"], color="black", lw=1.4, label="train (plant)")
    for i in range(run.axles):
        s = run.series("vehicle", f"AxleSpeed{i + 1}")
        if s is not None:
            ax.plot(s.t - t0, 3.6 * radius * s["Omega"], lw=0.6, label=f"axle {i + 1}")
    ax.set_xlabel(TIME_LABEL)
    ax.set_ylabel("km/h")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    ax.set_title("Axle speeds (received by the vehicle segment) and train speed")
    return fig


def utilisation_figure(run: RunData, result: dict, t0: float) -> Figure | None:
    """Available against used adhesion per axle: how much of the rail the WSP turned into
    braking (None without the available-adhesion ground truth)."""
    wsp = result.get("wsp")
    available = run.series("plant", "GroundTruthAvailable")
    if wsp is None or available is None:
        return None
    start, end = wsp["window_s"]
    fig, axes = _axle_rows(run.axles, 9)
    for i, ax in enumerate(axes):
        used = run.series("plant", f"GroundTruthAxle{i + 1}")
        ax.plot(
            available.t - t0,
            available[f"MuAvailable{i + 1}"],
            color="tab:green",
            lw=1.0,
            label="available (peak of the curve)",
        )
        if used is not None:
            ax.plot(used.t - t0, used["Mu"], color="black", lw=0.7, label="used")
        ax.axvspan(start - t0, end - t0, color="0.9", zorder=0)
        eta = wsp["utilisation"]["axles"][i]
        ax.set_ylabel(f"axle {i + 1}  μ\n{fmt(100 * eta, 1, ' %')}")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel(TIME_LABEL)
    car = wsp["utilisation"]["car"]
    fig.suptitle(
        f"Adhesion available and used: utilisation {fmt(100 * car, 1, ' %')} (car, over the "
        f"shaded window)\n{_title(run)}"
    )
    return fig


def pressures_figure(run: RunData, t0: float) -> Figure:
    """Brake cylinder pressure per axle, shaded where the anti-slip valve vents or holds."""
    # anti-slip valve positions, each shaded: (VAL_ entry, colour, opacity, legend)
    valve = run.catalogue.choices("BrakeCylinderPressure", "ValveState")
    shading = ((valve.VENT, "tab:red", 0.25, "vent"), (valve.HOLD, "tab:orange", 0.2, "hold"))
    fig, axes = _axle_rows(run.axles, 8)
    for i, ax in enumerate(axes):
        s = run.series("vehicle", f"BrakeCylinderPressure{i + 1}")
        if s is None:
            continue
        t = s.t - t0
        ax.plot(t, s["Pressure"], color="black", lw=0.8)
        top = max(50.0, float(np.max(s["Pressure"])) * 1.05)
        for code, colour, alpha, label in shading:
            ax.fill_between(
                t,
                0,
                top,
                where=s["ValveState"] == code,
                color=colour,
                alpha=alpha,
                step="post",
                label=label,
            )
        ax.set_ylabel(f"axle {i + 1}  kPa")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel(TIME_LABEL)
    fig.suptitle("Brake cylinder pressure and anti-slip valve state")
    return fig


def restart_figure(gt: Truth, estimates: Estimates, event: dict, t0: float) -> Figure:
    """Truth and estimate around one estimator restart: how long until it is right again."""
    t_truth, mu_truth = gt
    t_est, mu_est = estimates.times, estimates.mu
    died, back = event["detected_epoch"], event["back_epoch"]
    per_axle = event.get("reconverged_per_axle_s") or []
    fig, axes = _axle_rows(len(mu_truth), 8)
    for i, ax in enumerate(axes):
        near = (t_truth > died - 3) & (t_truth < back + 5)
        ax.plot(t_truth[near] - t0, mu_truth[i][near], color="black", lw=1.0, label="truth")
        near = (t_est[i] > died - 3) & (t_est[i] < back + 5)
        ax.plot(t_est[i][near] - t0, mu_est[i][near], color="tab:red", lw=0.9, label="estimate")
        ax.axvline(died - t0, color="grey", ls="--", lw=0.8)
        ax.axvline(back - t0, color="tab:blue", ls=":", lw=0.8)
        if i < len(per_axle):
            ax.axvline(back + per_axle[i] - t0, color="tab:green", lw=0.8)
        ax.set_ylabel(f"axle {i + 1}  μ")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel(
        f"{TIME_LABEL}: dashed killed (detected), dotted first frame "
        "of the new process, green within 5 % again"
    )
    fig.suptitle(
        f"Estimator restart at {died - t0:.1f} s: right again "
        f"{fmt(event.get('reconverged_after_s'), 2, ' s')} after its first frame"
    )
    return fig


def _estimator_restarts(result: dict) -> Iterator[dict]:
    """The fault events of an estimator that came back (it sent again after its restart)."""
    for event in (result.get("faults") or {}).get("events") or []:
        if event.get("back_epoch") and event.get("node") == "estimator":
            yield event


def _axle_rows(axles: int, height: float) -> tuple[Figure, list[Axes]]:
    """A figure of one row per axle, sharing the time axis (a list even for one axle)."""
    fig, grid = plt.subplots(axles, 1, figsize=(10, height), sharex=True, squeeze=False)
    return fig, list(grid[:, 0])


def _title(run: RunData) -> str:
    scenario = run.manifest.get("scenario", {})
    short = scenario.get("description", "").split(":")[0]
    return f"{scenario.get('name', '?')} ({short})"
