"""Two small nodes for runtime tests, runnable as their own process.

``sender`` (DBC node Driver) puts a ramp on BrakeCommand.Demand (0.1 % per frame): one new
value per step, one frame per step (its period is set to the tick), and finishes after
``--frames`` frames. ``sink`` (DBC node BrakeUnit, same segment) keeps every value it accepts;
the runner's report carries them and the receiver's rejection counters.

    python tests/support/ramp_nodes.py sender --frames 1000 --period 0.002 [bus options]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from bench.codec import Catalogue
from bench.runtime import Health, Inputs, Node
from bench.runtime.process import (
    add_bus_arguments,
    add_runner_arguments,
    run_node_process,
)

MESSAGE = "BrakeCommand"


class RampSender(Node):
    name = "Driver"
    subscribe = ()

    def __init__(self, frames: int, period: float) -> None:
        self.tick_period = period
        self.frames = frames
        self.sent = 0
        self.finished = False
        self.service: int | None = None

    def bind(self, catalogue: Catalogue) -> None:
        self.service = catalogue.code(MESSAGE, "Mode", "SERVICE")

    def step(self, now: float, inputs: Inputs):
        if self.sent >= self.frames:
            self.finished = True
            return {}
        self.sent += 1
        self.finished = self.sent >= self.frames
        demand = round(self.sent * 0.1, 1)
        return {MESSAGE: {"Mode": self.service, "Demand": demand, "CarMass": 64000.0}}

    def health(self) -> Health:
        return Health()

    def stats(self) -> dict:
        return {"sent": self.sent}


class Sink(Node):
    name = "BrakeUnit"
    subscribe = (MESSAGE,)
    tick_period = 0.001

    def __init__(self) -> None:
        self.values: list[float] = []
        self.counters: list[int] = []

    def step(self, now: float, inputs: Inputs):
        for frame in inputs.frames:
            self.values.append(frame.signals["Demand"])
            self.counters.append(frame.counter)
        return {}

    def health(self) -> Health:
        return Health()

    def stats(self) -> dict:
        return {"values": self.values, "counters": self.counters}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("role", choices=("sender", "sink"))
    parser.add_argument("--frames", type=int, default=1000)
    parser.add_argument("--period", type=float, default=0.002)
    add_bus_arguments(parser)
    add_runner_arguments(parser)
    args = parser.parse_args(argv)
    if args.role == "sender":
        node = RampSender(args.frames, args.period)
        return run_node_process(args, node, period_overrides={MESSAGE: args.period})
    return run_node_process(args, Sink())


if __name__ == "__main__":
    sys.exit(main())
