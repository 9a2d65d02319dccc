"""``python -m bench.driver``: the driver's brake controller as its own process."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from bench.argparsing import ArgumentParser
from bench.config import ConfigError
from bench.driver.node import DriverNode
from bench.runtime.process import (
    EXIT_USAGE,
    add_bus_arguments,
    add_runner_arguments,
    add_secoc_arguments,
    fail,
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
    """The driver of the scenario the flags name (a ConfigError if it is bad)."""
    scenario = load_scenario(args.scenario)
    return DriverNode(scenario, load_vehicle(scenario.vehicle).mass(scenario.train.load))


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        node = node_from_args(args)
    except (ConfigError, ValueError) as exc:
        return fail(str(exc), EXIT_USAGE)
    return run_node_process(args, node)


if __name__ == "__main__":
    sys.exit(main())
