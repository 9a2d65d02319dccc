"""``bench doctor``: what this machine gives the bench, and what each finding means."""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict

from bench.machine import findings


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "doctor",
        help="what this machine gives the bench (real-time scheduling, vcan, Docker, ...)",
        description="Probe what this machine gives the bench: SCHED_FIFO, the cgroup's "
        "real-time budget, cpu_dma_latency, vcan, cores, Docker and compose, a browser for "
        "--live, and say what each means for a run. Exit 0 whatever it finds.",
    )
    parser.add_argument("--json", action="store_true", help="print the findings as JSON")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    found = findings()
    if args.json:
        print(json.dumps([asdict(f) for f in found], indent=2))
        return 0
    width = max(len(f.name) for f in found)
    for f in found:
        mark = "ok " if f.ok else "-- "
        print(f"{mark}{f.name:<{width}}  {f.found}")
        print(f"   {'':<{width}}  {f.meaning}")
    return 0
