"""``python -m bench.rig.node_process PLAN NODE``: one node of a run, built from the run's plan.

Every node process of a ``bench run`` is this command (the recorder excepted, which has no
host): it loads the plan the supervisor wrote (:mod:`bench.rig.planfile`), builds the
node's host with :func:`bench.rig.hosts.build_host`, the lock-step's builder, and runs it
in real time with the runner options it is given (bus, checkpoint, report, spare...).
The nodes' own commands (``python -m plant`` ...) stay for a node on its own, on a bench
of somebody else's.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from bench.argparsing import ArgumentParser
from bench.codec import Catalogue
from bench.errors import UsageError, entry_point
from bench.rig.hosts import Host, build_host
from bench.rig.plan import NodePlan, RecorderSettings, RigPlan
from bench.rig.planfile import load_plan
from bench.runtime.process import (
    add_bus_arguments,
    add_runner_arguments,
    add_secoc_arguments,
    run_host_process,
    secoc_key_from_args,
)


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog="python -m bench.rig.node_process",
        description="One node of a bench run, built from the plan its supervisor wrote into "
        "the run directory (bench run starts these itself).",
    )
    parser.add_argument("plan", type=Path, help="the run's plan file (RUN/plan.pickle)")
    parser.add_argument("node", help="the node of the plan to run (plant, brake_unit, ...)")
    add_bus_arguments(parser)
    add_runner_arguments(parser)
    add_secoc_arguments(parser)
    return parser


def plan_node(plan: RigPlan, name: str) -> NodePlan:
    """Node ``name`` of ``plan``, one that runs as this command (a UsageError if not)."""
    try:
        node = plan.node(name)
    except KeyError:
        raise UsageError("node", f"the plan has no {name!r} ({', '.join(plan.names)})") from None
    if isinstance(node.settings, RecorderSettings):
        raise UsageError("node", "the recorder runs as python -m bench.recorder")
    return node


def host_from_plan(
    plan: RigPlan, node: NodePlan, catalogue: Catalogue, secoc_key: bytes | None = None
) -> tuple[Host, tuple[str, ...]]:
    """The host of ``node`` of ``plan`` and the segments it sits on."""
    host = build_host(node, plan, catalogue, secoc_key)
    return host, host.segments  # the gateway's: every segment, between them


@entry_point
def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    plan = load_plan(args.plan)
    node = plan_node(plan, args.node)
    key = secoc_key_from_args(args)

    def make(catalogue: Catalogue) -> tuple[Host, tuple[str, ...]]:
        return host_from_plan(plan, node, catalogue, key)

    # the name its log lines and errors carry: the DBC node's, as the nodes' own commands
    name = node.heartbeat or node.name
    return run_host_process(args, make, name, checkpointable=node.resumable)


if __name__ == "__main__":
    sys.exit(main())
