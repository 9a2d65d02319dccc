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
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass, replace
from datetime import datetime
from pathlib import Path

from bench.analysis.evaluate import evaluate
from bench.analysis.logs import RunData, read_segment
from bench.codec import Catalogue
from bench.codec.catalogue import SEGMENTS
from bench.errors import BenchError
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


class SweepError(BenchError, RuntimeError):
    """The sweep cannot run: a bad executor setting or an unreachable scheduler."""


def iter_points(
    points: Sequence[Point],
    methods: tuple[str, ...] = METHODS,
    *,
    jobs: int | None = None,
    executor: str = "local",
    scheduler: str | None = None,
    connect_timeout_s: float = 10.0,
) -> Iterator[tuple[int, dict]]:
    """``(index, row)`` of each point as it completes, in parallel.

    ``executor``: "local" (a process pool of ``jobs`` workers) or "dask" (the workers of
    the dask.distributed scheduler at ``scheduler``, which need this project installed).
    A point that raises gives a row with an ``error`` field; the others go on.
    """
    task = functools.partial(run_point, methods=methods)
    if executor == "dask":
        if not scheduler:
            raise SweepError("--executor dask needs --scheduler tcp://HOST:PORT")
        from distributed import Client, as_completed

        try:
            client = Client(scheduler, timeout=connect_timeout_s)
        except OSError as exc:
            raise SweepError(f"cannot reach the dask scheduler {scheduler}: {exc}") from None
        with client:
            futures = client.map(task, list(points), pure=False)
            index = {f.key: i for i, f in enumerate(futures)}
            for future in as_completed(futures):
                i = index[future.key]
                yield i, _result(future.result, points[i])
    elif executor == "local":
        from concurrent.futures import ProcessPoolExecutor, as_completed

        workers = jobs or os.cpu_count() or 1
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = {pool.submit(task, p): i for i, p in enumerate(points)}
            try:
                for future in as_completed(futures):
                    i = futures[future]
                    yield i, _result(future.result, points[i])
            finally:
                for future in futures:
                    future.cancel()
    else:
        raise SweepError(f"unknown executor {executor!r} (local or dask)")


def _result(get: Callable[[], dict], point: Point) -> dict:
    try:
        return get()
    except Exception as exc:  # a failed point is reported in its row, not fatal
        return {**asdict(point), "error": f"{type(exc).__name__}: {exc}"}


def run_points(
    points: Sequence[Point],
    methods: tuple[str, ...] = METHODS,
    **options,
) -> list[dict]:
    """All points (options as :func:`iter_points`); rows in the order of ``points``."""
    rows = dict(iter_points(points, methods, **options))
    return [rows[i] for i in range(len(points))]


def write_results(out: Path, rows: Sequence[dict], settings: dict) -> None:
    """results.csv, results.json, heat maps and report.md of a sweep."""
    out.mkdir(parents=True, exist_ok=True)
    with (out / "results.csv").open("w", newline="") as handle:
        fields = list(dict.fromkeys(k for row in rows for k in row))  # error rows lack some
        writer = csv.DictWriter(handle, fieldnames=fields, restval="")
        writer.writeheader()
        writer.writerows(rows)
    write_json(out / "results.json", {"settings": settings, "points": list(rows)})
    figures = heatmaps(out / "figures", rows, settings["methods"])
    (out / "report.md").write_text(_markdown(rows, settings, figures))


#: The paper's bound on the p95 error for the sliding conditions, %: cells within it are framed.
PAPER_P95_BOUND = 5.0


def heatmaps(folder: Path, rows: Sequence[dict], methods: Iterable[str]) -> list[str]:
    """One figure per statistic and method: error vs latency x noise, a panel per
    condition on one colour scale (so the conditions compare at a glance); on the p95
    maps the cells within the paper's 5 % are framed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from matplotlib.patches import Rectangle

    folder.mkdir(parents=True, exist_ok=True)
    made = []
    conditions = sorted({r["condition"] for r in rows})
    latencies = sorted({r["latency_ms"] for r in rows})
    noises = sorted({r["noise_scale"] for r in rows})
    for metric in ("p95", "median"):
        for method in methods:
            grids = {c: _grid(rows, c, f"{method}_{metric}", latencies, noises) for c in conditions}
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
                grid_ = grids[condition]
                image = ax.imshow(
                    grid_, origin="lower", cmap="viridis_r", aspect="auto", vmin=0, vmax=vmax
                )
                for i in range(len(noises)):
                    for j in range(len(latencies)):
                        value = grid_[i, j]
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
                        if metric == "p95" and value <= PAPER_P95_BOUND:
                            ax.add_patch(
                                Rectangle(
                                    (j - 0.5, i - 0.5), 1, 1, fill=False, edgecolor="k", lw=1.2
                                )
                            )
                ax.set_xticks(range(len(latencies)), [f"{v:g}" for v in latencies])
                ax.set_yticks(range(len(noises)), [f"{v:g}" for v in noises])
                ax.set_xlabel("one-way latency, ms")
                ax.set_title(condition)
            axes[0][0].set_ylabel("noise x nominal")
            if image is not None:
                fig.colorbar(image, ax=axes[0].tolist(), shrink=0.85, label="%")
            framed = (
                f" (framed: within the paper's {PAPER_P95_BOUND:g} %)" if metric == "p95" else ""
            )
            fig.suptitle(f"{method}: {metric} percentage error of mu, lag removed{framed}")
            name = f"{method}-{metric}.png"
            fig.savefig(folder / name, dpi=90)
            plt.close(fig)
            made.append(f"figures/{name}")
    return made


def _grid(rows: Sequence[dict], condition: str, key: str, latencies: list, noises: list):
    """noise x latency array of ``key`` for ``condition``, the mean over seeds."""
    import numpy as np

    cells: dict[tuple[int, int], list[float]] = {}
    for r in rows:
        if r["condition"] == condition:
            cell = (noises.index(r["noise_scale"]), latencies.index(r["latency_ms"]))
            cells.setdefault(cell, []).append(r.get(key, np.nan))
    grid_ = np.full((len(noises), len(latencies)), np.nan)
    for (i, j), values in cells.items():
        grid_[i, j] = np.mean(values)
    return grid_


def _cell(value: object, spec: str) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return format(value, spec)


def _markdown(rows: Sequence[dict], settings: dict, figures: Sequence[str]) -> str:
    methods = settings["methods"]
    failed = [r for r in rows if "error" in r]
    simulated = sum(r.get("simulated_s", 0.0) for r in rows)
    lines = [
        "# Sweep",
        "",
        f"{len(rows)} of {settings['points']} lock-step points, {settings['wall_s']:.0f} s "
        f"wall ({settings['executor']}, {settings.get('jobs') or 'all'} workers), "
        f"{simulated:.0f} s simulated"
        + (", interrupted" if settings.get("interrupted") else "")
        + (f", {len(failed)} failed (see the error column of results.csv)" if failed else "")
        + ". Errors are percentage errors of mu with the lag removed (design.md section 5).",
        "",
        "| condition | latency ms | noise | seed | "
        + " | ".join(f"{m} median % | {m} p95 %" for m in methods)
        + " | stop m | WSP cycles/axle |",
        "| --- | --- | --- | --- | " + " | ".join("--- | ---" for _ in methods) + " | --- | --- |",
    ]
    for r in rows:
        cells = [r["condition"], f"{r['latency_ms']:g}", f"{r['noise_scale']:g}", str(r["seed"])]
        for m in methods:
            cells += [_cell(r.get(f"{m}_median"), ".2f"), _cell(r.get(f"{m}_p95"), ".2f")]
        cells += [_cell(r.get("stopping_distance_m"), ".0f"), _cell(r.get("wsp_cycles"), ".0f")]
        lines.append("| " + " | ".join(cells) + " |")
    lines += [""] + [f"![{Path(f).stem}]({f})" for f in figures]
    return "\n".join(lines) + "\n"


def sweep(
    points: Sequence[Point],
    out: Path,
    methods: tuple[str, ...] = METHODS,
    *,
    progress: Callable[[dict], None] | None = None,
    **options,
) -> list[dict]:
    """Run ``points`` (options as :func:`iter_points`) and write the sweep directory
    ``out`` (see :func:`write_results`). Interrupted, it writes the points done so far."""
    start = time.perf_counter()
    done: dict[int, dict] = {}
    settings = {
        "methods": list(methods),
        "executor": options.get("executor", "local"),
        "jobs": options.get("jobs"),
        "scheduler": options.get("scheduler"),
        "started": datetime.now().isoformat(),
        "points": len(points),
        "interrupted": False,
    }
    try:
        for i, row in iter_points(points, methods, **options):
            done[i] = row
            if progress:
                progress(row)
    except KeyboardInterrupt:
        settings["interrupted"] = True
        raise
    finally:
        if done:
            settings["wall_s"] = time.perf_counter() - start
            write_results(out, [done[i] for i in sorted(done)], settings)
    return [done[i] for i in range(len(points))]
