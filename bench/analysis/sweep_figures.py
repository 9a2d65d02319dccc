"""The heat maps of a sweep: error against latency x noise, a panel per condition."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.image import AxesImage
from matplotlib.patches import Rectangle

from bench.analysis.plotting import plt, save_figure

#: The paper's bound on the p95 error for the sliding conditions, %: cells within it are framed.
PAPER_P95_BOUND = 5.0
STATISTICS = ("p95", "median")


def heatmaps(folder: Path, rows: Sequence[dict], methods: Iterable[str]) -> list[str]:
    """``METHOD-STATISTIC.png`` for each statistic and method; their paths for report.md."""
    folder.mkdir(parents=True, exist_ok=True)
    made = []
    for statistic in STATISTICS:
        for method in methods:
            fig = heatmap_figure(rows, method, statistic)
            made.append(save_figure(fig, folder / f"{method}-{statistic}.png"))
    return made


def heatmap_figure(rows: Sequence[dict], method: str, statistic: str) -> Figure:
    """One statistic of one method's error, all conditions on one colour scale so that they
    compare at a glance; on the p95 maps the cells within the paper's bound are framed."""
    conditions = sorted({r["condition"] for r in rows})
    latencies = sorted({r["latency_ms"] for r in rows})
    noises = sorted({r["noise_scale"] for r in rows})
    key = f"{method}_{statistic}"
    grids = {c: error_grid(rows, c, key, latencies, noises) for c in conditions}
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
    for ax, condition in zip(axes[0], conditions, strict=True):
        image = _panel(ax, grids[condition], vmax, frame=statistic == "p95")
        ax.set_xticks(range(len(latencies)), [f"{v:g}" for v in latencies])
        ax.set_yticks(range(len(noises)), [f"{v:g}" for v in noises])
        ax.set_xlabel("one-way latency, ms")
        ax.set_title(condition)
    axes[0][0].set_ylabel("noise x nominal")
    if image is not None:
        fig.colorbar(image, ax=axes[0].tolist(), shrink=0.85, label="%")
    framed = f" (framed: within the paper's {PAPER_P95_BOUND:g} %)" if statistic == "p95" else ""
    fig.suptitle(f"{method}: {statistic} percentage error of mu, lag removed{framed}")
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


def _panel(ax: Axes, grid: np.ndarray, vmax: float, frame: bool) -> AxesImage:
    """One condition: the colour map with each value written in its cell (``frame``: the
    cells within the paper's bound outlined)."""
    image = ax.imshow(grid, origin="lower", cmap="viridis_r", aspect="auto", vmin=0, vmax=vmax)
    for (i, j), value in np.ndenumerate(grid):
        if not np.isfinite(value):
            continue
        ax.text(
            j,
            i,
            f"{value:.1f}",
            ha="center",
            va="center",
            fontsize=7,
            color="white" if value > 0.45 * vmax else "black",
        )
        if frame and value <= PAPER_P95_BOUND:
            ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, edgecolor="k", lw=1.2))
    return image
