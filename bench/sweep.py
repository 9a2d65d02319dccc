"""Latency x noise x condition sweeps on the lock-step simulator.

Each point is one lock-step run of a seed condition with the gateway's latency (both
directions) and noise scale set, analysed in memory by the same code as ``bench report``
(no log files): the paper's online estimate and the other methods (the Kalman baseline, the
fixed-lag method, and the latter at the lags of the accuracy-against-lag figure) replayed on
the same frames. Points run in parallel processes here, or on a dask.distributed cluster
(whose workers need this project installed).
"""

from __future__ import annotations

import functools
import itertools
import math
import os
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, replace
from datetime import datetime
from pathlib import Path

from bench.analysis.evaluate import TRADEOFF_LAGS_S, evaluate
from bench.analysis.logs import RunData, read_segment
from bench.analysis.sweep_report import write_results
from bench.codec import Catalogue
from bench.errors import BenchError
from bench.rig.lockstep import Lockstep
from bench.rig.plan import RigPlan, make_plan
from bench.scenario import load_scenario

METHODS = ("paper", "kalman", "fixed-lag")
DEFAULT_LATENCIES_MS = (0, 20, 50, 100, 150, 200)
DEFAULT_NOISE = (0, 0.5, 1, 2, 4)
DEFAULT_CONDITIONS = ("C1", "C2", "C3", "C4", "C5")


@dataclass(frozen=True)
class Point:
    condition: str
    latency_ms: float
    noise_scale: float
    seed: int = 0
    wsp: str = "adaptive"


def grid(
    conditions: Sequence[str],
    latencies_ms: Sequence[float],
    noise_scales: Sequence[float],
    seeds: int = 1,
    wsps: Sequence[str] = ("adaptive",),
) -> list[Point]:
    return [
        Point(c, lat, n, s, w)
        for w, c, lat, n, s in itertools.product(
            wsps, conditions, latencies_ms, noise_scales, range(seeds)
        )
    ]


#: A quick subset of the default grid (24 points): each condition at 0 and 100 ms with the
#: nominal noise, the sliding conditions without noise at 0 ms, the non-sliding ones at 0 and
#: 4x noise, and every condition at the grid's corner (200 ms, 4x). The sweep lane of CI and
#: ``benchmarks/sweep.py --quick`` run it (``pytest -m quick``).
QUICK_SUBSET = frozenset(
    {
        *grid(("C2", "C3"), (0, 100), (0, 1)),
        *grid(("C2", "C3"), (100,), (4,)),
        *grid(("C1", "C4", "C5"), (0, 100), (1,)),
        *grid(("C1", "C4", "C5"), (0,), (0,)),
        *grid(DEFAULT_CONDITIONS, (200,), (4,)),
    }
)


@functools.lru_cache(maxsize=4)
def _catalogue(path: str | None) -> Catalogue:
    return Catalogue.load(path)


def point_plan(point: Point, catalogue: Catalogue) -> RigPlan:
    """The rig of one point: the condition's scenario (its seed moved by the point's), the
    point's latency both ways and noise scale, no per-message rules, the point's WSP."""
    scenario = load_scenario(point.condition)
    scenario = replace(scenario, seed=scenario.seed + point.seed)
    setup = replace(
        scenario.gateway,
        latency_s=point.latency_ms / 1e3,
        rules=(),
        noise_scale=scenario.gateway.noise_scale * point.noise_scale,
    )
    return make_plan(scenario, point.condition, setup, catalogue, wsp=point.wsp)


def run_point(
    point: Point,
    methods: tuple[str, ...] = METHODS,
    dbc: str | None = None,
    lags: tuple[float, ...] = TRADEOFF_LAGS_S,
) -> dict:
    """One lock-step run, analysed: a flat row (JSON-ready). ``lags``: the fixed-lag
    method's lags for the accuracy against lag (columns ``fixed-lag@MS_...``)."""
    catalogue = _catalogue(dbc)
    plan = point_plan(point, catalogue)
    scenario, setup = plan.scenario, plan.gateway
    sim = Lockstep(plan, catalogue)
    result = sim.run()
    analysis_started = time.perf_counter()
    segments = {s: read_segment(s, result.frames[s], catalogue) for s in catalogue.segments}
    estimator = sim.by_name["estimator"].host.node
    manifest = {
        "scenario": asdict(scenario),
        "gateway": asdict(setup),
        "axles": plan.vehicle.axles,
    }
    nodes = {"estimator": {"host": {"node_stats": {"pressure_delay_s": estimator.bank.delay_s}}}}
    metrics = evaluate(
        RunData(None, manifest, segments, nodes), catalogue, methods, tradeoff_lags_s=lags
    )
    row: dict = {
        **asdict(point),
        "simulated_s": result.simulated_s,
        "wall_s": result.wall_s,
        "analysis_s": time.perf_counter() - analysis_started,
        "stopped": result.stopped,
        "stopping_distance_m": (metrics.get("stopping") or {}).get("stopping_distance_m"),
        "wsp_cycles": sum(metrics.get("wsp_cycles") or []) / 4,
        **_wsp_columns(metrics.get("wsp"), metrics.get("air_consumed_nl")),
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
        valid = (acc or {}).get("valid_only") or {}
        row[f"{method}_valid_median"] = valid.get("median", math.nan)
        row[f"{method}_valid_p95"] = valid.get("p95", math.nan)
        row[f"{method}_coverage"] = _number((acc or {}).get("coverage"))
        row[f"{method}_published_lag_s"] = _number((acc or {}).get("published_lag_s"))
    available = metrics.get("available") or {}
    for name in ("median", "p95", "coverage_after_first"):
        row[f"available_{name}"] = _number(available.get(name))
    for point in metrics.get("lag_tradeoff") or []:
        key = point["method"]
        if key == "fixed-lag":
            key = f"fixed-lag@{1e3 * point['published_lag_s']:.0f}"
        for name in ("median", "p95", "lag_behind_truth_s"):
            row[f"{key}_{name}"] = _number(point.get(name))
    return row


def _number(value: object) -> float:
    return float(value) if isinstance(value, int | float) else math.nan


def _wsp_columns(wsp: dict | None, air: float | None) -> dict:
    """The WSP-test measures of a point (NaN where the run has none)."""
    if wsp is None:
        return dict.fromkeys(
            ("utilisation", "stop_vs_ideal", "longest_lock_s", "deepest_slip_m_s", "air_nl"),
            math.nan,
        )
    return {
        "utilisation": 100 * wsp["utilisation"]["car"],
        "stop_vs_ideal": wsp["stop_vs_ideal"] if wsp["stop_vs_ideal"] is not None else math.nan,
        "longest_lock_s": max(wsp["longest_lock_s"]),
        "deepest_slip_m_s": max(wsp["deepest_slip_m_s"]),
        "air_nl": air if air is not None else math.nan,
    }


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
    lags: tuple[float, ...] = TRADEOFF_LAGS_S,
) -> Iterator[tuple[int, dict]]:
    """``(index, row)`` of each point as it completes, in parallel.

    ``executor``: "local" (a process pool of ``jobs`` workers) or "dask" (the workers of
    the dask.distributed scheduler at ``scheduler``, which need this project installed).
    A point that raises gives a row with an ``error`` field; the others go on.
    """
    task = functools.partial(run_point, methods=methods, lags=lags)
    if executor == "dask":
        if not scheduler:
            raise SweepError("--executor dask needs --scheduler tcp://HOST:PORT")
        try:
            from distributed import Client
            from distributed import as_completed as dask_completed
        except ImportError:
            raise SweepError(
                "--executor dask needs dask.distributed: pip install -e '.[dask]'"
            ) from None

        try:
            client = Client(scheduler, timeout=connect_timeout_s)
        except OSError as exc:
            raise SweepError(f"cannot reach the dask scheduler {scheduler}: {exc}") from None
        with client:
            futures = client.map(task, list(points), pure=False)
            index = {f.key: i for i, f in enumerate(futures)}
            for future in dask_completed(futures):
                i = index[future.key]
                yield i, _result(future.result, points[i])
    elif executor == "local":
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


def sweep(
    points: Sequence[Point],
    out: Path,
    methods: tuple[str, ...] = METHODS,
    *,
    progress: Callable[[dict], None] | None = None,
    **options,
) -> list[dict]:
    """Run ``points`` (options as :func:`iter_points`) and write the sweep directory ``out``
    (bench.analysis.sweep_report). Interrupted, it writes the points done so far."""
    start = time.perf_counter()
    done: dict[int, dict] = {}
    settings = {
        "methods": list(methods),
        "lags_s": list(options.get("lags", TRADEOFF_LAGS_S)),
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
