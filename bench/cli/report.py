"""``bench report RUN_DIR``: analyse a recorded run (again)."""

from __future__ import annotations

import argparse
from pathlib import Path

from bench.analysis.report import accuracy_summary, make_report


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "report",
        help="analyse a run directory: metrics.json, figures, report.md",
        description="Decode a run's candump logs with the DBC, compute the design.md section 5 "
        "accuracy (and the Kalman baseline on the same recorded frames), stopping distance, "
        "WSP cycles, bus load and the measured gateway latency; write metrics.json, "
        "figures/*.png and report.md into the run directory.",
    )
    parser.add_argument("run_dir", type=Path)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    result = make_report(args.run_dir)
    for line in accuracy_summary(result):
        print(line)
    print(f"wrote {args.run_dir / 'metrics.json'}, {args.run_dir / 'report.md'}")
    return 0
