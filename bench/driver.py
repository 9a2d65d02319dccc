"""The driver's brake controller: plays the scenario's brake command sequence.

A pure node (DBC node ``Driver``): it releases for the scenario's lead-in, then commands each
``[[brake]]`` step from its ``at_s`` (counted from the end of the lead-in), with the car
mass of the scenario's load for load weighing. ``python -m bench.driver`` runs it as a
process; the supervisor starts it once every other node is up, so its first step is the
scenario's time zero.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from bench.argparsing import ArgumentParser
from bench.errors import entry_point
from bench.runtime import Health, Inputs
from bench.runtime.process import (
    add_bus_arguments,
    add_runner_arguments,
    add_secoc_arguments,
    run_node_process,
)
from bench.scenario import Scenario, load_scenario
from bench.vehicle import load_vehicle

MODE_CODE = {"release": 0, "service": 1, "emergency": 2}


class DriverNode:
    name = "Driver"
    tick_period = 0.005
    subscribe = ()

    def __init__(self, scenario: Scenario, mass_kg: float) -> None:
        self.scenario = scenario
        self.mass_kg = mass_kg
        self._t0: float | None = None
        self.finished = False
        self.mode = "release"

    def command_at(self, tau: float) -> tuple[str, float]:
        """(mode, demand %) at ``tau`` seconds after the lead-in (negative: before)."""
        mode, demand = "release", 0.0
        for step in self.scenario.brake:
            if step.at_s <= tau:
                mode, demand = step.mode, step.demand
        if mode != "service":  # the demand only means something for service braking
            demand = 100.0 if mode == "emergency" else 0.0
        return mode, demand

    def step(self, now: float, inputs: Inputs) -> dict[str, dict[str, float]]:
        if self._t0 is None:
            self._t0 = now
        tau = now - self._t0 - self.scenario.lead_in_s
        mode, demand = self.command_at(tau)
        self.mode = mode
        if tau > self.scenario.max_duration_s:
            self.finished = True
        return {
            "BrakeCommand": {"Mode": MODE_CODE[mode], "Demand": demand, "CarMass": self.mass_kg}
        }

    def health(self) -> Health:
        return Health(flags=MODE_CODE[self.mode])

    def stats(self) -> dict[str, object]:
        return {"mode": self.mode, "mass_kg": self.mass_kg}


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


@entry_point
def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from plant.node import build_train

    scenario = load_scenario(args.scenario)
    vehicle = load_vehicle(scenario.vehicle)
    build_train(scenario, vehicle)  # what the plant rejects, the driver rejects too
    mass = vehicle.mass(scenario.train.load)
    return run_node_process(args, DriverNode(scenario, mass))


if __name__ == "__main__":
    sys.exit(main())
