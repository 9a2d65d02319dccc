"""``bench agent NODE``: one node of an attached rig (a docker compose service), started
with the command a ``bench run --attach`` publishes for it."""

from __future__ import annotations

import argparse
from pathlib import Path

from bench.rig.attach import Agent
from bench.rig.plan import ATTACHABLE


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "agent",
        help="run one node for a bench run that attaches it (docker compose)",
        description="Wait for a `bench run --attach NODE,...` to publish its invitation in "
        "the runs directory, start NODE with the command it gives (report, log and ready "
        "file in the run directory), stop it when the run ends or the run's supervisor is "
        "gone, and exit with the node's status. One run per agent.",
    )
    parser.add_argument("node", choices=ATTACHABLE)
    parser.add_argument(
        "--runs",
        type=Path,
        default=Path("runs"),
        help="the runs directory the supervisor publishes in (default runs)",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    return Agent(args.runs, args.node, show=lambda line: print(line, flush=True)).serve()
