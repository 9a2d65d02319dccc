"""Latency x noise x condition sweeps on the lock-step simulator.

Each point is one lock-step run of a seed condition with the gateway's latency (both
directions) and noise scale set, analysed in memory by the same code as ``bench report``
(no log files): the paper's online estimate and, if asked, the Kalman baseline replayed on
the same frames. Points run in parallel processes here, or on a dask.distributed cluster
(whose workers need this project installed).
"""

from __future__ import annotations

import csv
import functools
import itertools
import math
import os
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, replace
from datetime import datetime
from pathlib import Path

from bench.analysis.evaluate import evaluate
from bench.analysis.logs import RunData, read_segment
from bench.codec import Catalogue
from bench.codec.catalogue import SEGMENTS
from bench.lockstep import Lockstep
from bench.runtime.process import write_json
from bench.scenario import load_scenario

METHODS = ("paper", "kalman")
DEFAULT_LATENCIES_MS = (0, 20, 50, 100, 150, 200)
DEFAULT_NOISE = (0, 0.5, 1, 2, 4)
DEFAULT_CONDITIONS = ("C1", "C2", "C3", "C4", "C5")


@dataclass(frozen=True)
class Point:
    condition: str
    latency_ms: float
    noise_scale: float
    seed: int = 0


def grid(
    conditions: Sequence[str],
    latencies_ms: Sequence[float],
    noise_scales: Sequence[float],
    seeds: int = 1,
) -> list[Point]:
    return [
        Point(c, lat, n, s)
        for c, lat, n, s in itertools.product(conditions, latencies_ms, noise_scales, range(seeds))
    ]


@functools.lru_cache(maxsize=4)
def _catalogue(path: str | None) -> Catalogue:
    return Catalogue.load(path)


def run_point(point: Point, methods: tuple[str, ...] = METHODS, dbc: str | None = None) -> dict:
    """One lock-step run, analysed: a flat row (JSON-ready)."""
    from bench.supervisor import loop_delay

    catalogue = _catalogue(dbc)
    scenario = load_scenario(point.condition)
    scenario = replace(scenario, seed=scenario.seed + point.seed)
    setup = replace(
        scenario.gateway,
        latency_s=point.latency_ms / 1e3,
        rules=(),
        noise_scale=scenario.gateway.noise_scale * point.noise_scale,
    )
    delay = loop_delay(catalogue, setup)
    sim = Lockstep(scenario, setup, catalogue, delay)
    result = sim.run()
    segments = {s: read_segment(s, result.frames[s], catalogue) for s in SEGMENTS}
    estimator = next(h for h in sim.hosts if h.name == "estimator").host.node
    manifest = {"scenario": asdict(scenario), "gateway": asdict(setup)}
    nodes = {"estimator": {"host": {"node_stats": {"pressure_delay_s": estimator.bank.delay_s}}}}
    metrics = evaluate(
        RunData(None, manifest, segments, nodes), catalogue, baseline="kalman" in methods
    )
    row: dict = {
        **asdict(point),
        "simulated_s": result.simulated_s,
        "wall_s": result.wall_s,
        "stopped": result.stopped,
        "stopping_distance_m": (metrics.get("stopping") or {}).get("stopping_distance_m"),
        "wsp_cycles": sum(metrics.get("wsp_cycles") or []) / 4,
    }
    accuracy = metrics.get("accuracy") or {}
    for method in methods:
        acc = accuracy.get(method)
        stats = acc["lag_removed"] if acc else {}
        for key in ("median", "p95", "max", "rmse"):
            row[f"{method}_{key}"] = stats.get(key, math.nan)
        row[f"{method}_lag_s"] = acc["lag_s"] if acc else math.nan
        row[f"{method}_finite"] = bool(acc) and all(
            math.isfinite(stats.get(k, math.nan)) for k in ("median", "p95", "max", "rmse")
        )
    return row


def run_points(
    points: Sequence[Point],
    methods: tuple[str, ...] = METHODS,
    *,
    jobs: int | None = None,
    executor: str = "local",
    scheduler: str | None = None,
    progress: Callable[[dict], None] | None = None,
) -> list[dict]:
    """All points, in parallel; rows in the order of ``points``."""
    rows: dict[int, dict] = {}
    task = functools.partial(run_point, methods=methods)
    if executor == "dask":
        from distributed import Client, as_completed

        if not scheduler:
            raise ValueError("--executor dask needs --scheduler tcp://HOST:PORT")
        with Client(scheduler) as client:
            futures = client.map(task, list(points), pure=False)
            index = {f.key: i for i, f in enumerate(futures)}
            for future in as_completed(futures):
                rows[index[future.key]] = future.result()
                if progress:
                    progress(rows[index[future.key]])
    elif executor == "local":
        from concurrent.futures import ProcessPoolExecutor, as_completed

        workers = jobs or os.cpu_count() or 1
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = {pool.submit(task, p): i for i, p in enumerate(points)}
            for future in as_completed(futures):
                rows[futures[future]] = future.result()
                if progress:
                    progress(rows[futures[future]])
    else:
        raise ValueError(f"unknown executor {executor!r} (local or dask)")
    return [rows[i] for i in range(len(points))]


def write_results(out: Path, rows: Sequence[dict], settings: dict) -> None:
    """results.csv, results.json, heat maps and report.md of a sweep."""
    out.mkdir(parents=True, exist_ok=True)
    with (out / "results.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    write_json(out / "results.json", {"settings": settings, "points": list(rows)})
    figures = heatmaps(out / "figures", rows, settings["methods"])
    (out / "report.md").write_text(_markdown(rows, settings, figures))


def heatmaps(folder: Path, rows: Sequence[dict], methods: Iterable[str]) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    folder.mkdir(parents=True, exist_ok=True)
    made = []
    conditions = sorted({r["condition"] for r in rows})
    latencies = sorted({r["latency_ms"] for r in rows})
    noises = sorted({r["noise_scale"] for r in rows})
    for metric in ("p95", "median"):
        for method in methods:
            fig, axes = plt.subplots(
                1, len(conditions), figsize=(3.6 * len(conditions), 3.6), squeeze=False
            )
            for ax, condition in zip(axes[0], conditions, strict=True):
                grid_ = np.full((len(noises), len(latencies)), np.nan)
                for r in rows:
                    if r["condition"] != condition:
                        continue
                    i, j = noises.index(r["noise_scale"]), latencies.index(r["latency_ms"])
                    value = r.get(f"{method}_{metric}", np.nan)
                    grid_[i, j] = value if np.isnan(grid_[i, j]) else (grid_[i, j] + value) / 2
                image = ax.imshow(
                    grid_,
                    origin="lower",
                    cmap="viridis_r",
                    aspect="auto",
                    vmin=0,
                    vmax=np.nanmax(grid_) if np.isfinite(grid_).any() else 1,
                )
                for i in range(len(noises)):
                    for j in range(len(latencies)):
                        if np.isfinite(grid_[i, j]):
                            ax.text(
                                j,
                                i,
                                f"{grid_[i, j]:.1f}",
                                ha="center",
                                va="center",
                                fontsize=7,
                                color="white" if grid_[i, j] > 5 else "black",
                            )
                ax.set_xticks(range(len(latencies)), [f"{v:g}" for v in latencies])
                ax.set_yticks(range(len(noises)), [f"{v:g}" for v in noises])
                ax.set_xlabel("one-way latency, ms")
                ax.set_ylabel("noise x nominal")
                ax.set_title(condition)
                fig.colorbar(image, ax=ax, shrink=0.8)
            fig.suptitle(f"{method}: {metric} percentage error (lag removed)")
            fig.tight_layout()
            name = f"{method}-{metric}.png"
            fig.savefig(folder / name, dpi=90)
            plt.close(fig)
            made.append(f"figures/{name}")
    return made


def _markdown(rows: Sequence[dict], settings: dict, figures: Sequence[str]) -> str:
    methods = settings["methods"]
    lines = [
        "# Sweep",
        "",
        f"{len(rows)} lock-step points, {settings['wall_s']:.0f} s wall "
        f"({settings['executor']}, {settings.get('jobs') or 'all'} workers), "
        f"{sum(r['simulated_s'] for r in rows):.0f} s simulated.",
        "",
        "| condition | latency ms | noise | "
        + " | ".join(f"{m} median % | {m} p95 %" for m in methods)
        + " | stop m | WSP cycles |",
        "| --- | --- | --- | " + " | ".join("--- | ---" for _ in methods) + " | --- | --- |",
    ]
    for r in rows:
        cells = " | ".join(f"{r[f'{m}_median']:.2f} | {r[f'{m}_p95']:.2f}" for m in methods)
        stop = r["stopping_distance_m"]
        lines.append(
            f"| {r['condition']} | {r['latency_ms']:g} | {r['noise_scale']:g} | {cells}"
            f" | {stop:.0f} | {r['wsp_cycles']:.0f} |"
            if stop is not None
            else f"| {r['condition']} | {r['latency_ms']:g} | {r['noise_scale']:g} | {cells}"
            f" | - | {r['wsp_cycles']:.0f} |"
        )
    lines += [""] + [f"![{Path(f).stem}]({f})" for f in figures]
    return "\n".join(lines) + "\n"


def sweep(
    points: Sequence[Point],
    out: Path,
    methods: tuple[str, ...] = METHODS,
    *,
    jobs: int | None = None,
    executor: str = "local",
    scheduler: str | None = None,
    progress: Callable[[dict], None] | None = None,
) -> list[dict]:
    start = time.perf_counter()
    rows = run_points(
        points, methods, jobs=jobs, executor=executor, scheduler=scheduler, progress=progress
    )
    settings = {
        "methods": list(methods),
        "executor": executor,
        "jobs": jobs,
        "scheduler": scheduler,
        "wall_s": time.perf_counter() - start,
        "started": datetime.now().isoformat(),
        "points": len(points),
    }
    write_results(out, rows, settings)
    return rows
