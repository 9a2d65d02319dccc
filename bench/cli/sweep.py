"""``bench sweep``: latency x noise x condition on the lock-step simulator."""

from __future__ import annotations

import argparse
import math
import sys
from datetime import datetime
from pathlib import Path

from tqdm import tqdm

from bench.analysis.evaluate import TRADEOFF_LAGS_S
from bench.codec import Catalogue
from bench.rig.hosts import WSP_KINDS, check_plan
from bench.runtime.process import fail
from bench.sweep import (
    DEFAULT_CONDITIONS,
    DEFAULT_LATENCIES_MS,
    DEFAULT_NOISE,
    METHODS,
    Point,
    grid,
    point_plan,
    sweep,
)


def latency_list(text: str) -> list[float]:
    """``0,20,50ms`` or ``0ms,0.02s``: a unit on the last value applies to bare ones."""
    parts = [p.strip() for p in text.split(",") if p.strip()]
    if not parts:
        raise argparse.ArgumentTypeError("no latency given")
    unit = "ms" if parts[-1].endswith("ms") else ("s" if parts[-1].endswith("s") else None)
    if unit is None:
        raise argparse.ArgumentTypeError(f"give a unit, e.g. {text}ms")
    out = []
    for part in parts:
        value, scale = part, 1.0 if unit == "ms" else 1e3
        if part.endswith("ms"):
            value, scale = part[:-2], 1.0
        elif part.endswith("s"):
            value, scale = part[:-1], 1e3
        try:
            ms = float(value) * scale
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a latency: {part!r}") from None
        if not 0.0 <= ms < math.inf:
            raise argparse.ArgumentTypeError(f"latency must be >= 0 (and finite): {part!r}")
        out.append(ms)
    return out


def lag_list(text: str) -> list[float]:
    """The fixed-lag method's lags, as latencies (``20,50,100ms``), in seconds; ``none``: no
    lags. Each must fit the DBC's Lag signal (at most 255 ms)."""
    if text.strip().lower() == "none":
        return []
    lags = [ms / 1e3 for ms in latency_list(text)]
    wrong = [lag for lag in lags if not 0.0 < lag <= 0.255]
    if wrong:
        raise argparse.ArgumentTypeError(
            f"a lag must be above 0 and at most 255 ms: {1e3 * wrong[0]:g} ms"
        )
    return lags


def number_list(text: str) -> list[float]:
    try:
        values = [float(p) for p in text.split(",") if p.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected numbers separated by commas: {text!r}"
        ) from None
    if not values or not all(0.0 <= v < math.inf for v in values):
        raise argparse.ArgumentTypeError(f"expected numbers >= 0: {text!r}")
    return values


def name_list(text: str) -> list[str]:
    return [p.strip() for p in text.split(",") if p.strip()]


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "sweep",
        help="latency x noise x condition sweep on the lock-step simulator",
        description="Run every combination as a lock-step run, analysed in memory like bench "
        "report; write results.csv, results.json, heat maps and report.md.",
    )
    parser.add_argument(
        "--latency",
        type=latency_list,
        default=list(DEFAULT_LATENCIES_MS),
        metavar="LIST",
        help="one-way gateway latencies (default 0,20,50,100,150,200ms)",
    )
    parser.add_argument(
        "--noise",
        type=number_list,
        default=list(DEFAULT_NOISE),
        metavar="LIST",
        help="noise scales x nominal (default 0,0.5,1,2,4)",
    )
    parser.add_argument(
        "--conditions",
        type=name_list,
        default=list(DEFAULT_CONDITIONS),
        metavar="LIST",
        help="scenarios (default C1,C2,C3,C4,C5)",
    )
    parser.add_argument("--seeds", type=int, default=1, help="seeds per point (default 1)")
    parser.add_argument(
        "--methods",
        type=name_list,
        default=list(METHODS),
        metavar="LIST",
        help="paper (online), kalman and fixed-lag (replayed on the same frames); "
        "default all three",
    )
    parser.add_argument(
        "--lags",
        type=lag_list,
        default=list(TRADEOFF_LAGS_S),
        metavar="LIST",
        help="the fixed-lag method's lags for the accuracy against lag, each replayed on "
        "every point (default 20,50,100,150,200ms; none: no such figure)",
    )
    parser.add_argument(
        "--wsp",
        type=name_list,
        default=["adaptive"],
        metavar="LIST",
        help="the brake unit's WSPs to run every point with (adaptive, classic, off; "
        "default adaptive); two side by side: --wsp adaptive,classic",
    )
    parser.add_argument("--jobs", type=int, help="local worker processes (default: cores)")
    parser.add_argument("--executor", choices=("local", "dask"), default="local")
    parser.add_argument("--scheduler", help="dask.distributed scheduler, tcp://HOST:PORT")
    parser.add_argument(
        "--connect-timeout",
        type=float,
        default=10.0,
        metavar="S",
        help="give up on an unreachable scheduler after S seconds (default 10)",
    )
    parser.add_argument("--out", type=Path, help="sweep directory (default runs/sweep-DATE)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    unknown = [m for m in args.methods if m not in METHODS]
    if unknown or not args.methods:
        known = ", ".join(METHODS)
        return fail(f"--methods: unknown {', '.join(unknown) or '(none)'} ({known})", 2)
    if args.seeds < 1:
        return fail("--seeds must be >= 1", 2)
    wrong = [w for w in args.wsp if w not in WSP_KINDS]
    if wrong or not args.wsp:
        return fail(f"--wsp: unknown {', '.join(wrong) or '(none)'} ({', '.join(WSP_KINDS)})", 2)
    if args.executor == "dask" and not args.scheduler:
        return fail("--executor dask needs --scheduler tcp://HOST:PORT", 2)
    if args.jobs is not None and args.jobs < 1:
        return fail("--jobs must be >= 1", 2)
    if not args.conditions:
        return fail("--conditions: no scenario given", 2)
    catalogue = Catalogue.load()
    for condition in args.conditions:
        check_plan(point_plan(Point(condition, 0.0, 1.0), catalogue), catalogue)
    points = grid(args.conditions, args.latency, args.noise, args.seeds, args.wsp)
    out = args.out or Path("runs") / f"sweep-{datetime.now():%Y%m%d-%H%M%S}"
    if out.exists() and any(out.iterdir()):
        return fail(f"sweep directory {out} exists and is not empty", 2)
    print(f"{len(points)} points on {args.executor} -> {out}")
    bar = None
    if not args.no_progress:
        bar = tqdm(total=len(points), unit="point", smoothing=0.1)

    def progress(row: dict) -> None:
        if bar is not None:
            bar.set_postfix_str(
                f"{row['condition']} {row['wsp']} {row['latency_ms']:g}ms x{row['noise_scale']:g}"
                f" p95 {row.get('paper_p95', float('nan')):.1f}%"
            )
            bar.update()

    try:
        rows = sweep(
            points,
            out,
            tuple(args.methods),
            jobs=args.jobs,
            executor=args.executor,
            scheduler=args.scheduler,
            connect_timeout_s=args.connect_timeout,
            progress=progress,
            lags=tuple(args.lags),
        )
    except KeyboardInterrupt:
        if bar is not None:
            bar.close()
        done = bar.n if bar is not None else "the"
        print(f"interrupted: {done} finished points written to {out}", file=sys.stderr)
        return 130
    finally:
        if bar is not None:
            bar.close()
    failed = [r for r in rows if "error" in r]
    for row in failed:
        print(
            f"point {row['condition']} {row['latency_ms']:g} ms x{row['noise_scale']:g} "
            f"seed {row['seed']} failed: {row['error']}",
            file=sys.stderr,
        )
    simulated = sum(r.get("simulated_s", 0.0) for r in rows)
    print(f"{len(rows)} points, {simulated:.0f} s simulated -> {out / 'report.md'}")
    return 1 if failed else 0
