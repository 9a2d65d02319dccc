"""``brake-unit-node`` / ``python -m brake_unit_emulator``: the air braking unit as a process."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from bench.config import ConfigError
from bench.runtime.process import (
    EXIT_USAGE,
    add_bus_arguments,
    add_runner_arguments,
    fail,
    run_node_process,
)
from bench.vehicle import load_vehicle
from brake_unit_emulator.node import BrakeUnitNode


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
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
        "--no-wsp", action="store_true", help="disable wheel-slide protection (valves stay FILL)"
    )
    add_bus_arguments(parser)
    add_runner_arguments(parser)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        node = BrakeUnitNode.from_vehicle(load_vehicle(args.vehicle), wsp=not args.no_wsp)
    except (ConfigError, ValueError) as exc:
        return fail(str(exc), EXIT_USAGE)
    return run_node_process(args, node)


if __name__ == "__main__":
    sys.exit(main())
