"""The heat maps of a sweep: a measure against latency x noise, a panel per condition."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.image import AxesImage
from matplotlib.patches import Rectangle

from bench.analysis.figures import draw_lag
from bench.analysis.plotting import plt, save_figure

#: The paper's bound on the p95 error for the sliding conditions, %: cells within it are framed.
PAPER_P95_BOUND = 5.0
#: The adhesion utilisation a WSP should reach (UIC 541-05 test summaries), %: framed above it.
UTILISATION_GOAL = 85.0
STATISTICS = ("p95", "median")


def heatmaps(folder: Path, rows: Sequence[dict], methods: Iterable[str]) -> list[str]:
    """For every WSP of the sweep: ``METHOD-STATISTIC[-WSP].png`` of the estimators' errors
    and ``utilisation[-WSP].png``; their paths for report.md (the suffix only when the
    sweep ran more than one WSP)."""
    folder.mkdir(parents=True, exist_ok=True)
    wsps = sorted({r["wsp"] for r in rows if "wsp" in r}) or [""]  # failed points have none
    made = []
    for wsp in wsps:
        subset = [r for r in rows if r.get("wsp", "") == wsp or (wsp == "" and "wsp" not in r)]
        suffix = f"-{wsp}" if len(wsps) > 1 else ""
        label = f" [{wsp} WSP]" if wsp else ""
        for statistic in STATISTICS:
            for method in methods:
                fig = error_heatmap(subset, method, statistic, label)
                made.append(save_figure(fig, folder / f"{method}-{statistic}{suffix}.png"))
        if any(np.isfinite(r.get("utilisation", np.nan)) for r in subset):
            fig = utilisation_heatmap(subset, label)
            made.append(save_figure(fig, folder / f"utilisation{suffix}.png"))
        if any(k.endswith("_lag_behind_truth_s") for r in subset for k in r):
            fig = lag_tradeoff_figure(subset, label)
            made.append(save_figure(fig, folder / f"lag{suffix}.png"))
    return made


def tradeoff_points(rows: Sequence[dict]) -> list[dict]:
    """The accuracy-against-lag points of a set of sweep rows: for each method (and the
    fixed-lag method at each of its lags) the median over the rows of its lag behind the
    truth, p95 and median error."""
    suffix = "_lag_behind_truth_s"
    keys = sorted({k.removesuffix(suffix) for r in rows for k in r if k.endswith(suffix)})
    points = []
    for key in keys:
        method, _, lag_ms = key.partition("@")
        values = {
            name: np.nanmedian([r.get(f"{key}_{name}", np.nan) for r in rows] or [np.nan])
            for name in ("lag_behind_truth_s", "p95", "median")
        }
        if np.isfinite(values["p95"]):
            points.append(
                {
                    "method": method,
                    "published_lag_s": float(lag_ms) / 1e3 if lag_ms else 0.0,
                    **{k: float(v) for k, v in values.items()},
                }
            )
    return points


def lag_tradeoff_figure(rows: Sequence[dict], label: str = "") -> Figure:
    """The accuracy against lag per condition (the median over its points of the grid)."""
    conditions = sorted({r["condition"] for r in rows if "error" not in r})
    fig, axes = plt.subplots(
        1,
        len(conditions),
        figsize=(3.6 * len(conditions) + 1.0, 3.8),
        squeeze=False,
        sharey=True,
        constrained_layout=True,
    )
    for ax, condition in zip(axes[0], conditions, strict=True):
        draw_lag(ax, tradeoff_points([r for r in rows if r.get("condition") == condition]))
        ax.set_title(condition)
        ax.xaxis.label.set_size(7)
    axes[0][0].legend(fontsize=6, ncol=2)
    fig.suptitle(
        "Accuracy against lag: the median over the grid's points of each condition "
        f"(fixed-lag labelled by its published lag, ms){label}",
        fontsize=9,
    )
    return fig


def error_heatmap(rows: Sequence[dict], method: str, statistic: str, label: str = "") -> Figure:
    """One statistic of one method's error; on the p95 maps the cells within the paper's
    bound are framed."""
    bound = PAPER_P95_BOUND if statistic == "p95" else None
    return heatmap_figure(
        rows,
        f"{method}_{statistic}",
        f"{method}: {statistic} percentage error of mu, lag removed{label}"
        + (f" (framed: within the paper's {bound:g} %)" if bound else ""),
        framed=(lambda v: v <= bound) if bound is not None else None,
        unit="%",
    )


def utilisation_heatmap(rows: Sequence[dict], label: str = "") -> Figure:
    """The car's adhesion utilisation, 0-100 %, the cells at the goal or above framed."""
    return heatmap_figure(
        rows,
        "utilisation",
        f"Adhesion utilisation (car){label} (framed: at least {UTILISATION_GOAL:g} %)",
        framed=lambda v: v >= UTILISATION_GOAL,
        unit="%",
        better_high=True,
        vmin=0.0,
        vmax=100.0,
    )


def heatmap_figure(
    rows: Sequence[dict],
    key: str,
    title: str,
    *,
    framed: Callable[[float], bool] | None = None,
    unit: str = "",
    better_high: bool = False,
    vmin: float = 0.0,
    vmax: float | None = None,
) -> Figure:
    """One measure, all conditions on one colour scale so that they compare at a glance;
    the cells ``framed`` accepts are outlined (the paper's bound, the utilisation goal)."""
    conditions = sorted({r["condition"] for r in rows})
    latencies = sorted({r["latency_ms"] for r in rows})
    noises = sorted({r["noise_scale"] for r in rows})
    grids = {c: error_grid(rows, c, key, latencies, noises) for c in conditions}
    if vmax is None:
        finite = [g[np.isfinite(g)] for g in grids.values()]
        vmax = max((float(f.max()) for f in finite if f.size), default=1.0) or 1.0
    fig, axes = plt.subplots(
        1,
        len(conditions),
        figsize=(3.2 * len(conditions) + 1.0, 3.4),
        squeeze=False,
        constrained_layout=True,
    )
    image = None
    cmap = "viridis" if better_high else "viridis_r"
    for ax, condition in zip(axes[0], conditions, strict=True):
        image = _panel(ax, grids[condition], vmin, vmax, cmap, framed)
        ax.set_xticks(range(len(latencies)), [f"{v:g}" for v in latencies])
        ax.set_yticks(range(len(noises)), [f"{v:g}" for v in noises])
        ax.set_xlabel("one-way latency, ms")
        ax.set_title(condition)
    axes[0][0].set_ylabel("noise x nominal")
    if image is not None:
        fig.colorbar(image, ax=axes[0].tolist(), shrink=0.85, label=unit)
    fig.suptitle(title)
    return fig


def error_grid(
    rows: Sequence[dict], condition: str, key: str, latencies: list, noises: list
) -> np.ndarray:
    """noise x latency array of ``key`` for ``condition``, the mean over seeds (NaN where
    no point ran or the point failed)."""
    cells: dict[tuple[int, int], list[float]] = {}
    for r in rows:
        if r["condition"] == condition:
            cell = (noises.index(r["noise_scale"]), latencies.index(r["latency_ms"]))
            cells.setdefault(cell, []).append(r.get(key, np.nan))
    grid = np.full((len(noises), len(latencies)), np.nan)
    for (i, j), values in cells.items():
        grid[i, j] = np.mean(values)
    return grid


def _panel(
    ax: Axes,
    grid: np.ndarray,
    vmin: float,
    vmax: float,
    cmap: str,
    framed: Callable[[float], bool] | None,
) -> AxesImage:
    """One condition: the colour map with each value written in its cell, the cells
    ``framed`` accepts outlined."""
    image = ax.imshow(grid, origin="lower", cmap=cmap, aspect="auto", vmin=vmin, vmax=vmax)
    dark_above = vmin + 0.45 * (vmax - vmin)
    for (i, j), value in np.ndenumerate(grid):
        if not np.isfinite(value):
            continue
        dark = value < dark_above if cmap == "viridis" else value > dark_above
        ax.text(
            j,
            i,
            f"{value:.1f}",
            ha="center",
            va="center",
            fontsize=7,
            color="white" if dark else "black",
        )
        if framed is not None and framed(value):
            ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, edgecolor="k", lw=1.2))
    return image
