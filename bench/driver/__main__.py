"""``python -m bench.driver``: the driver's brake controller as its own process."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from bench.argparsing import ArgumentParser
from bench.driver.node import DriverNode
from bench.errors import entry_point
from bench.runtime.process import (
    add_bus_arguments,
    add_runner_arguments,
    add_secoc_arguments,
    run_node_process,
)
from bench.scenario import load_scenario
from bench.vehicle import load_vehicle


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog="bench-driver",
        description="The driver's brake controller: releases for the scenario's lead-in, then "
        "plays its [[brake]] steps as BrakeCommand frames (20 ms) with the load's car mass.",
    )
    parser.add_argument("--scenario", default="C1", help="built-in name or TOML path")
    add_bus_arguments(parser)
    add_runner_arguments(parser)
    add_secoc_arguments(parser)
    return parser


def node_from_args(args: argparse.Namespace) -> DriverNode:
    """The driver of the scenario the flags name (a BenchError if it is bad)."""
    scenario = load_scenario(args.scenario)
    return DriverNode(scenario, load_vehicle(scenario.vehicle).mass(scenario.train.load))


@entry_point
def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_node_process(args, node_from_args(args))


if __name__ == "__main__":
    sys.exit(main())
