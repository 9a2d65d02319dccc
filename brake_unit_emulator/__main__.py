"""``brake-unit-node`` / ``python -m brake_unit_emulator``: the air braking unit as a process."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence

from bench.argparsing import ArgumentParser
from bench.codec import Catalogue
from bench.errors import UsageError, entry_point
from bench.runtime.process import (
    add_bus_arguments,
    add_runner_arguments,
    add_secoc_arguments,
    run_node_process,
)
from bench.vehicle import load_vehicle
from brake_unit_emulator.node import WSP_KINDS, BrakeUnitNode


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog="brake-unit-node",
        description="Air braking unit emulator: brake control unit (release / service / "
        "emergency / fail-safe FSM with load weighing), EP + relay valve pneumatics, one "
        "anti-slip valve per axle, wheel-slide protection. Consumes BrakeCommand and "
        "AxleSpeed1..4; publishes BrakeCylinderPressure1..4, BrakeControlState and "
        "BrakeUnitStatus on the vehicle segment. A missing brake command brakes as an "
        "emergency; an axle with no valid speed is never vented.",
    )
    parser.add_argument("--vehicle", help="vehicle file name or path (default emu_car)")
    parser.add_argument(
        "--wsp",
        choices=WSP_KINDS,
        default="adaptive",
        help="wheel-slide protection: adaptive (learnt adhesion level and slip regulation on "
        "delay-compensated speeds, default), classic (threshold vent / refill) or off "
        "(valves stay FILL)",
    )
    parser.add_argument(
        "--startup-timeout",
        type=float,
        default=5.0,
        metavar="SECONDS",
        help="brakes stay released this long waiting for the first brake command, then the "
        "unit brakes fail-safe (default 5; longer when the driver starts much later)",
    )
    parser.add_argument(
        "--wsp-loop-delay",
        type=float,
        default=0.0,
        metavar="SECONDS",
        help="delay of the WSP's loop to compensate (speeds in, pressures out); on the bench "
        "the sum of both gateway latencies plus the sensor window (0: no compensation)",
    )
    add_bus_arguments(parser)
    add_runner_arguments(parser)
    add_secoc_arguments(parser)
    return parser


def node_from_args(args: argparse.Namespace) -> BrakeUnitNode:
    """The brake unit the flags describe (a BenchError if they are bad), its WSP sampled at
    the catalogue's AxleSpeed cycle time."""
    if not 0.0 <= args.wsp_loop_delay <= 2.0:
        raise UsageError("--wsp-loop-delay", f"must be 0..2 s, got {args.wsp_loop_delay}")
    if not 0.0 <= args.startup_timeout < math.inf:
        raise UsageError("--startup-timeout", f"must be >= 0 s, got {args.startup_timeout}")
    return BrakeUnitNode.from_vehicle(
        load_vehicle(args.vehicle),
        wsp=args.wsp,
        loop_delay_s=args.wsp_loop_delay,
        startup_timeout_s=args.startup_timeout,
        sample_s=Catalogue.load(args.dbc).period("AxleSpeed"),
    )


@entry_point
def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    node = node_from_args(args)
    return run_node_process(args, node)


if __name__ == "__main__":
    sys.exit(main())
