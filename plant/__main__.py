"""``plant-node`` / ``python -m plant``: the real-time train as its own process."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from bench.argparsing import ArgumentParser
from bench.errors import entry_point
from bench.runtime.process import add_bus_arguments, add_runner_arguments, run_node_process
from bench.scenario import load_scenario
from bench.vehicle import load_vehicle
from plant.node import PlantNode


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog="plant-node",
        description="Real-time train plant: one car, 4 wheelsets, Polach adhesion, brake force "
        "from brake cylinder pressure (seed eq. 2), toothed-wheel axle speed sensors. "
        "Integrates at 1 kHz; consumes BrakeCylinderPressure1..4, publishes AxleSpeed1..4, "
        "GroundTruthAxle1..4, GroundTruthTrain and PlantStatus on the plant segment. "
        "Before the first brake application traction holds the initial speed.",
    )
    parser.add_argument(
        "--scenario",
        default="C1",
        help="built-in scenario name (C1..C5, adhesion_drop) or a TOML path (default C1): "
        "initial speed, load, true wheel radii, adhesion condition and zones",
    )
    parser.add_argument(
        "--vehicle",
        help="vehicle file name or path (default: the scenario's, normally emu_car)",
    )
    add_bus_arguments(parser)
    add_runner_arguments(parser)
    return parser


def node_from_args(args: argparse.Namespace) -> PlantNode:
    """The plant the flags describe (a BenchError if they are bad)."""
    scenario = load_scenario(args.scenario)
    return PlantNode.from_scenario(scenario, load_vehicle(args.vehicle or scenario.vehicle))


@entry_point
def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_node_process(args, node_from_args(args))


if __name__ == "__main__":
    sys.exit(main())
